"""node.heap: glibc heap settings applied by every service at start."""

import ctypes.util
import os
import subprocess
import sys

import pytest

from forksense.config import ConfigError, HeapSettings, ServiceSettings, validate
from node.heap import tune_heap

GLIBC = ctypes.util.find_library("c") is not None and sys.platform.startswith("linux")


def test_settings_default_on_and_bounded_by_glibc():
    assert ServiceSettings().heap == HeapSettings(mmap_threshold_mib=32, trim_threshold_mib=32, arena_max=2)
    with pytest.raises(ConfigError, match="heap.mmap_threshold_mib"):
        validate(ServiceSettings, {"heap": {"mmap_threshold_mib": 64}}, "svc.yaml")
    with pytest.raises(ConfigError, match="unknown key"):
        validate(ServiceSettings, {"heap": {"arenas_max": 2}}, "svc.yaml")


@pytest.mark.skipif(not GLIBC, reason="mallopt is glibc's")
def test_tune_heap_is_accepted_by_glibc():
    assert tune_heap(HeapSettings()) is True
    assert tune_heap(HeapSettings(mmap_threshold_mib=0, trim_threshold_mib=0)) is True  # defaults kept


@pytest.mark.skipif(not GLIBC, reason="mallopt is glibc's")
def test_a_freed_4_mb_buffer_stays_mapped_for_the_next_one():
    """What the setting is for: no fresh mapping (and page faults) per multi-megabyte message."""
    code = """
import resource, sys
import numpy as np, zenoh
from forksense.config import HeapSettings
from node.heap import tune_heap
if sys.argv[1] == "tuned":
    tune_heap(HeapSettings())
faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
array = np.zeros(4 << 20, np.uint8)
def send():  # what a publisher does: join message and array, hand the bytes to Zenoh
    zenoh.ZBytes(b"".join([b"x" * 64, array]))
for _ in range(3):
    send()  # warm up
before = faults()
for _ in range(20):
    send()
print(faults() - before)
"""
    run = lambda mode: int(subprocess.check_output([sys.executable, "-c", code, mode], text=True))  # noqa: E731
    tuned, default = run("tuned"), run("default")
    assert tuned < 1000 <= default, (tuned, default)  # 2 x 1,024 pages per message by default


ARENA_PROBE = """
import ctypes, ctypes.util, sys, threading
from forksense.config import HeapSettings
from node.heap import heap_report, tune_heap
if sys.argv[1] == "capped":
    tune_heap(HeapSettings())
libc = ctypes.CDLL(ctypes.util.find_library("c"))
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
start = threading.Barrier(8)
def churn():  # ctypes lets go of the GIL around each call: 8 threads meet in malloc at once
    start.wait()
    for _ in range(20000):
        libc.free(libc.malloc(4096))
threads = [threading.Thread(target=churn) for _ in range(8)]
[t.start() for t in threads]
[t.join() for t in threads]
print(int(heap_report()["arenas"]))
"""


@pytest.mark.skipif(not GLIBC, reason="the arena cap is glibc's")
def test_the_arena_cap_bounds_how_many_arenas_threads_get():
    """Each arena keeps up to the trim threshold of what was freed in it: their number bounds that."""
    run = lambda mode: int(subprocess.check_output([sys.executable, "-c", ARENA_PROBE, mode], text=True))  # noqa: E731
    capped, default = run("capped"), run("default")
    assert capped <= HeapSettings().arena_max < default, (capped, default)


@pytest.mark.skipif(not GLIBC, reason="the arena cap is glibc's")
def test_an_operators_own_malloc_arena_max_wins():
    env = {**os.environ, "MALLOC_ARENA_MAX": "4"}
    out = subprocess.check_output([sys.executable, "-c", ARENA_PROBE, "capped"], text=True, env=env)
    assert HeapSettings().arena_max < int(out) <= 4, out


HEAP_PROBE = """
import json, numpy as np
from forksense.config import HeapSettings
from node.heap import heap_report, tune_heap
tune_heap(HeapSettings())
r0 = heap_report()
held = [np.ones(4 << 20, np.uint8) for _ in range(6)]  # 24 MiB in 4 MiB buffers, under the trim threshold
r1 = heap_report()
del held
r2 = heap_report()
print(json.dumps([r0, r1, r2]))
"""


@pytest.mark.skipif(not GLIBC, reason="malloc_info is glibc's")
def test_heap_report_tells_memory_in_use_from_memory_freed_and_kept():
    import json

    r0, r1, r2 = json.loads(subprocess.check_output([sys.executable, "-c", HEAP_PROBE], text=True))
    for r in (r0, r1, r2):
        assert r["arenas"] >= 1 and r["system"] >= r["in_use"] >= 0 and r["free"] >= 0
        assert r["system"] == pytest.approx(r["in_use"] + r["free"])
    assert r1["in_use"] - r0["in_use"] == pytest.approx(24, abs=2)  # in arenas, not mapped one by one
    assert r1["mmapped"] == pytest.approx(r0["mmapped"], abs=1)
    assert r2["free"] - r1["free"] == pytest.approx(24, abs=2)  # freed, kept for the next message
    assert r2["in_use"] == pytest.approx(r0["in_use"], abs=2)


def test_heap_line_says_what_it_knows():
    import tracemalloc

    from node.heap import heap_line, heap_report

    line = heap_line()
    assert line.startswith("heap: ")
    if heap_report() is not None:
        assert "arenas" in line and "in use" in line and "MiB" in line
    assert "python traced" not in line or tracemalloc.is_tracing()
    tracemalloc.start()
    try:
        first = heap_line()  # Python's traced memory, and a first snapshot to compare the next one to
        assert "python traced" in first and "growth: " in first
        kept = [bytearray(64 << 10) for _ in range(32)]  # 2 MiB held, allocated on one line
        line = heap_line()
        assert "growth: test_memory.py:" in line and "KiB" in line, line
        del kept
    finally:
        tracemalloc.stop()


def test_heap_tools_start_no_process(monkeypatch):
    """A service's heap settings and heap lines come from the C library it already runs on, without a
    child process (ctypes.util.find_library runs `ldconfig -p`: a fork of a 500 MB service per line)."""
    from node import heap

    spawned = []

    def no_popen(*args, **kwargs):
        spawned.append(args)
        raise OSError("no child processes in this test")

    monkeypatch.setattr(subprocess, "Popen", no_popen)
    heap._libc.cache_clear()
    heap._applied = None
    assert heap.tune_heap(HeapSettings()) is GLIBC
    heap.heap_line()
    assert spawned == []
