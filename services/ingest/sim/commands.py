"""`forksense sim generate`, `sim picture` and `sim self-mask`: the yard simulator's command-line tools.

Heavy imports (ouster-sdk, embreex, matplotlib) happen inside the handlers so `forksense --help` is fast.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers) -> None:
    sim = subparsers.add_parser("sim", help="labelled synthetic OS0-128 scans of a procedural outdoor yard")
    sub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    sim.set_defaults(func=lambda args: (sim.print_help(), 2)[1])

    gen = sub.add_parser("generate", help="write a labelled dataset in SemanticKITTI layout")
    gen.add_argument("--out", required=True, type=Path, help="output folder (created)")
    gen.add_argument("--sequences", type=int, default=5, help="runs (yards); each sensor is one sequence")
    gen.add_argument("--frames", type=int, default=40, help="frames per run and sensor")
    gen.add_argument("--seed", type=int, default=0, help="same seed, same data")
    gen.add_argument("--sensors", default=None, help="comma-separated sensor ids (default: front,rear_down)")
    gen.add_argument("--frame-period-s", type=float, default=0.5, help="time between frames (0.1 = 10 Hz)")
    gen.add_argument("--resolution", default="128x2048", help="ROWSxCOLUMNS: 128|64|32 x 2048|1024|512")
    gen.add_argument("--metadata", type=Path, default=None, help="a real Ouster metadata JSON to simulate")
    gen.add_argument("--backend", choices=["embree", "numpy"], default="embree")
    gen.add_argument("--osf", action="store_true", help="also write OSF files with label fields")
    gen.add_argument("--no-progress", action="store_true")
    gen.set_defaults(func=_generate)

    pic = sub.add_parser("picture", help="PNG of one synthetic frame per sensor: labels, reflectivity, range")
    pic.add_argument("--out", required=True, type=Path, help="PNG path")
    pic.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default: procedural yard)")
    pic.add_argument("--seed", type=int, default=0)
    pic.add_argument("--t", dest="t_s", type=float, default=2.0, help="scenario time of the frame (s)")
    pic.add_argument("--resolution", default="128x2048")
    pic.add_argument("--backend", choices=["embree", "numpy"], default="embree")
    pic.set_defaults(func=_picture)

    sm = sub.add_parser(
        "self-mask", help="per-sensor pixel masks of the truck's own body (deploy/config/self_mask.yaml)"
    )
    sm.add_argument("--out", type=Path, default=Path("deploy/config/self_mask"), help="folder for the PNGs")
    sm.add_argument("--resolution", default="128x2048")
    sm.add_argument("--metadata", type=Path, default=None, help="a real Ouster metadata JSON")
    sm.add_argument("--backend", choices=["embree", "numpy"], default="embree")
    sm.set_defaults(func=_self_mask)


def _config(args):
    from services.ingest.sim.simulator import SimConfig

    try:
        rows, cols = (int(v) for v in args.resolution.lower().split("x"))
        return SimConfig(
            rows=rows,
            columns=cols,
            backend=args.backend,
            metadata_path=str(args.metadata) if getattr(args, "metadata", None) else None,
        )
    except ValueError as exc:
        raise SystemExit(f"forksense sim: bad --resolution/--metadata: {str(exc).splitlines()[0]}") from None


def _fail(msg: str) -> int:
    print(f"forksense sim: {msg}", file=sys.stderr)
    return 2


def _generate(args: argparse.Namespace) -> int:
    from services.ingest.sim.dataset import generate

    if args.sequences < 1 or args.frames < 1 or args.frame_period_s <= 0:
        return _fail("--sequences and --frames must be >= 1 and --frame-period-s > 0")
    if args.metadata is not None and not args.metadata.is_file():
        return _fail(f"{args.metadata}: metadata JSON not found")
    sensors = [s.strip() for s in args.sensors.split(",")] if args.sensors else None
    try:
        summary = generate(
            args.out, args.sequences, args.frames, args.seed, _config(args), sensors,
            args.frame_period_s, args.osf, progress=not args.no_progress,
        )  # fmt: skip
    except (ValueError, RuntimeError, OSError) as exc:
        return _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    split = summary["split"]
    print(
        f"wrote {summary['scans']} scans to {args.out}: train sequences {split['train']}, "
        f"test sequences {split['test']}"
    )
    return 0


def _self_mask(args: argparse.Namespace) -> int:
    """One PNG per mounted sensor, staggered layout (as the sensor sends it): 255 where the ray ends on
    the truck's own body, 0 elsewhere."""
    import cv2
    import numpy as np

    from forksense.scenario import Scenario, YardSpec
    from services.ingest.sim.simulator import YardSimulator

    cfg = _config(args)
    sim = YardSimulator(cfg, 0, Scenario(name="self-mask", yard=YardSpec(procedural=False)))
    args.out.mkdir(parents=True, exist_ok=True)
    for sid in sim.sensor_ids:
        mask = sim.self_mask_image(sid)
        path = args.out / f"{sid}_{cfg.rows}x{cfg.columns}.png"
        if not cv2.imwrite(str(path), np.where(mask, 255, 0).astype(np.uint8)):
            return _fail(f"{path}: cannot write PNG")
        print(f"wrote {path}: {100 * mask.mean():.1f} % of the pixels see the truck's own body")
    return 0


def _picture(args: argparse.Namespace) -> int:
    from forksense.scenario import ScenarioError, load_scenario
    from services.ingest.sim.picture import save_picture

    try:
        scenario = load_scenario(args.scenario) if args.scenario else None
    except ScenarioError as exc:
        return _fail(str(exc))
    try:
        save_picture(args.out, _config(args), args.seed, scenario, args.t_s)
    except (ValueError, RuntimeError, OSError) as exc:
        return _fail(str(exc).splitlines()[0])
    print(f"wrote {args.out}")
    return 0
