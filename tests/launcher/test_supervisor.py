"""The supervisor: restart policy and backoff (pure), and real processes: restart, clean stop."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest
from helpers import wait_for

from services.launcher.graph import RestartPolicy
from services.launcher.supervisor import ProcessSpec, Supervisor, next_backoff, should_restart


@pytest.mark.parametrize(
    ("policy", "code", "restarts", "stopping", "expected"),
    [
        ("always", 0, 0, False, True),
        ("always", 1, 0, False, True),
        ("on-failure", 0, 0, False, False),
        ("on-failure", 1, 0, False, True),
        ("on-failure", -9, 3, False, True),
        ("never", 1, 0, False, False),
        ("always", 1, 0, True, False),  # stopping: nothing restarts
        ("always", 1, 5, False, False),  # max_restarts reached
        ("always", 2, 0, False, False),  # a configuration error: restarting cannot help
    ],
)
def test_should_restart(policy, code, restarts, stopping, expected):
    p = RestartPolicy(policy=policy, max_restarts=5)
    assert should_restart(p, code, restarts, stopping) is expected


def test_backoff_doubles_up_to_the_ceiling_and_resets_after_a_long_run():
    p = RestartPolicy(backoff_initial_ms=500, backoff_max_ms=3000)
    b = next_backoff(p, 0.0, 0.1)
    seq = [b]
    for _ in range(4):
        b = next_backoff(p, b, 0.1)
        seq.append(b)
    assert seq == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert next_backoff(p, 3.0, 60.0) == 0.5


def _wait(cond, timeout_s: float = 10.0):
    return wait_for(cond, timeout_s, poll_s=0.05)


def test_a_crashing_process_is_restarted_and_stop_leaves_nothing_behind(tmp_path):
    crash = ProcessSpec(
        "crasher",
        ["-c", "import sys; print('up', flush=True); sys.exit(3)"],
        RestartPolicy(policy="on-failure", backoff_initial_ms=50, max_restarts=2),
    )
    sleeper = ProcessSpec("sleeper", ["-c", "import time; print('up', flush=True); time.sleep(60)"])
    sup = Supervisor([crash, sleeper], log_dir=tmp_path, echo=None)
    sup.start()
    try:
        assert _wait(lambda: (sup.poll() or True) and sup.state("crasher").gave_up)
        st = sup.state("crasher")
        assert st.restarts == 2 and st.exit_codes == [3, 3, 3]
        assert sup.state("sleeper").alive
    finally:
        sup.stop()
    assert not sup.state("sleeper").alive
    assert sup.state("sleeper").popen.returncode in (-15, 0)
    assert (tmp_path / "crasher.log").read_text().count("up") == 3


def test_a_niced_process_and_its_autogroup_yield_the_cpu(tmp_path):
    probe = "import os, threading, time; print('up', flush=True); time.sleep(60)"
    sup = Supervisor(
        [ProcessSpec("labels", ["-c", probe], nice=10), ProcessSpec("guard", ["-c", probe])], tmp_path
    )
    sup.start()
    try:
        assert _wait(lambda: (sup.poll() or True) and "up" in (tmp_path / "labels.log").read_text())
        niced, plain = sup.state("labels").popen.pid, sup.state("guard").popen.pid
        assert os.getpriority(os.PRIO_PROCESS, niced) == 10 and os.getpriority(os.PRIO_PROCESS, plain) == 0
        group = Path(f"/proc/{niced}/autogroup")
        if group.exists():  # kernels with autogroups: the group's weight is what counts across sessions
            assert group.read_text().split()[-1] == "10"
            assert Path(f"/proc/{plain}/autogroup").read_text().split()[-1] == "0"
    finally:
        sup.stop()


def test_a_process_that_ignores_sigterm_is_killed_after_its_grace_period(tmp_path):
    code = (
        "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print('up', flush=True); time.sleep(60)"
    )
    stubborn = ProcessSpec("stubborn", ["-c", code], stop_timeout_s=0.5)
    sup = Supervisor([stubborn], log_dir=tmp_path, echo=None)
    sup.start()
    log = tmp_path / "stubborn.log"
    assert _wait(lambda: log.is_file() and "up" in log.read_text())
    t0 = time.monotonic()
    sup.stop()
    assert not sup.state("stubborn").alive
    assert sup.state("stubborn").popen.returncode == -9
    assert time.monotonic() - t0 < 5


def test_output_lines_are_prefixed_with_the_process_name(tmp_path):
    import io

    out = io.StringIO()
    sup = Supervisor(
        [ProcessSpec("talker", ["-c", "print('hello'); print('world')"], RestartPolicy(policy="never"))],
        echo=out,
    )
    sup.start()
    assert _wait(lambda: (sup.poll() or True) and sup.state("talker").gave_up)
    time.sleep(0.2)
    assert "[talker] hello\n[talker] world\n" in out.getvalue()
    assert sys.executable  # processes run on this interpreter


def test_non_utf8_output_does_not_stop_the_pump(tmp_path):
    code = "import sys; sys.stdout.buffer.write(b'bad \\xff byte\\n'); sys.stdout.flush(); print('after')"
    sup = Supervisor(
        [ProcessSpec("binary", ["-c", code], RestartPolicy(policy="never"))], log_dir=tmp_path, echo=None
    )
    sup.start()
    assert _wait(lambda: (sup.poll() or True) and sup.state("binary").gave_up)
    log = tmp_path / "binary.log"
    assert _wait(lambda: log.is_file() and "after" in log.read_text())
    assert sup.state("binary").exit_codes == [0]


def test_a_held_process_stays_stopped_until_released(tmp_path):
    sleeper = ProcessSpec(
        "sleeper",
        ["-c", "import time; print('up', flush=True); time.sleep(60)"],
        RestartPolicy(policy="always", backoff_initial_ms=10),
    )
    sup = Supervisor([sleeper], log_dir=tmp_path, echo=None)
    sup.start()
    log = tmp_path / "sleeper.log"
    try:
        assert _wait(lambda: log.is_file() and log.read_text().count("up") == 1)
        first = sup.state("sleeper").popen
        assert sup.hold("sleeper") == -15
        for _ in range(10):  # an "always" policy would restart it within 10 ms
            assert sup.poll() == []
            time.sleep(0.05)
        st = sup.state("sleeper")
        assert not st.alive and st.restarts == 0 and st.exit_codes == []
        sup.release("sleeper")
        assert _wait(lambda: log.read_text().count("up") == 2)
        assert st.alive and st.popen is not first and st.restarts == 0
        with pytest.raises(ValueError, match="not held"):
            sup.release("sleeper")
        st.popen.kill()  # after a release the restart policy applies again
        assert _wait(lambda: (sup.poll() or True) and st.restarts == 1)
    finally:
        sup.stop()
    assert not sup.state("sleeper").alive


def test_a_configuration_error_is_not_restarted_and_keeps_its_line(tmp_path):
    """A service that exits 2 (its config or an input file is wrong) would meet the same error again."""
    code = (
        "import sys; print('2026-12-17 10:00:00,000 E [ingest/front] ingest front: a.osf: no such file'); "
        "print('2026-12-17 10:00:00,001 I [ingest/front] stopped (pid 1)'); sys.exit(2)"
    )
    spec = ProcessSpec("ingest_front", ["-c", code], RestartPolicy(policy="always", backoff_initial_ms=10))
    sup = Supervisor([spec], log_dir=tmp_path, echo=None)
    sup.start()
    events: list[str] = []
    assert _wait(lambda: events.extend(sup.poll()) or sup.state("ingest_front").gave_up)
    assert sup.state("ingest_front").restarts == 0
    assert sup.config_errors() == ["ingest_front: ingest front: a.osf: no such file"]
    assert events == ["ingest_front: configuration error, not restarted: ingest front: a.osf: no such file"]
