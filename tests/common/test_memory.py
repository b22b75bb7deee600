"""services.common.memory: glibc heap settings applied by every service at start."""

import ctypes.util
import subprocess
import sys

import pytest

from services.common.config import ConfigError, HeapSettings, ServiceSettings, validate
from services.common.memory import tune_heap

GLIBC = ctypes.util.find_library("c") is not None and sys.platform.startswith("linux")


def test_settings_default_on_and_bounded_by_glibc():
    assert ServiceSettings().heap == HeapSettings(mmap_threshold_mib=32, trim_threshold_mib=32)
    with pytest.raises(ConfigError, match="heap.mmap_threshold_mib"):
        validate(ServiceSettings, {"heap": {"mmap_threshold_mib": 64}}, "svc.yaml")
    with pytest.raises(ConfigError, match="unknown key"):
        validate(ServiceSettings, {"heap": {"arenas": 2}}, "svc.yaml")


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
from services.common.config import HeapSettings
from services.common.memory import tune_heap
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
