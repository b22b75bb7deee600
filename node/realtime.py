"""Real-time scheduling for processes with a cyclic loop (the safety stage, the simulated truck
controller): SCHED_FIFO where the OS allows it (root, CAP_SYS_NICE, an rtprio limit: the systemd units
and compose files grant it), SCHED_OTHER with a log line where it does not.

`realtime` covers every thread the process has, not only the caller: the loop needs the GIL, and a
thread at normal priority that holds it (a Zenoh callback, a decoder) and is pre-empted by other
processes on a loaded box would stall the real-time loop behind it (priority inversion). Threads started
afterwards inherit the policy of the thread that starts them. A worker with long computations takes a
lower real-time priority with `lower_to`, so the loop pre-empts it.
"""

from __future__ import annotations

import os
from pathlib import Path

REALTIME = (getattr(os, "SCHED_FIFO", -1), getattr(os, "SCHED_RR", -1))


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no procfs: the calling thread only
        return [0]


def realtime(priority: int) -> str:
    """SCHED_FIFO at `priority` for every thread of this process, where allowed. Returns what it did,
    for the log: a box without the privilege runs SCHED_OTHER, and says so."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling off"
    if os.sched_getscheduler(0) in REALTIME:
        return f"already real-time (policy {os.sched_getscheduler(0)}, e.g. from the systemd unit)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return f"SCHED_FIFO {priority} not permitted ({exc.strerror}): running SCHED_OTHER"
    missed = 0
    for tid in _threads():
        try:  # Linux schedules threads: a thread id is a pid to sched_setscheduler
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        except OSError:
            missed += 1  # it ended meanwhile
    return f"SCHED_FIFO priority {priority}, {len(_threads())} threads" + (
        f" ({missed} gone)" if missed else ""
    )


def lower_to(priority: int) -> None:
    """This thread (already real-time) at a lower SCHED_FIFO priority; nothing if it is not real-time."""
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) in REALTIME:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, priority)))


def ordinary() -> None:
    """Back to SCHED_OTHER for this thread (always allowed)."""
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) in REALTIME:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def policy_of(tid: int) -> int:
    """The scheduling policy of a thread of this process (tests, status lines)."""
    return int(Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()[38])
