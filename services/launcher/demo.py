"""The demo run: supervise the graph, watch it, then write summary.json and judge the run.

Success means the pipeline ran end to end: scans came in from both sensors, frames were segmented, the
safety stage sent its cyclic CAN frame, and the recording and the CAN log were written.
"""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path

import numpy as np

from forksense.can import dbc
from forksense.config import ServiceSettings
from node.runtime import Service
from services.launcher import reactions as R
from services.launcher.graph import Graph
from services.launcher.monitor import Monitor, Observed, summarise
from services.launcher.preflight import _config
from services.launcher.supervisor import Supervisor

CANDUMP_LINE = re.compile(r"^\((\d+\.\d+)\)\s+\S+\s+([0-9A-Fa-f]+)#\S*\s*(\S*)")


def can_frame_times(path: Path, frame_id: int) -> list[float]:
    """Timestamps (s) of the frames with `frame_id` the logging process sent ('T') or of every such frame
    when the log does not say, in file order."""
    if not path.is_file():
        return []
    times = []
    for line in path.read_text(errors="replace").splitlines():
        hit = CANDUMP_LINE.match(line)
        if hit and int(hit.group(2), 16) == frame_id and hit.group(3) in ("T", ""):
            times.append(float(hit.group(1)))
    return times


def count_can_frames(path: Path, frame_id: int) -> int:
    return len(can_frame_times(path, frame_id))


def can_period_ms(times: list[float]) -> dict:
    """The cyclic frame's period on the bus side: p50, p99 and the largest gap between two frames."""
    gaps = np.diff(np.asarray(times)) * 1e3 if len(times) > 1 else np.zeros(0)
    if not gaps.size:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    pct = np.percentile(gaps, [50, 99])
    return {
        "p50": round(float(pct[0]), 2),
        "p99": round(float(pct[1]), 2),
        "max": round(float(gaps.max()), 2),
        "n": int(gaps.size),
    }


def judge(summary: dict, out: Path) -> list[str]:
    """What went wrong, as lines; empty when the run counts as a success."""
    problems = []
    for sensor, n in summary["frames_in"].items():
        if n == 0:
            problems.append(f"no scans from sensor {sensor}")
    if summary["frames_segmented"] == 0:
        problems.append("no frame was segmented")
    if summary["can_frames_sent"] == 0:
        problems.append("no SafetyCommand frame in can.log")
    rrd = sorted(out.glob("recording*.rrd"))
    if not rrd or sum(p.stat().st_size for p in rrd) == 0:
        problems.append("no recording.rrd written")
    for name, info in summary["processes"].items():
        if info.get("error"):
            problems.append(f"process {name} stopped on a configuration error: {info['error']}")
        elif info["gave_up"]:
            problems.append(f"process {name} died and was not restarted")
    return problems


def write_latency(obs, path: Path) -> None:
    """The raw samples behind summary.json's percentiles (bench/latency_report.py reads them)."""
    raw = {
        "stage_ms": {k: list(v) for k, v in sorted(obs.stage_ms.items())},
        "end_to_end_ms": obs.end_to_end_ms,
    }
    path.write_text(json.dumps(raw) + "\n")


def run_figures(graph: Graph, obs: Observed) -> dict:
    """summary.json's `vehicle`, `reactions` and `reaction` (their statistics): how far and fast the
    simulated truck went, and how the safety stage answered each scripted person stepping into its path
    (services/launcher/reactions.py). Reactions need a simulated sensor with a scenario and a safety
    service in the graph; otherwise the list stays empty and `reaction.why` says what was missing."""
    figures: dict = {"vehicle": R.vehicle_summary(obs.poses), "reactions": []}
    ingest = next((s for s in graph.services if s.module == "services.ingest.service"), None)
    safety = next((s for s in graph.services if s.module == "services.safety.service"), None)
    src = getattr(_config(graph, ingest), "source", None) if ingest else None
    scenario_path, epoch_ns = getattr(src, "scenario_path", None), getattr(src, "epoch_ns", None)
    if safety is None or not scenario_path or epoch_ns is None:
        figures["reaction"] = {"why": "no simulated sensor with a scenario clock, or no safety service"}
        return figures
    from forksense.scenario import load_scenario

    entries = R.reactions(
        load_scenario(scenario_path),
        epoch_ns,
        obs.poses,
        obs.states,
        _config(graph, safety).policy,
        int(src.period_ms * 1e6),
        src.phase_lock,
        obs.t0_ns,
    )
    figures["reactions"], figures["reaction"] = entries, R.reaction_stats(entries)
    return figures


class Demo:
    def __init__(self, graph: Graph, sup: Supervisor, settings: ServiceSettings, out: Path, model: str):
        self.graph, self.sup, self.settings, self.out, self.model = graph, sup, settings, out, model
        self.summary: dict = {}
        self.title_extra = ""  # e.g. the live viewer's URL, shown in the status table's title
        self.sensors = [
            s.set.get("sensor") or s.name.removeprefix("ingest_")
            for s in graph.services
            if s.module == "services.ingest.service"
        ]

    def run(self, duration_s: float, live: bool, stop: threading.Event) -> int:
        from services.launcher.view import LiveView

        view = LiveView(live, title=f"forksense demo ({duration_s:.0f} s) -> {self.out}{self.title_extra}")
        svc: Service | None = None
        monitor: Monitor | None = None
        try:
            self.sup.start()
            svc = Service("launcher", self.settings).open()
            monitor = Monitor(svc, {int(r): r.name for r in dbc.Reason})
            t_end = time.monotonic() + duration_s
            with view:
                while not stop.is_set() and time.monotonic() < t_end and not self.sup.config_errors():
                    for line in self.sup.poll():
                        view.note(line)
                    monitor.poll()
                    view.update(monitor.obs, self.sup, t_end - time.monotonic())
                    stop.wait(0.1)
                monitor.poll()
        finally:
            self.sup.stop()  # each service's final Health ("stopped") carries its final counters
            if monitor is not None:  # so the summary's counts are all final, not a second apart
                monitor.wait_stopped([st.spec.name for st in self.sup.states], timeout_s=2.0)
            if svc is not None:
                svc.close()
        return self._finish(monitor)

    def _finish(self, monitor: Monitor) -> int:
        frame_id = dbc.load_database().get_message_by_name("SafetyCommand").frame_id
        can_times = can_frame_times(self.out / "can.log", frame_id)
        can_frames = len(can_times)
        summary = summarise(monitor.obs, self.sensors, can_frames, self.model)
        summary.update(run_figures(self.graph, monitor.obs))
        summary["can_period_ms"] = can_period_ms(can_times)
        safety_counters = summary["services"].get("safety", {}).get("counters", {})
        summary["deadline_misses"] = int(safety_counters.get("deadline_miss", 0))
        summary["processes"] = {
            st.spec.name: {
                "restarts": st.restarts,
                "exit_codes": st.exit_codes,
                "gave_up": st.gave_up
                and not (st.exit_codes[-1:] == [0] and st.spec.restart.policy != "always"),
                "error": st.last_error if st.config_error else "",
            }
            for st in self.sup.states
        }
        for name, info in summary["services"].items():  # stopped by the demo and exited 0: a clean stop
            st = next((st for st in self.sup.states if st.spec.name == name), None)
            clean = st is not None and st.popen is not None and st.popen.returncode == 0
            info["ok"] = info["ok"] or (info["status"] in ("stopped", "end of source") and clean)
        summary["problems"] = judge(summary, self.out)
        self.summary = summary
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        write_latency(monitor.obs, self.out / "latency.json")
        for p in summary["problems"]:
            print(f"forksense demo: {p}")
        return 0 if not summary["problems"] else 1


class LiveGraph:
    """A started graph with its monitor polled on a thread: the programmatic API of tests/system and
    bench/soak.py (start the graph, kill a service, watch the safety commands, stop everything)."""

    def __init__(self, sup: Supervisor, settings: ServiceSettings, poll_s: float = 0.02) -> None:
        self.sup, self.settings, self.poll_s = sup, settings, poll_s
        self.svc: Service | None = None
        self.monitor: Monitor | None = None
        self.events: list[tuple[float, str]] = []  # (time.time(), supervisor line)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="livegraph", daemon=True)

    def __enter__(self) -> LiveGraph:
        self.sup.start()
        try:
            self.svc = Service("launcher", self.settings).open()
            self.monitor = Monitor(self.svc, {int(r): r.name for r in dbc.Reason})
        except BaseException:
            self.sup.stop()
            raise
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.sup.stop()
        if self.svc is not None:
            self.svc.close()

    def _loop(self) -> None:
        while not self._stop.wait(self.poll_s):
            self.events.extend((time.time(), line) for line in self.sup.poll())
            self.monitor.poll()  # type: ignore[union-attr]

    def wait_for(self, predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
        """True as soon as predicate() is true; False after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll_s)
        return bool(predicate())
