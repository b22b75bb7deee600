"""Recordings as the graph's sensors: `forksense demo --recording front=A.osf[,rear_down=B.pcap]`.

`parse_recordings` reads the mapping (sensor name = file, `@N` picks sensor N of a multi-sensor file;
the same file named for several sensors gives them its sensors in order). `recording_overrides` turns it
into per-service overrides of a graph: each named sensor's ingest reads its recording (paced at the
recorded rate times `rate`, stamps shifted to the wall clock by one offset per pass so the recorded
spacing is kept and the safety stage's staleness checks see live data; `original_stamps` keeps them as
recorded), a finished recording stays finished unless `loop`; sensors not named are left out of the
graph (ingest, preprocess) and out of the pairing and the recorder, so nothing simulated mixes in.
`--mounts` gives every preprocess and the recorder that mounts file. Pure: no processes, no Zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forksense.config import ConfigError
from services.launcher.graph import Graph, ServiceSpec

INGEST = "services.ingest.service"
PREPROCESS = "services.preprocess.service"
INFERENCE = "services.inference.service"
RECORDER = "services.recorder.service"


@dataclass(frozen=True)
class RecordingInput:
    sensor: str
    path: Path
    sensor_index: int  # which sensor of the file


def parse_recordings(text: str, flag: str = "--recording") -> list[RecordingInput]:
    """`front=A.osf,rear_down=B.pcap` (or `front=A.osf@0,rear_down=A.osf@1`) as RecordingInputs."""
    out: list[RecordingInput] = []
    used: dict[Path, int] = {}
    for item in (p.strip() for p in text.split(",") if p.strip()):
        sensor, sep, file = item.partition("=")
        if not sep or not sensor or not file:
            raise ConfigError(f"{flag} {item!r}: expected SENSOR=FILE, e.g. front=drive.osf")
        file, at, index = file.partition("@")
        if at and not index.isdigit():
            raise ConfigError(f"{flag} {item!r}: @{index} is not a sensor index (e.g. @1)")
        path = Path(file).expanduser().resolve()
        k = int(index) if at else used.get(path, 0)
        used[path] = k + 1
        out.append(RecordingInput(sensor, path, k))
    names = [r.sensor for r in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if not out or dupes:
        raise ConfigError(f"{flag}: {'sensor named twice: ' + dupes[0] if dupes else 'no recording given'}")
    return out


def ingest_sensor(spec: ServiceSpec) -> str:
    return str(spec.set.get("sensor") or spec.name.removeprefix("ingest_"))


def _sensor_of(spec: ServiceSpec) -> str:
    return str(spec.set.get("sensor") or spec.name.split("_", 1)[-1])


def recording_source(r: RecordingInput, rate: float, loop: bool, original_stamps: bool) -> dict[str, Any]:
    return {
        "kind": "recording",
        "path": str(r.path),
        "sensor_index": r.sensor_index,
        "rate": rate,
        "loop": loop,
        "restamp": not original_stamps,
    }


def apply_recordings(
    graph: Graph,
    recordings: list[RecordingInput],
    rate: float = 1.0,
    loop: bool = False,
    original_stamps: bool = False,
) -> list[str]:
    """Point the graph's ingest services at the recordings (in place); returns the sensors kept."""
    by_sensor = {r.sensor: r for r in recordings}
    ingests = {ingest_sensor(s): s for s in graph.services if s.module == INGEST}
    unknown = sorted(set(by_sensor) - set(ingests))
    if unknown:
        raise ConfigError(
            f"--recording names sensor {unknown[0]!r}; graph {graph.name} has sensors {sorted(ingests)}"
        )
    dropped = set(ingests) - set(by_sensor)
    graph.services = [
        s for s in graph.services if not (s.module in (INGEST, PREPROCESS) and _sensor_of(s) in dropped)
    ]
    kept = [s for s in ingests if s in by_sensor]
    for s in graph.services:
        if s.module == INGEST:
            s.set = {k: v for k, v in s.set.items() if not k.startswith("source")}  # sim-only keys
            s.set["source"] = recording_source(by_sensor[ingest_sensor(s)], rate, loop, original_stamps)
            s.set["publish_truth"] = False
            if not loop:  # a finished recording is done, not a crash to restart
                s.restart = s.restart.model_copy(update={"policy": "on-failure"})
        elif s.module == INFERENCE:
            s.set["pairing.sensors"] = kept
        elif s.module == RECORDER:
            s.set["sensors"] = kept
    return kept


def apply_mounts(graph: Graph, mounts: Path) -> None:
    """Every preprocess and the recorder take their sensor poses from `mounts`."""
    for s in graph.services:
        if s.module in (PREPROCESS, RECORDER):
            s.set["mounts_file"] = str(mounts.resolve())
