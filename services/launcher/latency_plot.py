"""The demo's latency histogram (DIR/latency.png, beside summary.json) from DIR/latency.json.

One panel per pipeline stage (ingest, preprocess, inference, safety, ...) and one for end to end (capture
to safety command), each a histogram of the run's samples with its p50 and p99 marked. matplotlib (Agg).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def write_histogram(latency_json: Path, png: Path) -> Path | None:
    """The PNG, or None when the run has no latency samples (nothing reached the safety stage)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    raw = json.loads(latency_json.read_text())
    panels = {**raw.get("stage_ms", {}), "end to end": raw.get("end_to_end_ms", [])}
    panels = {k: np.asarray(v, float) for k, v in panels.items() if len(v)}
    if not panels:
        return None
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 1.8 * len(panels)), squeeze=False)
    for ax, (name, ms) in zip(axes[:, 0], panels.items(), strict=True):
        p50, p99 = np.percentile(ms, [50, 99])
        ax.hist(ms, bins=min(50, max(5, len(ms) // 3)), color="#4a7ab5")
        for value, style in ((p50, "-"), (p99, "--")):
            ax.axvline(value, color="k", linestyle=style, linewidth=1)
        ax.set_title(f"{name}: p50 {p50:.1f} ms, p99 {p99:.1f} ms, n {len(ms)}", fontsize=9)
        ax.set_xlabel("ms", fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=80)
    plt.close(fig)
    return png
