"""Heap settings for processes that pass multi-megabyte payloads at sensor rate.

glibc serves each 4 MB scan, frame or Zenoh buffer with a fresh mmap (or trims the heap after each
free) and so takes ~1,000 page faults per buffer, per copy: on the 2-core development box that turned
one 0.3 ms copy into 3-4 ms whenever two such buffers were live at once (bench/bench_codec.py). With
the mmap threshold raised above the largest payload and trimming deferred, freed buffers stay mapped
and the next message reuses warm pages; RSS stays at the working set instead of dropping between
messages. Standard practice for real-time processes; a no-op where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

from services.common.config import HeapSettings

log = logging.getLogger("forksense.memory")

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc malloc.h


_applied: HeapSettings | None = None


def tune_heap(settings: HeapSettings) -> bool:
    """Apply `settings` with mallopt (once per process and value); False where mallopt is missing."""
    global _applied
    if _applied == settings:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None)
        mallopt = libc.mallopt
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
    _applied = settings
    return True
