"""The recorder's CPU priority: it records what the pipeline does and must never take CPU from it.

Two levels, both needed on Linux:
- The autogroup. With `kernel.sched_autogroup_enabled` (the default on desktop and many server kernels)
  every session is a scheduling group and groups share the CPU equally, whatever the nice values of
  their threads: the launcher starts each service in a session of its own, so a recorder thread at
  nice 19, or even SCHED_IDLE, still took a full half of a contended core from inference (measured:
  2.05 s vs 2.06 s of CPU in 4 s on one core). The nice value of the recorder's own autogroup is what
  counts there (then 0.15 s vs 3.99 s). It is lowered only when the recorder leads its session (the
  launcher's way); started by hand from a shell, the group is the shell's and is left alone.
- The calling thread (the main loop: decoding, logging) and every thread it starts later (rerun's batcher
  and file writer inherit the policy and the nice value, which on Linux are per thread). Zenoh's
  threads, started earlier by the runtime, keep their priority inside the recorder's group: they only
  move samples into the latest-wins rings.

Policies (config `priority.policy`):
  nice    nice value `priority.nice` (19, the lowest) for the autogroup and the main loop.
  idle    as `nice`, and SCHED_IDLE for the main loop. It holds the Python GIL while it waits for a core,
          and Zenoh's receive callback needs the GIL to hand a sample to its ring: with two busy threads
          on the 2-core box a normal thread waited up to 1.5 s for the GIL of a SCHED_IDLE holder, 0.37 s
          for a nice-19 one (12 ms at nice 0). Waiting samples keep the publishers' shared-memory buffers.
  normal  leave the priority as it is.
Under systemd or in a container, the service's cgroup decides: deploy/systemd/forksense-recorder.service
sets CPUWeight=1 and compose.yaml cpu_shares 16, about nice 19's weight.
A refused call leaves the priority as it is and says so in the returned line; it never stops the recorder.

When: only once the recording is open (`threads_now` before opening, `lower(cfg, started)` after). At
nice 19 on a loaded box (load ~20 on 2 cores) the recorder that lowered itself before opening its file
never got to open it within a 40 s demo; opened at normal priority it writes from its first second, and
the threads the open started (rerun's batcher and file writer) are lowered with it.
"""

from __future__ import annotations

import os
import re
import threading
from pathlib import Path

from services.recorder.config import PriorityConfig

PROC = Path("/proc")
NO_AUTOGROUPS = "no autogroups (kernel.sched_autogroup_enabled is off)"


def autogroups_on() -> bool:
    try:
        return (PROC / "sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


def autogroup_nice(pid: int | str = "self") -> int | None:
    """The nice value of the autogroup of `pid`, None where the kernel does not use autogroups."""
    if not autogroups_on():
        return None
    try:
        found = re.search(r"nice\s+(-?\d+)", (PROC / str(pid) / "autogroup").read_text())
    except OSError:
        return None
    return int(found.group(1)) if found else None


def lower_autogroup(nice: int, pid: int | None = None) -> str:
    """Raise the nice value of the autogroup of `pid` (default: this process, only if it leads its
    session, so that a shell's group is never touched) to `nice`. Returns one line for the log."""
    current = autogroup_nice(pid or "self")
    if current is None:
        return NO_AUTOGROUPS
    if pid is None and os.getsid(0) != os.getpid():
        return f"autogroup nice {current} (shared with session {os.getsid(0)}: left alone)"
    target = max(nice, current)  # only ever raise it: lowering needs a privilege
    try:
        (PROC / str(pid or "self") / "autogroup").write_text(str(target))
    except OSError as exc:
        return f"autogroup nice {current} (nice {target} refused: {exc})"
    return f"autogroup nice {autogroup_nice(pid or 'self')}"


def describe() -> str:
    """The calling thread's policy and nice value, e.g. 'SCHED_OTHER, nice 19'."""
    tid = threading.get_native_id()
    names = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE", "SCHED_FIFO", "SCHED_RR")
             if hasattr(os, n)}  # fmt: skip
    try:
        policy = names.get(os.sched_getscheduler(tid), "?")
    except (AttributeError, OSError):
        policy = "?"
    try:
        nice = os.getpriority(os.PRIO_PROCESS, tid)
    except (AttributeError, OSError):
        nice = "?"
    return f"{policy}, nice {nice}"


def lower_thread(cfg: PriorityConfig) -> str:
    """Apply `cfg` to the calling thread (and the threads it starts later). Returns one line for the log."""
    tid = threading.get_native_id()
    problems = []
    try:
        os.setpriority(os.PRIO_PROCESS, tid, max(cfg.nice, os.getpriority(os.PRIO_PROCESS, tid)))
    except (AttributeError, OSError) as exc:
        problems.append(f"nice {cfg.nice} refused ({exc})")
    if cfg.policy == "idle":
        try:
            os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))
        except (AttributeError, OSError) as exc:
            problems.append(f"SCHED_IDLE refused ({exc})")
    return "; ".join([describe(), *problems])


def threads_now() -> set[int]:
    """Native ids of this process's threads (to find the ones an open starts)."""
    try:
        return {int(t) for t in os.listdir(PROC / "self/task")}
    except OSError:
        return set()


def lower_threads(tids: set[int], nice: int) -> int:
    """Raise the nice value of the given threads (of this process) to `nice`; returns how many took it."""
    done = 0
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))
            done += 1
        except OSError:  # the thread has ended, or the call is refused: it keeps its priority
            pass
    return done


def lower(cfg: PriorityConfig, started: set[int] = frozenset()) -> str:  # type: ignore[assignment]
    """The recorder's priority as configured: its autogroup, the calling thread, and the threads in
    `started` (those the recording's open started). One line for the log."""
    if cfg.policy == "normal":
        return f"left as it was ({autogroup_line()}; main loop {describe()})"
    group = lower_autogroup(cfg.nice)
    others = started - {threading.get_native_id()}
    extra = (
        f"; {lower_threads(others, cfg.nice)} of its {len(others)} threads nice {cfg.nice}" if others else ""
    )
    return f"{group}; main loop {lower_thread(cfg)}{extra}"


def autogroup_line() -> str:
    nice = autogroup_nice()
    return NO_AUTOGROUPS if nice is None else f"autogroup nice {nice}"
