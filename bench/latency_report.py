"""Per-stage and capture-to-CAN latency (p50 / p99) from the stage stamps of the SafetyCommand.

"capture to CAN" ends when the safety stage has put the decision into the cyclic CAN frame (which goes
out on the next 20 ms tick); "waiting" is what capture to CAN spends outside the stages (queues, pairing
of the two sensors, transport). Reads DIR/latency.json, written by `forksense demo` (one sample per
perception result: each stage's own time and capture-to-command), or collects the samples itself from a
live run of the demo graph. Writes a markdown table (stdout and DIR/latency.md) and a histogram PNG
(DIR/latency.png).
Run: .venv/bin/python bench/latency_report.py out/demo
     .venv/bin/python bench/latency_report.py --live 60 --model M.onnx --out /tmp/lat
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

STAGE_ORDER = ("ingest", "preprocess", "inference", "safety")


def load(path: Path) -> dict[str, list[float]]:
    raw = json.loads(path.read_text())
    series = {k: raw["stage_ms"][k] for k in STAGE_ORDER if k in raw["stage_ms"]}
    series.update({k: v for k, v in raw["stage_ms"].items() if k not in series})
    e2e = raw["end_to_end_ms"]
    if series and all(len(v) == len(e2e) for v in series.values()):  # aligned: one row per result
        busy = np.sum([np.asarray(v) for v in series.values()], axis=0)
        series["waiting (queues, transport)"] = list(np.asarray(e2e) - busy)
    series["capture to CAN"] = e2e
    return series


def table(series: dict[str, list[float]]) -> str:
    lines = ["| stage | n | p50 ms | p99 ms | max ms |", "|---|---:|---:|---:|---:|"]
    for name, v in series.items():
        if not v:
            lines.append(f"| {name} | 0 | - | - | - |")
            continue
        a = np.asarray(v)
        p50, p99 = np.percentile(a, [50, 99])
        lines.append(f"| {name} | {len(a)} | {p50:.1f} | {p99:.1f} | {a.max():.1f} |")
    return "\n".join(lines)


def plot(series: dict[str, list[float]], png: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, v in series.items() if v]
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.9 * len(names)), squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        a = np.asarray(series[name])
        ax.hist(
            a, bins=min(40, max(5, len(a) // 2)), color="tab:blue" if name != "capture to CAN" else "tab:red"
        )
        for q, style in ((50, "--"), (99, ":")):
            ax.axvline(
                np.percentile(a, q), color="k", linestyle=style, label=f"p{q} {np.percentile(a, q):.1f} ms"
            )
        ax.set_title(f"{name} (n={len(a)})", fontsize=9)
        ax.set_xlabel("ms", fontsize=8)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def live_run(duration_s: float, model: Path, out: Path) -> Path:
    """Run the demo graph (without the recorder) for duration_s and write out/latency.json."""
    from services.launcher.demo import LiveGraph, write_latency
    from services.launcher.run import prepare_demo

    setup = prepare_demo(out, model, without=frozenset({"recorder"}))
    try:
        with LiveGraph(setup.sup, setup.settings) as live:
            time.sleep(duration_s)
            write_latency(live.monitor.obs, out / "latency.json")
    finally:
        setup.sup.stop()
    return out / "latency.json"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir", nargs="?", type=Path, help="a demo output folder holding latency.json")
    p.add_argument("--live", type=float, metavar="S", help="collect from a live run of S seconds instead")
    p.add_argument("--model", type=Path, help="ONNX model for --live (default: the shipped one)")
    p.add_argument("--out", type=Path, help="where the table and PNG go (default: DIR)")
    args = p.parse_args(argv)
    if args.live:
        from services.launcher.run import shipped_model

        model = args.model or shipped_model()
        out = args.out or Path("out/latency")
        if model is None:
            print("latency_report: no model (models/shipped/*.onnx missing; pass --model)", file=sys.stderr)
            return 2
        src = live_run(args.live, model, out.resolve())
    elif args.dir:
        src, out = args.dir / "latency.json", args.out or args.dir
    else:
        p.error("give a demo output folder or --live S")
    if not src.is_file():
        print(f"latency_report: {src}: not found (run forksense demo first)", file=sys.stderr)
        return 2
    series = load(src)
    md = table(series)
    out.mkdir(parents=True, exist_ok=True)
    (out / "latency.md").write_text(md + "\n")
    plot(series, out / "latency.png", f"forksense latency ({src})")
    print(md)
    print(f"\nhistogram: {out / 'latency.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
