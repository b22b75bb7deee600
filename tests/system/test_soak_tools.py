"""bench/soak.py's own pieces (the soak itself is a benchmark, not run in CI): where a process's private
memory lives (smaps), the fitted trend, and the command line's per-service settings."""

from __future__ import annotations

import importlib.util
import sys

import pytest
from helpers import REPO

spec = importlib.util.spec_from_file_location("soak", REPO / "bench" / "soak.py")
soak = importlib.util.module_from_spec(spec)
spec.loader.exec_module(soak)


SMAPS_PROBE = """
import importlib.util, json, os, sys
import numpy as np
spec = importlib.util.spec_from_file_location("soak", sys.argv[1])
soak = importlib.util.module_from_spec(spec)
spec.loader.exec_module(soak)
before = soak.smaps_mb(os.getpid())
big = np.ones(64 << 20, np.uint8)  # over glibc's mmap threshold: an anonymous mapping of its own
print(json.dumps([before, soak.smaps_mb(os.getpid())]))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/PID/smaps is Linux's")
def test_smaps_parts_follow_an_allocation_to_its_mapping():
    """In a fresh process (in this one an earlier test's freed buffers could serve the allocation)."""
    import json
    import subprocess

    out = subprocess.check_output([sys.executable, "-c", SMAPS_PROBE, str(REPO / "bench" / "soak.py")])
    before, after = json.loads(out)
    assert set(before) == set(soak.PARTS) and all(v >= 0 for v in before.values())
    assert after["anon"] - before["anon"] == pytest.approx(64, abs=4)
    assert after["heap"] == pytest.approx(before["heap"], abs=4)


def test_trend_is_the_fitted_line_not_the_end_points():
    rows = [{"t_s": t, "process": "p", "uss_mb": 100 + (10 if t == 90 else 0)} for t in range(0, 100, 10)]
    first, last, pct, trend_pct, trend_mb = soak.growth(rows, 0, "uss_mb")["p"]
    assert (first, last, pct) == (100, 110, pytest.approx(10))  # one swing at the end
    assert 0 < trend_pct < 10 and trend_mb == pytest.approx(trend_pct, rel=0.05)
    rows = [{"t_s": t, "process": "p", "uss_mb": 100 + t / 10} for t in range(0, 100, 10)]
    assert soak.growth(rows, 0, "uss_mb")["p"][4] == pytest.approx(9)  # a steady climb, MB over the span


def test_per_service_settings_on_the_command_line():
    assert soak.parse_override("recorder:file.rotate_mb=64") == ("recorder", "file.rotate_mb", 64)
    assert soak.parse_env("recorder:MALLOC_ARENA_MAX=2") == ("recorder", "MALLOC_ARENA_MAX", "2")
    for bad in ("recorder", "recorder:X", ":X=1", "recorder:=1"):
        with pytest.raises(ValueError, match="SERVICE:"):
            soak.parse_env(bad)
    with pytest.raises(ValueError, match="SERVICE:KEY=VALUE"):
        soak.parse_override("file.rotate_mb=64")


def test_report_says_where_the_memory_of_a_process_over_target_went():
    rows = []
    for t in range(0, 100, 10):
        for name, grow in (("flat", 0.0), ("leaky", 1.0)):
            parts = {"heap_mb": 50.0, "arena_mb": 10.0 + grow * t, "anon_mb": 40.0}
            rows.append(
                {
                    "t_s": t,
                    "process": name,
                    "rss_mb": 200.0,
                    "uss_mb": 100 + grow * t,
                    "rss_noshm_mb": 150.0,
                    **parts,
                    "restarts": 0,
                    "dropped": 0,
                    "errors": 0,
                    "counters": 0,
                    "safety_state": "DRIVE",
                }
            )
    text = soak.report(rows, [], 0.0, 100 / 60)
    assert "| leaky |" in text and "**over**" in text
    where = text.split("where the private memory")[1]
    assert "- leaky: heap 50 -> 50 (+0), arena 10 -> 100 (+90), anon 40 -> 40 (+0)" in where
    assert "flat" not in where
