"""One ONNX Runtime session for the segmentation model, checked against its model card at start.

Start-up refuses, with one `ModelError` line naming the file: a missing or unreadable model, a missing
or corrupt card, a card whose hash does not match the file, a card that does not match the
preprocessing's InputSpec (classes, channels, normalisation, size), a model whose input/output names or
shapes disagree with the card. Execution providers are chosen from the config in its order among those
this build offers (TensorRT, CUDA, CPU), logged; then the session is warmed up so that the first real
batch does not pay for lazy allocation or engine builds. Pure of Zenoh and protobuf.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.common.modelcard import InputSpec, ModelCard, card_path, file_sha256
from services.inference.config import SHIPPED_DIR, RuntimeConfig, SessionTuning

log = logging.getLogger("forksense.inference.runtime")

_OPT_LEVELS = {
    "disable": "ORT_DISABLE_ALL",
    "basic": "ORT_ENABLE_BASIC",
    "extended": "ORT_ENABLE_EXTENDED",
    "all": "ORT_ENABLE_ALL",
}


class ModelError(RuntimeError):
    """The model cannot be used; the message is one line that names the file and the reason."""


@dataclass(frozen=True)
class ModelInfo:
    path: Path
    sha256: str
    card: ModelCard
    input_name: str
    output_name: str
    input_shape: tuple[int | str | None, ...]  # as the model declares it (str/None = dynamic)
    output_shape: tuple[int | str | None, ...]
    providers: tuple[str, ...]  # what the session actually runs on


def resolve_model_path(path: Path | None, shipped_dir: Path = SHIPPED_DIR) -> Path:
    """The configured model, or the one fp32 model shipped under models/shipped/."""
    if path is not None:
        return Path(path)
    found = sorted(p for p in shipped_dir.glob("*.onnx") if not p.stem.endswith("_int8"))
    if len(found) != 1:
        raise ModelError(
            f"no model_path configured and {len(found)} shipped models in {shipped_dir} "
            f"({', '.join(p.name for p in found) or 'none'}); set runtime.model_path"
        )
    return found[0]


def choose_providers(requested: tuple[str, ...], available: list[str]) -> tuple[list[str], list[str]]:
    """(chosen, skipped): the requested providers this build has, in the requested order."""
    chosen = [p for p in requested if p in available]
    return chosen, [p for p in requested if p not in available]


def load_card(model: Path, spec: InputSpec | None) -> tuple[ModelCard, str]:
    """The model's card, checked against the file's hash and the preprocessing's spec."""
    if not model.is_file():
        raise ModelError(f"{model}: model file not found")
    cpath = card_path(model)
    try:
        card = ModelCard.load(cpath)
    except FileNotFoundError:
        raise ModelError(f"{model}: model card {cpath.name} not found beside it") from None
    except (OSError, ValueError) as exc:
        reason = str(exc).splitlines()[0]
        raise ModelError(f"{cpath}: model card cannot be read: {reason}") from None
    sha = file_sha256(model)
    if card.onnx_sha256 and card.onnx_sha256 != sha:
        raise ModelError(f"{model}: file sha256 {sha[:12]} differs from its card's {card.onnx_sha256[:12]}")
    if spec is not None:
        problems = card.mismatches(spec)
        if problems:
            raise ModelError(f"{model}: card does not match the preprocessing: {'; '.join(problems)}")
    return card, sha


def session_options(tuning: SessionTuning):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = tuning.intra_op_threads
    so.inter_op_num_threads = tuning.inter_op_threads
    so.graph_optimization_level = getattr(ort.GraphOptimizationLevel, _OPT_LEVELS[tuning.graph_optimization])
    so.enable_cpu_mem_arena = tuning.memory_arena
    so.enable_mem_pattern = tuning.memory_pattern
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if tuning.allow_spinning else "0")
    so.log_severity_level = 3  # ORT's own warnings would bypass our logging; errors still raise
    return so


def _dims(shape) -> tuple[int | str | None, ...]:
    return tuple(d if isinstance(d, int) else (d or None) for d in shape)


def _check_io(model: Path, card: ModelCard, inp, out) -> None:
    if (inp.name, out.name) != (card.input_name, card.output_name):
        raise ModelError(
            f"{model}: model has input/output {inp.name!r}/{out.name!r}, card says "
            f"{card.input_name!r}/{card.output_name!r}"
        )
    spec = card.input
    want_in = (None, len(spec.channels), spec.height, spec.width)
    want_out = (None, len(card.classes), spec.height, spec.width)
    for what, got, want in (("input", inp.shape, want_in), ("output", out.shape, want_out)):
        dims = _dims(got)
        if len(dims) != 4 or any(
            isinstance(g, int) and w is not None and g != w for g, w in zip(dims, want, strict=True)
        ):
            raise ModelError(f"{model}: {what} shape {list(dims)} does not fit the card's {list(want[1:])}")


class InferenceRuntime:
    """The session, its I/O binding and output buffers; `run(batch)` returns logits B x K x H x W.

    The returned array is a reused buffer when I/O binding is on: read it before the next `run`.
    """

    def __init__(self, config: RuntimeConfig, spec: InputSpec | None) -> None:
        import onnxruntime as ort

        self.config = config
        path = resolve_model_path(config.model_path)
        card, sha = load_card(path, spec)
        available = ort.get_available_providers()
        chosen, skipped = choose_providers(config.providers, available)
        log.info("onnxruntime %s providers available: %s", ort.__version__, ", ".join(available))
        if skipped:
            log.warning("requested providers not in this build, skipped: %s", ", ".join(skipped))
        if not chosen:
            raise ModelError(f"{path}: none of the requested providers {list(config.providers)} is available")
        options = [dict(config.provider_options.get(p, {})) for p in chosen]
        try:
            self.session = ort.InferenceSession(
                str(path),
                sess_options=session_options(config.tuning),
                providers=chosen,
                provider_options=options,
            )
        except Exception as exc:  # ORT raises its own pybind types (InvalidProtobuf, Fail, ...)
            raise ModelError(f"{path}: cannot load the model: {str(exc).splitlines()[0][:200]}") from None
        inp, out = self.session.get_inputs()[0], self.session.get_outputs()[0]
        _check_io(path, card, inp, out)
        used = tuple(self.session.get_providers())
        log.info("model %s (sha256 %s) runs on %s", path.name, sha[:12], ", ".join(used))
        self.info = ModelInfo(path, sha, card, inp.name, out.name, _dims(inp.shape), _dims(out.shape), used)
        self._binding = self.session.io_binding() if config.io_binding else None
        self._outputs: dict[int, np.ndarray] = {}
        self.warm_up()

    @property
    def input_shape(self) -> tuple[int, int, int]:
        spec = self.info.card.input
        return len(spec.channels), spec.height, spec.width

    @property
    def num_classes(self) -> int:
        return len(self.info.card.classes)

    def warm_up(self) -> None:
        for batch in range(1, min(2, self.config.max_batch) + 1):
            for _ in range(self.config.warmup_runs):
                self.run(np.zeros((batch, *self.input_shape), np.float32))

    def run(self, batch: np.ndarray) -> np.ndarray:
        """Logits for a float32 B x C x H x W batch."""
        if batch.dtype != np.float32 or batch.shape[1:] != self.input_shape:
            raise ValueError(f"batch must be float32 B x {self.input_shape}, got {batch.dtype} {batch.shape}")
        if self._binding is None:
            return self.session.run([self.info.output_name], {self.info.input_name: batch})[0]
        out = self._output_buffer(batch.shape[0])
        b = self._binding
        b.bind_cpu_input(self.info.input_name, np.ascontiguousarray(batch))
        b.bind_output(self.info.output_name, "cpu", 0, np.float32, list(out.shape), out.ctypes.data)
        self.session.run_with_iobinding(b)
        return out

    def _output_buffer(self, batch: int) -> np.ndarray:
        # One preallocated buffer per batch size: a 2 x 10 x 128 x 2048 float32 output is 21 MB that
        # would otherwise be allocated and faulted in on every batch.
        buf = self._outputs.get(batch)
        if buf is None:
            _, h, w = self.input_shape
            buf = self._outputs[batch] = np.empty((batch, self.num_classes, h, w), np.float32)
        return buf
