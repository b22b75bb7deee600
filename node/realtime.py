"""Real-time scheduling for the threads of a cyclic loop (the safety stage's sender, the simulated truck
controller): SCHED_FIFO where the OS allows it (root, CAP_SYS_NICE, an rtprio limit: the systemd units
and compose files grant it), SCHED_OTHER with a log line where it does not.

A thread that calls `realtime` passes the policy on to the threads it starts afterwards (python-can's
cyclic sender and notifier); a worker that must not run at that priority calls `ordinary` first.
"""

from __future__ import annotations

import os


def realtime(priority: int) -> str:
    """SCHED_FIFO for this thread and the threads it starts from now on, where allowed. Returns what it
    did, for the log: a box without the privilege runs SCHED_OTHER, and says so."""
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling off"
    if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        return f"already real-time (policy {os.sched_getscheduler(0)}, e.g. from the systemd unit)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return f"SCHED_FIFO {priority} not permitted ({exc.strerror}): running SCHED_OTHER"
    return f"SCHED_FIFO priority {priority}"


def ordinary() -> None:
    """Back to SCHED_OTHER for this thread (always allowed): the guard's 10 ms scans must not run at the
    sender's real-time priority."""
    if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
