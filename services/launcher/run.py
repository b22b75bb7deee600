"""`forksense up` and `forksense demo`: graph -> routers + service processes under the supervisor."""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from forksense.config import ConfigError, ServiceSettings, ZenohSettings
from forksense.paths import REPO_ROOT
from services.launcher.graph import (
    Graph,
    RestartPolicy,
    check_service_configs,
    load_graph,
    model_overrides,
    resolve,
    service_argv,
    service_sets,
)
from services.launcher.supervisor import ProcessSpec, Supervisor

DEFAULT_DEMO_GRAPH = "deploy/graphs/demo.yaml"
DEFAULT_SCENARIO = "deploy/scenarios/default.yaml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_specs(graph: Graph, units: list[str] | None, extra: dict[str, dict[str, Any]] | None = None):
    """Routers first (one per unit run here), then the services in graph order."""
    run_units = [u for u in graph.units if not units or u.name in units]
    specs = []
    for u in run_units:
        argv = ["-m", "services.launcher.router"]
        if u.router.config:
            argv += ["--config", str(resolve(u.router.config))]
        argv += [a for e in u.router.listen for a in ("--listen", e)]
        argv += [a for e in u.router.connect for a in ("--connect", e)]
        specs.append(ProcessSpec(f"router_{u.name}", argv, RestartPolicy(policy="always"), 2.0))
    names = {u.name for u in run_units}
    for s in graph.services:
        if s.unit in names:
            argv = service_argv(graph, s, (extra or {}).get(s.name))
            specs.append(ProcessSpec(s.name, argv, s.restart, s.stop_timeout_ms / 1000, s.env, s.nice))
    return specs


class StopSignal:
    """SIGINT/SIGTERM set a flag the main loop watches (the supervisor then stops the processes)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.event.set())


def apply_overrides(graph: Graph, extra: dict[str, dict[str, Any]]) -> None:
    for s in graph.services:
        s.set.update(extra.get(s.name, {}))


def run_up(args: argparse.Namespace) -> int:
    from services.launcher import outputs, sources
    from services.launcher.preflight import preflight
    from services.launcher.viewer import Viewer

    try:
        graph = load_graph(args.graph)
        unknown = sorted(set(args.unit or []) - {u.name for u in graph.units})
        if unknown:
            raise ConfigError(f"{args.graph}: no unit named {unknown[0]}")
        if getattr(args, "mounts", None):
            sources.apply_mounts(graph, args.mounts)
        apply_overrides(graph, model_overrides(graph))
        apply_overrides(graph, service_sets(getattr(args, "set", []), graph))
        viewer = Viewer.plan(getattr(args, "viewer", "none"))
        apply_overrides(graph, viewer.overrides(graph_on(graph, args.unit)))
        check_service_configs(graph, args.graph)
        preflight(graph, args.graph)
        viewer.for_graph(graph_on(graph, args.unit))
    except ConfigError as exc:
        print(f"forksense up: {exc}", file=sys.stderr)
        return 2
    stop = StopSignal()
    sup = Supervisor(process_specs(graph, args.unit), log_dir=args.logs)
    deadline = time.monotonic() + args.duration if args.duration else None
    try:
        with viewer:  # started before the graph, stopped after it
            for line in viewer.lines():
                print(f"forksense up: {line}", file=sys.stderr)
            print(f"forksense up: {graph.name}: starting {len(sup.states)} processes", file=sys.stderr)
            try:
                sup.start()
                while not stop.event.wait(0.2) and not sup.config_errors():
                    for line in sup.poll():
                        print(f"forksense up: {line}", file=sys.stderr)
                    if deadline and time.monotonic() > deadline:
                        break
            finally:
                sup.stop()
    except ConfigError as exc:  # the viewer could not start: nothing of the graph was started
        print(f"forksense up: {exc}", file=sys.stderr)
        return 2
    return _up_result(graph, sup, outputs)


def _up_result(graph: Graph, sup: Supervisor, outputs) -> int:
    errors = sup.config_errors()
    for line in errors:
        print(f"forksense up: {line}", file=sys.stderr)
    lines, recorded = outputs.report(graph)
    print(
        "forksense up: all processes stopped; files written:"
        if lines
        else "forksense up: all processes stopped; no files written",
        file=sys.stderr,
    )
    for line in lines:
        print(line, file=sys.stderr)
    if not recorded:
        print("forksense up: the recorder wrote nothing", file=sys.stderr)
    return 2 if errors else (1 if not recorded else 0)


def graph_on(graph: Graph, units: list[str] | None) -> Graph:
    """The part of `graph` whose services run on `units` (all when None): a viewer started here can
    only serve the recorders started here."""
    if not units:
        return graph
    return graph.model_copy(update={"services": [s for s in graph.services if s.unit in units]})


def shipped_model() -> Path | None:
    found = sorted((REPO_ROOT / "models" / "shipped").glob("*.onnx"))
    found = [p for p in found if "int8" not in p.name]
    return found[0] if found else None


def demo_overrides(out: Path, scenario: str, port: int) -> dict[str, dict[str, Any]]:
    scenario_path = str(resolve(Path(scenario)))
    sim = {"source.scenario_path": scenario_path, "source.epoch_ns": time.time_ns()}  # one scenario clock
    return {
        "ingest_front": sim,
        "ingest_rear_down": sim,
        "vehicle_sim": {"scenario": scenario_path},
        "safety": {"can.log_path": str(out / "can.log")},
        "recorder": {"file.path": str(out / "recording.rrd")},
    }


class DemoSetup(NamedTuple):
    """A demo graph ready to start: what `forksense demo` runs, also used by tests/system and bench/."""

    graph: Graph
    sup: Supervisor
    settings: ServiceSettings  # for a launcher-side Service (monitor, fault injection) on the graph's router
    out: Path
    model: Path


def clear_demo_outputs(out: Path) -> list[Path]:
    """Remove what an earlier demo run wrote into `out` (its recordings, can.log, summary and process
    logs): the recorder and the CAN log never truncate a file (a restarted service goes on after what
    it wrote), so without this a second run would add to the first one's files. Nothing else is touched."""
    gone = [*out.glob("recording*.rrd"), *out.glob("can.log"), *out.glob("summary.json")]
    gone += list((out / "logs").glob("*.log"))
    for path in gone:
        path.unlink(missing_ok=True)
    return gone


def prepare_demo(
    out: Path,
    model: Path,
    scenario: str = DEFAULT_SCENARIO,
    graph_path: str = DEFAULT_DEMO_GRAPH,
    extra: dict[str, dict[str, Any]] | None = None,
    without: frozenset[str] = frozenset(),
    adjust: Callable[[Graph], object] | None = None,
) -> DemoSetup:
    """Load and check the demo graph with a free router port and outputs under `out`; starts nothing.
    `extra` adds per-service config overrides, `without` leaves services out (tests, benchmarks),
    `adjust` changes the graph last (recordings as its sensors, a mounts file: launcher/sources.py)."""
    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    clear_demo_outputs(out)
    port = free_port()
    graph = load_graph(graph_path)
    graph.units[0].router.listen = [f"tcp/127.0.0.1:{port}"]
    apply_overrides(graph, model_overrides(graph, Path(model).resolve()))
    apply_overrides(graph, demo_overrides(out, scenario, port))
    apply_overrides(graph, extra or {})
    graph.services = [s for s in graph.services if s.name not in without]
    if adjust is not None:
        adjust(graph)
    check_service_configs(graph, graph_path)
    sup = Supervisor(process_specs(graph, None), log_dir=out / "logs", echo=None)
    zenoh = ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"])
    return DemoSetup(graph, sup, ServiceSettings(vehicle=graph.vehicle, zenoh=zenoh), out, Path(model))


def demo_viewer(args: argparse.Namespace):
    """The demo's --viewer and --set: the planned viewer and the per-service overrides they make."""
    from services.launcher.viewer import Viewer

    graph = load_graph(args.graph)
    extra = service_sets(getattr(args, "set", []), graph)
    viewer = Viewer.plan(getattr(args, "viewer", "none"))
    for name, keys in viewer.overrides(graph).items():
        extra.setdefault(name, {}).update(keys)
    apply_overrides(graph, extra)
    return viewer.for_graph(graph), extra


def run_demo(args: argparse.Namespace) -> int:
    from services.launcher import outputs
    from services.launcher.demo import Demo
    from services.launcher.preflight import preflight

    model = args.model or shipped_model()
    try:
        if model is None:
            raise ConfigError(f"no model given and none shipped in {REPO_ROOT / 'models' / 'shipped'}")
        viewer, extra = demo_viewer(args)
        with viewer:  # started first (its URL can be opened at once), stopped after the graph
            for line in viewer.lines():
                print(f"forksense demo: {line}", file=sys.stderr)
            d = prepare_demo(
                args.out, Path(model), args.scenario, args.graph, extra=extra, adjust=demo_adjust(args)
            )
            preflight(d.graph, args.graph, d.model)
            demo = Demo(d.graph, d.sup, d.settings, d.out, d.model.name)
            demo.title_extra = f"   viewer: {viewer.url}" if viewer.kind != "none" else ""
            code = demo.run(args.duration, live=not args.no_live, stop=StopSignal().event)
    except ConfigError as exc:
        print(f"forksense demo: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(demo.summary, indent=2) if args.no_live else f"summary: {d.out / 'summary.json'}")
    from services.launcher.latency_plot import write_histogram

    if (d.out / "latency.json").is_file():
        write_histogram(d.out / "latency.json", d.out / "latency.png")
    lines, _ = outputs.report(d.graph, [d.out / n for n in ("summary.json", "latency.json", "latency.png")])
    print("files written:", *lines, sep="\n")
    errors = d.sup.config_errors()
    for line in errors:
        print(f"forksense demo: {line}", file=sys.stderr)
    return 2 if errors else code


def demo_adjust(args: argparse.Namespace) -> Callable[[Graph], object] | None:
    """The graph change that --recording / --loop / --rate / --mounts ask for (None: the plain demo)."""
    from services.launcher import sources

    recordings = getattr(args, "recording", None)
    mounts = getattr(args, "mounts", None)
    if not recordings and not mounts:
        return None
    parsed = sources.parse_recordings(recordings) if recordings else None

    def adjust(graph: Graph) -> None:
        if parsed:
            sources.apply_recordings(graph, parsed, args.rate, args.loop, args.original_stamps)
        if mounts:
            sources.apply_mounts(graph, mounts)

    return adjust
