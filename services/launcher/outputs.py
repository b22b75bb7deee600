"""What a run wrote: the recorder's .rrd series and the CAN logs named in the graph's configs.

`up` and `demo` end by listing these files with their sizes, and fail when the recorder wrote nothing
(a run whose recording is empty cannot be looked at afterwards). Pure: reads configs and file sizes.
"""

from __future__ import annotations

from pathlib import Path

from forksense.config import ConfigError
from services.launcher.graph import Graph
from services.launcher.preflight import _config

RECORDER = "services.recorder.service"


def _series(path: Path) -> list[Path]:
    """recording.rrd and its rotations recording.001.rrd, ... (what the recorder's sink writes)."""
    return sorted({path, *path.parent.glob(f"{path.stem}.*{path.suffix}")})


def output_files(graph: Graph) -> tuple[list[Path], list[Path]]:
    """(the recorder's .rrd files, every other output file named in a config), existing or not."""
    rrd: list[Path] = []
    other: list[Path] = []
    for s in graph.services:
        try:
            cfg = _config(graph, s)
        except ConfigError:
            continue
        if cfg is None:
            continue
        if s.module == RECORDER:
            rrd += _series(Path(cfg.file.path))
        can = getattr(cfg, "can", None)
        if getattr(can, "log_path", None):
            other.append(Path(can.log_path))
    return rrd, other


def report(graph: Graph, extra: list[Path] = ()) -> tuple[list[str], bool]:
    """Lines 'PATH  SIZE' of the files written, and whether the recorder (if any) wrote something."""
    rrd, other = output_files(graph)
    lines = []
    for p in [*rrd, *other, *extra]:
        if p.is_file():
            lines.append(f"  {p}  {p.stat().st_size / 1e6:.1f} MB")
    has_recorder = any(s.module == RECORDER for s in graph.services)
    recorded = any(p.is_file() and p.stat().st_size > 0 for p in rrd)
    return lines, recorded or not has_recorder
