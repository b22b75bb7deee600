"""Capture-to-CAN reaction time of the running demo graph: person/obstacle in view -> first STOP frame.

Runs the demo graph (every service its own process, closed loop with the simulated truck) --runs times
for --duration seconds and listens to the SafetyCommand stream (fk/{vehicle}/safety/command). Each
transition into STOP whose reason bits hold PERSON_STOP or OBSTACLE_STOP is an event. Its capture stamp
is the header.stamp_ns of the first STOP command: the capture stamp of the *oldest* perception input the
decision used (services/safety/service.py command_header), so with two sensors the figure is an upper
bound on the age of the scan that actually showed the person. Its CAN time is the candump timestamp
(wall clock) of the first SafetyCommand frame (0x100, sent 'T') in DIR/can.log decoded as STOP at or
after that decision started. reaction = CAN time - capture stamp. Also split: capture -> decision start
(perception + queues) and decision start -> CAN frame (the 20 ms cyclic sender), and the policy's
decision cost (the "safety" stage stamp of every command: decide() plus the header).

Numbers are from the CPU-only profile (deploy/config/safety_cpu.yaml, 2.5 Hz per sensor) on whatever
machine runs it; on the shared 2-core box they measure contention as much as the pipeline.

    .venv/bin/python bench/bench_reaction.py [--scenario deploy/scenarios/default.yaml]
        [--duration 120] [--runs 2] [--out /tmp/fk_bench_reaction]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO_ROOT))

BASE_SCENARIO = "deploy/scenarios/person_behind_rack.yaml"
# The demo's actors start on the ingest clock while the CPU graph needs 15-30 s before it first drives,
# so person_behind_rack's one crossing (t = 4 s) is over before the truck moves. The pacing variant keeps
# its yard and rack but has persons walk back and forth across the lane from t = 0 (loop), so the truck
# creeps up and is stopped again at every crossing, whenever it got going.
PACING = [(14.7, -4.3, 5.0, 1.4), (24.0, 5.0, -4.0, 1.2), (34.0, -4.0, 4.0, 1.4)]  # s, from, to, m/s
CANDUMP = re.compile(r"^\((\d+\.\d+)\)\s+\S+\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s*(\S*)")


def pacing_scenario(out: Path) -> Path:
    """person_behind_rack with the person (and two more further on) pacing across the lane."""
    import yaml

    data = yaml.safe_load((REPO_ROOT / BASE_SCENARIO).read_text())
    data["name"], data["duration_s"] = "person_behind_rack_pacing", 600
    data["description"] = "bench_reaction: person_behind_rack, persons pacing across the lane"
    data["actors"] = [a for a in data["actors"] if a["kind"] != "person"] + [
        {
            "kind": "person",
            "path": [{"route_s_m": s_m, "lateral_m": a}, {"route_s_m": s_m, "lateral_m": b}],
            "speed_mps": v,
            "loop": True,
        }
        for s_m, a, b, v in PACING
    ]
    out.mkdir(parents=True, exist_ok=True)
    path = out / "person_behind_rack_pacing.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class CommandTap:
    """Monitor listener: keeps the first command of every state change and each command's decide cost."""

    def __init__(self) -> None:
        from forksense.contracts.messages import SafetyCommand

        self.kind = SafetyCommand
        self.prev_state: int | None = None
        self.transitions: list[dict] = []
        self.decide_ms: list[float] = []

    def __call__(self, msg) -> None:
        if not isinstance(msg, self.kind):
            return  # the monitor also hands over the sim pose
        h = msg.header
        safety = h.stages[-1] if h.stages else None
        if safety is not None and safety.stage == "safety":
            self.decide_ms.append((safety.end_ns - safety.start_ns) / 1e6)
        if msg.state != self.prev_state:
            self.transitions.append(
                {
                    "state": int(msg.state),
                    "reason_bits": int(msg.reason_bits),
                    "stamp_ns": int(h.stamp_ns),
                    "decide_start_ns": int(safety.start_ns) if safety else int(h.publish_ns),
                    "publish_ns": int(h.publish_ns),
                    "perception": len(h.stages) >= 2,
                }
            )
        self.prev_state = msg.state


def can_safety_frames(path: Path) -> list[tuple[float, int]]:
    """(candump wall-clock time s, State) of every SafetyCommand frame the safety stage sent."""
    from forksense.can import dbc

    codec = dbc.CanCodec(dbc.load_database())
    frame_id = codec.safety.frame_id
    out = []
    for line in path.read_text(errors="replace").splitlines():
        hit = CANDUMP.match(line)
        if not hit or int(hit.group(2), 16) != frame_id or hit.group(4) not in ("", "T"):
            continue
        try:
            out.append((float(hit.group(1)), int(codec.decode_safety(bytes.fromhex(hit.group(3))).state)))
        except (ValueError, dbc.FrameError):
            continue  # a torn last line when the process was stopped
    return out


def stop_events(transitions: list[dict], frames: list[tuple[float, int]]) -> list[dict]:
    """Transitions into STOP by PERSON_STOP / OBSTACLE_STOP, each matched to its first STOP CAN frame."""
    from forksense.can import dbc

    cause = int(dbc.Reason.PERSON_STOP | dbc.Reason.OBSTACLE_STOP)
    stop = int(dbc.SafetyState.STOP)
    times = np.asarray([t for t, _ in frames])
    events = []
    for i, tr in enumerate(transitions):
        if tr["state"] != stop or not tr["reason_bits"] & cause or i == 0 or not tr["perception"]:
            continue
        start_s = tr["decide_start_ns"] / 1e9
        k = int(np.searchsorted(times, start_s))
        can_s = next((t for t, s in frames[k:] if s == stop), None)
        if can_s is None:
            continue  # stopped before the frame went out
        reasons = dbc.Reason(tr["reason_bits"])
        events.append(
            {
                "reason": str(reasons.name) if reasons.name else repr(reasons),
                # with stale input the command's stamp is the stale sensor's, not the scan that showed it
                "stale": bool(reasons & dbc.Reason.STALE_INPUT),
                "reaction_ms": (can_s - tr["stamp_ns"] / 1e9) * 1e3,
                "capture_to_decision_ms": (tr["decide_start_ns"] - tr["stamp_ns"]) / 1e6,
                "decision_to_can_ms": (can_s - start_s) * 1e3,
            }
        )
    return events


def one_run(index: int, args, model: Path) -> tuple[list[dict], list[float], dict]:
    from services.launcher.demo import LiveGraph
    from services.launcher.run import prepare_demo

    out = (args.out / f"run{index}").resolve()
    without = frozenset({"recorder"}) if args.no_recorder else frozenset()
    setup = prepare_demo(out, model, args.scenario, without=without)
    tap = CommandTap()
    load0 = os.getloadavg()[0]
    with LiveGraph(setup.sup, setup.settings) as live:
        live.monitor.listeners.append(tap)
        time.sleep(args.duration)
        e2e = list(live.monitor.obs.end_to_end_ms)
    time.sleep(0.5)  # the safety process's log writer has stopped with it
    (out / "transitions.json").write_text(json.dumps(tap.transitions) + "\n")  # raw, for --analyse
    (out / "decide_ms.json").write_text(json.dumps([round(v, 3) for v in tap.decide_ms]) + "\n")
    events = stop_events(tap.transitions, can_safety_frames(out / "can.log"))
    info = {"load1_start": load0, "load1_end": os.getloadavg()[0], "e2e_n": len(e2e)}
    info["e2e_p50_ms"] = float(np.median(e2e)) if e2e else None
    (out / "reaction.json").write_text(json.dumps({"events": events, "info": info}, indent=2) + "\n")
    return events, tap.decide_ms, info


def analyse(out: Path) -> tuple[list[dict], list[float], list[dict]]:
    """Events again from the files runs left in OUT/run*/ (transitions.json, can.log, reaction.json)."""
    events, decide_ms, infos = [], [], []
    for run in sorted(out.glob("run*/transitions.json")):
        d = run.parent
        events += stop_events(json.loads(run.read_text()), can_safety_frames(d / "can.log"))
        if (d / "decide_ms.json").is_file():
            decide_ms += json.loads((d / "decide_ms.json").read_text())
        infos.append(json.loads((d / "reaction.json").read_text())["info"])
    return events, decide_ms, infos


def pct(values: list[float]) -> str:
    if not values:
        return "- | - | -"
    p50, p99 = np.percentile(values, [50, 99])
    return f"{p50:.0f} | {p99:.0f} | {max(values):.0f}"


def report(events: list[dict], decide_ms: list[float], infos: list[dict], args) -> str:
    lines = [
        f"reaction, scenario {args.scenario}, {len(infos)} run(s) x {args.duration:.0f} s, "
        f"{sum(not e['stale'] for e in events)} STOP event(s) (PERSON_STOP/OBSTACLE_STOP); "
        "CPU-only profile (safety_cpu.yaml), "
        f"{os.cpu_count()} cores, shared; recorder {'off' if args.no_recorder else 'on'}",
        "",
        "| quantity | n | p50 ms | p99 ms | max ms |",
        "|---|---:|---:|---:|---:|",
    ]
    clean = [e for e in events if not e["stale"]]
    for key, name in (
        ("reaction_ms", "capture -> first STOP CAN frame"),
        ("capture_to_decision_ms", "capture -> decision start"),
        ("decision_to_can_ms", "decision start -> CAN frame"),
    ):
        v = [e[key] for e in clean]
        lines.append(f"| {name} | {len(v)} | {pct(v)} |")
    stale = [e["reaction_ms"] for e in events if e["stale"]]
    lines.append(
        f"| (left out: STOP with STALE_INPUT too, oldest-input stamp) | {len(stale)} | {pct(stale)} |"
    )
    lines.append(f"| policy decision (safety stage, all commands) | {len(decide_ms)} | {pct(decide_ms)} |")
    lines.append("")
    for i, info in enumerate(infos):
        p50 = f"{info['e2e_p50_ms']:.0f} ms" if info["e2e_p50_ms"] is not None else "-"
        lines.append(
            f"run {i}: capture-to-command p50 {p50} (n={info['e2e_n']}), "
            f"load average {info['load1_start']:.1f} -> {info['load1_end']:.1f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", help=f"scenario YAML (default: {BASE_SCENARIO} with pacing persons)")
    p.add_argument("--duration", type=float, default=120.0, help="seconds per run (default 120)")
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--model", type=Path, help="ONNX model (default: the shipped one)")
    p.add_argument("--out", type=Path, default=Path("/tmp/fk_bench_reaction"))
    p.add_argument("--no-recorder", action="store_true", help="leave the rerun recorder out")
    p.add_argument("--analyse", action="store_true", help="no run: re-read the runs already in OUT")
    args = p.parse_args(argv)
    if args.analyse:
        args.scenario = args.scenario or "(as run)"
        print(report(*analyse(args.out), args))
        return 0
    from services.launcher.run import shipped_model

    model = args.model or shipped_model()
    if model is None or not Path(model).is_file():
        print("bench_reaction: no model (models/shipped/*.onnx missing; pass --model)", file=sys.stderr)
        return 2
    args.scenario = args.scenario or str(pacing_scenario(args.out.resolve()))
    events, decide_ms, infos = [], [], []
    for i in range(args.runs):
        ev, dm, info = one_run(i, args, Path(model))
        print(f"run {i}: {len(ev)} event(s): {[round(e['reaction_ms']) for e in ev]} ms", flush=True)
        events, decide_ms, infos = events + ev, decide_ms + dm, infos + [info]
    text = report(events, decide_ms, infos, args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "reaction.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
