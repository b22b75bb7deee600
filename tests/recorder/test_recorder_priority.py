"""The recorder's CPU priority (services/recorder/priority.py): config, autogroup, threads, inheritance.

Thread checks run in a thread of their own and autogroup checks in a child process of its own: a
lowered priority cannot be raised again without privilege, and the test process must keep its own.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest
from helpers import REPO
from pydantic import ValidationError

from services.recorder import priority
from services.recorder.config import PriorityConfig, RecorderConfig

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread priorities are Linux")
autogroups = pytest.mark.skipif(priority.autogroup_nice() is None, reason="this kernel has no autogroups")


def in_thread(fn):
    """fn() in a fresh thread; returns what it returned (or raises what it raised)."""
    out: dict = {}

    def run():
        try:
            out["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed back to the test
            out["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join(10)
    if "error" in out:
        raise out["error"]
    return out["value"]


def own_nice() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def child_lower(policy: str, new_session: bool) -> tuple[str, int | None]:
    """priority.lower() in a child process; its log line and its autogroup's nice value afterwards."""
    code = (
        "from services.recorder import priority; from services.recorder.config import PriorityConfig\n"
        f"print(priority.lower(PriorityConfig(policy={policy!r})))\nprint(priority.autogroup_nice())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60,
        start_new_session=new_session,
    ).stdout.splitlines()  # fmt: skip
    return out[0], None if out[1] == "None" else int(out[1])


def test_default_is_the_lowest_nice_value_and_bad_values_are_refused():
    cfg = RecorderConfig(mounts_file=None)
    assert cfg.priority == PriorityConfig(policy="nice", nice=19)
    for bad in ({"policy": "realtime"}, {"nice": 20}, {"nice": -1}, {"niceness": 19}):
        with pytest.raises(ValidationError):
            PriorityConfig(**bad)


@linux
@autogroups
def test_a_session_leader_lowers_its_autogroup_which_is_what_counts_between_processes():
    line, group_nice = child_lower("nice", new_session=True)  # as the launcher starts each service
    assert group_nice == 19
    assert line.startswith("autogroup nice 19; main loop SCHED_OTHER, nice 19"), line


@linux
@autogroups
def test_a_shared_session_keeps_its_autogroup():
    before = priority.autogroup_nice()
    line, group_nice = child_lower("nice", new_session=False)  # started by hand: the shell's group
    assert group_nice == before == priority.autogroup_nice()
    assert "left alone" in line and "main loop SCHED_OTHER, nice 19" in line, line


@linux
def test_lower_thread_lowers_the_calling_thread_and_the_threads_it_starts_not_the_others():
    before = own_nice()

    def body():
        line = priority.lower_thread(PriorityConfig(policy="nice"))
        child = in_thread(own_nice)  # e.g. rerun's batcher and file writer, started after this
        return line, own_nice(), child

    line, mine, child = in_thread(body)
    assert mine == 19 and child == 19
    assert line == "SCHED_OTHER, nice 19"
    assert own_nice() == before  # this thread (like Zenoh's, started earlier) keeps its priority


@linux
def test_idle_sets_sched_idle_or_says_why_not():
    def body():
        return priority.lower_thread(PriorityConfig(policy="idle")), os.sched_getscheduler(0), own_nice()

    line, policy, nice = in_thread(body)
    if "SCHED_IDLE refused" in line:
        pytest.skip(f"this sandbox refuses SCHED_IDLE: {line}")
    assert policy == os.SCHED_IDLE and line.startswith("SCHED_IDLE") and nice == 19


@linux
def test_normal_leaves_everything_and_a_higher_nice_value_is_never_lowered():
    line, group_nice = child_lower("normal", new_session=True)
    assert line.startswith("left as it was") and group_nice in (0, None)

    def body():
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 5)
        priority.lower_thread(PriorityConfig(policy="nice", nice=2))  # already at 5: stays, no error
        return own_nice()

    assert in_thread(body) == 5


def test_a_refused_call_is_reported_not_raised(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "setpriority", refuse)
    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    line = in_thread(lambda: priority.lower_thread(PriorityConfig(policy="idle")))
    assert "nice 19 refused" in line and "SCHED_IDLE refused" in line


def test_threads_started_by_the_open_are_lowered_with_it():
    """rerun's threads start when the recording opens (at normal priority); lower() takes them along."""
    import subprocess
    import sys

    code = (
        "import threading, time, os\n"
        "from services.recorder import priority\n"
        "from services.recorder.config import PriorityConfig\n"
        "before = priority.threads_now()\n"
        "ev = threading.Event(); t = threading.Thread(target=ev.wait); t.start()\n"
        "started = priority.threads_now() - before\n"
        "print(priority.lower(PriorityConfig(policy='nice'), started))\n"
        "print(os.getpriority(os.PRIO_PROCESS, t.native_id)); ev.set()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 0, out.stderr
    line, nice = out.stdout.strip().splitlines()
    assert "1 of its 1 threads nice 19" in line and nice == "19"
