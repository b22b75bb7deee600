"""Heap settings for processes that pass multi-megabyte payloads at sensor rate.

glibc serves each 4 MB scan, frame or Zenoh buffer with a fresh mmap (or trims the heap after each
free) and so takes ~1,000 page faults per buffer, per copy: on the 2-core development box that turned
one 0.3 ms copy into 3-4 ms whenever two such buffers were live at once (bench/bench_codec.py). With
the mmap threshold raised above the largest payload and trimming deferred, freed buffers stay mapped
and the next message reuses warm pages; RSS stays at the working set instead of dropping between
messages. Standard practice for real-time processes; a no-op where the C library is not glibc.

The number of arenas is capped as well (2 by default). glibc gives each thread that meets a locked
arena one of its own, up to 8 per core (16 here), and every arena keeps up to the trim threshold of
what was freed in it. A 4 MB payload that Zenoh's receive threads allocate and Python frees lands in
whichever arena that thread had, so with the consumer behind (a saturated box, the recorder at nice
19) each of the 16 arenas came to hold its own 32 MiB of free buffers: the recorder's private memory
went 63 -> 150 MB in its first minute at 2 x 10 Hz, glibc reporting 50 MiB of it free (heap_report).
With two arenas that retention is bounded by 2 x the trim threshold.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os

from forksense.config import HeapSettings

log = logging.getLogger("forksense.memory")

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8  # glibc malloc.h


_applied: HeapSettings | None = None


@functools.cache
def _libc() -> ctypes.CDLL:
    """The C library the process already runs on, from its own symbol table (dlopen(NULL)). Not
    ctypes.util.find_library, which runs `ldconfig -p` in a child process on every call: a 500 MB
    service spawning a process for each heap line (the soak counted that vfork child's memory twice)."""
    return ctypes.CDLL(None)


def tune_heap(settings: HeapSettings) -> bool:
    """Apply `settings` with mallopt (once per process and value); False where mallopt is missing."""
    global _applied
    if _applied == settings:
        return True
    try:
        mallopt = _libc().mallopt
    except (OSError, AttributeError):
        log.info("no mallopt in this C library: heap settings left at their defaults")
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    for param, mib in (
        (M_MMAP_THRESHOLD, settings.mmap_threshold_mib),
        (M_TRIM_THRESHOLD, settings.trim_threshold_mib),
    ):
        if mib and mallopt(param, mib << 20) != 1:
            log.warning("mallopt(%d, %d MiB) was refused: heap settings left as they are", param, mib)
            return False
    own = "MALLOC_ARENA_MAX" in os.environ  # glibc read the operator's own at start: it wins
    if settings.arena_max and not own and mallopt(M_ARENA_MAX, settings.arena_max) != 1:
        log.warning("mallopt(M_ARENA_MAX, %d) was refused: arenas left as they are", settings.arena_max)
        return False
    _applied = settings
    return True


def heap_report() -> dict[str, float] | None:
    """glibc's own account of its heap (malloc_info), in MiB, or None where that is not glibc.

    arenas: how many malloc arenas (the main one plus one per thread that ever contended, up to 8 per
    core); system: what they hold from the OS; free: what of that is free but kept (the trim threshold,
    fragmentation); in_use: system less free; mmapped: chunks above the mmap threshold, mapped one by
    one. It tells a leak (in_use climbs) from a heap that keeps what it freed (free climbs) and from
    memory that is not glibc's at all (RSS climbs, neither does: Rust allocators, mimalloc, Python's).
    """
    import xml.etree.ElementTree as ET

    try:
        libc = _libc()
        malloc_info, open_memstream, fclose = libc.malloc_info, libc.open_memstream, libc.fclose
    except (OSError, AttributeError):
        return None
    open_memstream.restype = ctypes.c_void_p
    open_memstream.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_size_t)]
    malloc_info.argtypes, fclose.argtypes = [ctypes.c_int, ctypes.c_void_p], [ctypes.c_void_p]
    libc.free.argtypes = [ctypes.c_void_p]
    buf, size = ctypes.c_void_p(), ctypes.c_size_t()
    stream = open_memstream(ctypes.byref(buf), ctypes.byref(size))
    if not stream:
        return None
    try:
        ok = malloc_info(0, stream) == 0
    finally:
        fclose(stream)  # writes the size and the final NUL
    try:
        text = ctypes.string_at(buf, size.value).decode() if ok and buf.value else ""
    finally:
        libc.free(buf)
    if not text:
        return None
    root = ET.fromstring(text)

    def total(kind: str, node: ET.Element = root) -> int:  # the summary elements directly under <malloc>
        return sum(int(e.get("size", 0)) for e in node.findall(f"./*[@type='{kind}']"))

    free_b = total("fast") + total("rest")
    system_b = sum(int(e.get("size", 0)) for e in root.findall("./system[@type='current']"))
    mib = 1 / 2**20
    return {
        "arenas": float(len(root.findall("./heap"))),
        "system": system_b * mib,
        "free": free_b * mib,
        "in_use": (system_b - free_b) * mib,
        "mmapped": total("mmap") * mib,
    }


def heap_line() -> str:
    """One log line: glibc's heap (heap_report) and, while tracemalloc traces, Python's allocations."""
    import tracemalloc

    r = heap_report()
    parts = [
        f"glibc {r['arenas']:.0f} arenas, in use {r['in_use']:.1f} MiB, free {r['free']:.1f} MiB, "
        f"mmapped {r['mmapped']:.1f} MiB"
        if r
        else "glibc heap: not available"
    ]
    if tracemalloc.is_tracing():
        cur, peak = tracemalloc.get_traced_memory()
        parts.append(f"python traced {cur / 2**20:.1f} MiB (peak {peak / 2**20:.1f})")
        parts.append(_traced_growth())
    return "heap: " + "; ".join(parts)


_last_snapshot = None


def _traced_growth(top: int = 3) -> str:
    """The source lines whose Python allocations grew most since the last call (tracemalloc)."""
    import tracemalloc

    global _last_snapshot
    snap = tracemalloc.take_snapshot().filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
    last, _last_snapshot = _last_snapshot, snap
    if last is None:
        return "growth: first snapshot"
    grown = [d for d in snap.compare_to(last, "lineno") if d.size_diff > 0][:top]
    where = ", ".join(
        f"{d.traceback[0].filename.rsplit('/', 2)[-1]}:{d.traceback[0].lineno} {d.size_diff / 1024:+.0f} KiB"
        for d in grown
    )
    return f"growth: {where or 'none'}"
