"""Pre-flight of a graph before any process starts (`forksense up`, `forksense demo`).

Every file a service will open is opened here first: recordings (and whether their sensor mode fits the
model: rows and width), live sensors' metadata, scenarios, the model and its card (which then runs one
dummy batch at each width it accepts). The first problem is a ConfigError of one line naming the service
and the file, so a bad input stops the launch instead of a service that crash-loops on it. Mounts files
and configs are checked by the config models themselves (graph.check_service_configs).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from forksense.config import ConfigError, load
from forksense.contracts.modelcard import InputSpec, ModelCard, card_path
from services.launcher.graph import Graph, ServiceSpec, config_model, resolve


def _config(graph: Graph, s: ServiceSpec) -> Any:
    model = config_model(s.module)
    return None if model is None else load(model, resolve(s.config), {"vehicle": graph.vehicle, **s.set})


def recording_fits(path: str | Path, index: int, spec: InputSpec | None, meta: str | None = None) -> str:
    """'128 x 1024 @ 10 Hz' of sensor `index` of a recording; ConfigError if unreadable or unfit."""
    from forksense.lidar import ouster_io

    try:
        with ouster_io.open_recording(path, meta=meta) as rec:
            metas = rec.metadata_json
    except ouster_io.RecordingError as exc:
        raise ConfigError(str(exc)) from None
    if index >= len(metas):
        raise ConfigError(f"{path}: has {len(metas)} sensor(s), no sensor index {index}")
    return _mode_fits(ouster_io.metadata_summary(metas[index]), spec, str(path))


def _mode_fits(summary: dict, spec: InputSpec | None, where: str) -> str:
    rows, cols = summary["rows"], summary["columns"]
    mode = f"{rows} x {cols} @ {summary['fps']} Hz"
    problem = spec.shape_mismatch(rows, cols, f"{where} ({summary['product']})") if spec else None
    if problem:
        raise ConfigError(problem)
    return mode


def check_ingest(cfg: Any, spec: InputSpec | None) -> None:
    from forksense.lidar import ouster_io
    from services.ingest.sources import OusterLiveSource, RecordingSource, SimSource

    src = cfg.source
    if isinstance(src, RecordingSource):
        recording_fits(src.path, src.sensor_index, spec, src.metadata_path)
    elif isinstance(src, OusterLiveSource):
        try:
            meta = Path(src.metadata_path).read_text()
            summary = ouster_io.metadata_summary(meta)
        except OSError as exc:
            raise ConfigError(f"{src.metadata_path}: cannot read sensor metadata ({exc.strerror})") from None
        except ouster_io.RecordingError as exc:
            raise ConfigError(str(exc)) from None
        _mode_fits(summary, spec, f"live sensor {cfg.sensor} ({src.metadata_path})")
    elif isinstance(src, SimSource):
        if spec is not None and (problem := spec.shape_mismatch(src.rows, src.columns, "simulated sensor")):
            raise ConfigError(problem)
        if src.scenario_path:
            check_scenario(src.scenario_path)


def check_scenario(path: str | Path) -> None:
    from forksense.scenario import ScenarioError, load_scenario

    if not Path(path).is_file():
        raise ConfigError(f"{path}: no such scenario file")
    try:
        load_scenario(path)
    except ScenarioError as exc:
        raise ConfigError(str(exc)) from None


def check_model(path: Path) -> ModelCard:
    """The card loads and matches the file, and the model runs one dummy batch at every width it takes."""
    import numpy as np

    from services.inference.config import RuntimeConfig
    from services.inference.runtime import InferenceRuntime, ModelError

    if not path.is_file():
        raise ConfigError(f"{path}: no such model file")
    if not card_path(path).is_file():
        raise ConfigError(f"{path}: its model card {card_path(path).name} is missing beside it")
    cfg = RuntimeConfig(model_path=path, providers=("CPUExecutionProvider",), warmup_runs=0, io_binding=False)
    try:
        rt = InferenceRuntime(cfg, None)
        c, h, _ = rt.input_shape
        for w in rt.widths:
            rt.run(np.zeros((1, c, h, w), np.float32))
    except ModelError as exc:
        raise ConfigError(str(exc)) from None
    except Exception as exc:  # the model loads but does not run: say so before starting anything
        raise ConfigError(
            f"{path}: the model fails on a dummy batch: {str(exc).splitlines()[0][:200]}"
        ) from None
    return rt.info.card


def preflight(graph: Graph, graph_path: str | Path, model: Path | None = None) -> None:
    """ConfigError (one line, naming the service) at the first input that would stop a service."""
    model = resolve(model or graph.model)
    spec = _card(model).input if model is not None else None  # cheap checks first, the model run last
    for s in graph.services:
        try:
            cfg = _config(graph, s)
            if cfg is None:
                continue
            if s.module == "services.ingest.service":
                check_ingest(cfg, spec)
            elif s.module == "services.vehicle.service" and getattr(cfg, "scenario", None):
                check_scenario(cfg.scenario)
        except ConfigError as exc:
            raise ConfigError(f"{graph_path}: service {s.name}: {exc}") from None
    if model is not None:
        check_model(model)


def _card(model: Path) -> ModelCard:
    if not model.is_file():
        raise ConfigError(f"{model}: no such model file")
    try:
        return ModelCard.load(card_path(model))
    except OSError:
        raise ConfigError(f"{model}: its model card {card_path(model).name} is missing beside it") from None
    except ValueError as exc:
        raise ConfigError(
            f"{card_path(model)}: model card cannot be read: {str(exc).splitlines()[0]}"
        ) from None
