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

from forksense.contracts.classes import IGNORE_ID
from forksense.contracts.modelcard import CardError, InputSpec, ModelCard, card_path, file_sha256, read_card
from forksense.paths import SHIPPED_MODELS_DIR as SHIPPED_DIR
from services.inference.config import RuntimeConfig, SessionTuning
from services.inference.postprocess import classify_batch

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
    try:
        card = read_card(card_path(model))
    except CardError as exc:
        raise ModelError(str(exc)) from None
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


@dataclass(frozen=True)
class _Port:
    name: str
    shape: tuple[int | str | None, ...]

    @classmethod
    def of(cls, value_info) -> _Port:
        dims = value_info.type.tensor_type.shape.dim
        return cls(
            value_info.name, tuple(d.dim_value if d.HasField("dim_value") else d.dim_param for d in dims)
        )


def _dims(shape) -> tuple[int | str | None, ...]:
    return tuple(d if isinstance(d, int) else (d or None) for d in shape)


def _check_io(model: Path, card: ModelCard, inp, out) -> None:
    if (inp.name, out.name) != (card.input_name, card.output_name):
        raise ModelError(
            f"{model}: model has input/output {inp.name!r}/{out.name!r}, card says "
            f"{card.input_name!r}/{card.output_name!r}"
        )
    spec = card.input
    # A card that accepts several widths needs a dynamic width axis; one width may be fixed in the graph.
    width = spec.width if len(spec.accepted_widths) == 1 else "dynamic"
    want_in = (None, len(spec.channels), spec.height, width)
    want_out = (None, len(card.classes), spec.height, width)
    for what, got, want in (("input", inp.shape, want_in), ("output", out.shape, want_out)):
        dims = _dims(got)
        if len(dims) != 4 or any(
            isinstance(g, int) and w is not None and g != w for g, w in zip(dims, want, strict=True)
        ):
            raise ModelError(
                f"{model}: {what} shape {list(dims)} does not fit the card's {list(want[1:])} "
                f"(widths {'/'.join(map(str, spec.accepted_widths))})"
            )


LABELS_OUT, CONFIDENCE_OUT = "fk_labels", "fk_confidence"


def fuse_postprocess(model, output_name: str, first_class: int):
    """The model with argmax and softmax confidence of classes >= first_class appended as its outputs.

    Outputs LABELS_OUT (uint8 B x H x W) and CONFIDENCE_OUT (float16 B x H x W) replace the logits, the
    same computation as `postprocess.classify` (first maximum on ties, p = 1 / sum exp(l - l_max)).
    """
    from onnx import TensorProto, helper, numpy_helper

    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 17)
    g = model.graph
    p = "fk_pp_"
    consts = {"start": [first_class], "end": [1 << 30], "axes": [1]}
    g.initializer.extend(numpy_helper.from_array(np.array(v, np.int64), p + k) for k, v in consts.items())
    g.initializer.append(numpy_helper.from_array(np.array(first_class, np.uint8), p + "first"))
    reduce_max = (
        helper.make_node("ReduceMax", [p + "s", p + "axes"], [p + "top"], keepdims=1)
        if opset >= 18
        else helper.make_node("ReduceMax", [p + "s"], [p + "top"], keepdims=1, axes=[1])
    )
    g.node.extend(
        [
            helper.make_node("Slice", [output_name, p + "start", p + "end", p + "axes"], [p + "s"]),
            reduce_max,
            helper.make_node("Sub", [p + "s", p + "top"], [p + "d"]),
            helper.make_node("Exp", [p + "d"], [p + "e"]),
            helper.make_node("ReduceSum", [p + "e", p + "axes"], [p + "sum"], keepdims=0),
            helper.make_node("Reciprocal", [p + "sum"], [p + "conf"]),
            helper.make_node("Cast", [p + "conf"], [CONFIDENCE_OUT], to=TensorProto.FLOAT16),
            helper.make_node("ArgMax", [p + "s"], [p + "am"], axis=1, keepdims=0),
            helper.make_node("Cast", [p + "am"], [p + "am8"], to=TensorProto.UINT8),
            helper.make_node("Add", [p + "am8", p + "first"], [LABELS_OUT]),
        ]
    )
    del g.output[:]
    g.output.extend(
        [
            helper.make_tensor_value_info(LABELS_OUT, TensorProto.UINT8, None),
            helper.make_tensor_value_info(CONFIDENCE_OUT, TensorProto.FLOAT16, None),
        ]
    )
    return model


class InferenceRuntime:
    """The session and its I/O binding; `run(batch)` returns (labels B x H x W, confidence B x H x W).

    The returned arrays are reused buffers when I/O binding is on: read them before the next `run`.
    """

    def __init__(self, config: RuntimeConfig, spec: InputSpec | None) -> None:
        self.config = config
        path = resolve_model_path(config.model_path)
        card, sha = load_card(path, spec)
        model = self._load(path, card)
        self._ov = None
        self.session = None
        if config.backend == "openvino":
            used = self._open_openvino(path, model)
        else:
            self.session = self._open_ort(path, model)
            used = tuple(self.session.get_providers())
        log.info("model %s (sha256 %s) runs on %s", path.name, sha[:12], ", ".join(used))
        inp, out = self._ports
        self.info = ModelInfo(path, sha, card, inp.name, out.name, _dims(inp.shape), _dims(out.shape), used)
        self._binding = self.session.io_binding() if config.io_binding and self.session else None
        self._outputs: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}
        self.warm_up()

    def _load(self, path: Path, card: ModelCard):
        """The ONNX model, checked against its card, with the postprocess fused in when configured."""
        import onnx

        try:
            model = onnx.load(str(path))
            onnx.checker.check_model(model)
        except Exception as exc:  # onnx raises assorted types (DecodeError, ValidationError, OSError, ...)
            raise ModelError(f"{path}: cannot load the model: {str(exc).splitlines()[0][:200]}") from None
        graph_inputs = [
            i for i in model.graph.input if i.name not in {t.name for t in model.graph.initializer}
        ]
        if len(graph_inputs) != 1 or len(model.graph.output) != 1:
            raise ModelError(
                f"{path}: expected one input and one output, found {len(graph_inputs)} and "
                f"{len(model.graph.output)}"
            )
        self._ports = _Port.of(graph_inputs[0]), _Port.of(model.graph.output[0])
        _check_io(path, card, *self._ports)
        if self.config.fused_postprocess:
            first = 0 if self.config.predict_ignore_class else IGNORE_ID + 1
            model = fuse_postprocess(model, card.output_name, first)
        return model

    def _open_ort(self, path: Path, model):
        import onnxruntime as ort

        available = ort.get_available_providers()
        chosen, skipped = choose_providers(self.config.providers, available)
        log.info("onnxruntime %s providers available: %s", ort.__version__, ", ".join(available))
        if skipped:
            log.warning("requested providers not in this build, skipped: %s", ", ".join(skipped))
        if not chosen:
            wanted = list(self.config.providers)
            raise ModelError(f"{path}: none of the requested providers {wanted} is available")
        options = [dict(self.config.provider_options.get(p, {})) for p in chosen]
        so = session_options(self.config.tuning)
        try:
            return ort.InferenceSession(
                model.SerializeToString(), so, providers=chosen, provider_options=options
            )
        except Exception as exc:
            raise ModelError(f"{path}: cannot create a session: {str(exc).splitlines()[0][:200]}") from None

    def _open_openvino(self, path: Path, model) -> tuple[str, ...]:
        from services.inference.openvino_backend import OpenVinoError, OpenVinoSession, has_qdq

        settings = self.config.openvino
        if settings.precision == "int8" and not has_qdq(model):
            raise ModelError(
                f"{path}: openvino precision int8 needs a quantised (QDQ) model (forksense quantize)"
            )
        try:
            self._ov = OpenVinoSession(model.SerializeToString(), self._ports[0].name, settings)
        except ImportError:
            raise ModelError(
                f"{path}: backend openvino configured, the openvino package is not installed"
            ) from None
        except OpenVinoError as exc:
            raise ModelError(f"{path}: {exc}") from None
        return (f"OpenVINO {self._ov.version} CPU {settings.precision}",)

    @property
    def input_shape(self) -> tuple[int, int, int]:
        """C x H x W at the card's reference width (the one it was trained at)."""
        spec = self.info.card.input
        return len(spec.channels), spec.height, spec.width

    @property
    def widths(self) -> tuple[int, ...]:
        """Every image width the model takes (the card's accepted widths)."""
        return self.info.card.input.accepted_widths

    def check_batch(self, batch: np.ndarray) -> None:
        c, h, _ = self.input_shape
        if batch.dtype != np.float32 or batch.ndim != 4 or batch.shape[1:3] != (c, h):
            raise ValueError(f"batch must be float32 B x {c} x {h} x W, got {batch.dtype} {batch.shape}")
        if batch.shape[3] not in self.widths:
            raise ValueError(f"batch width {batch.shape[3]} is not one the model takes {list(self.widths)}")

    @property
    def num_classes(self) -> int:
        return len(self.info.card.classes)

    def warm_up(self) -> None:
        c, h, width = self.input_shape
        for batch in range(1, min(2, self.config.max_batch) + 1):
            for _ in range(self.config.warmup_runs):
                self.run(np.zeros((batch, c, h, width), np.float32))
        for other in self.widths:  # one run at every other width: a mode switch pays nothing later
            if other != width and self.config.warmup_runs:
                self.run(np.zeros((1, c, h, other), np.float32))

    def run(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(labels uint8, confidence float16), each B x H x W, for a float32 B x C x H x W batch."""
        self.check_batch(batch)
        fused = self.config.fused_postprocess
        step = 1 if self.config.split_batch else batch.shape[0]
        if self._binding is None:
            if step == batch.shape[0]:
                out = self._run_plain(batch)
                return (out[0], out[1]) if fused else self._classify(out[0])
            # copies: OpenVINO's outputs are its request's buffers, which the next part overwrites
            parts = [
                [a.copy() for a in self._run_plain(batch[i : i + step])] for i in range(0, len(batch), step)
            ]
            out = [np.concatenate(o) for o in zip(*parts, strict=True)]
            return (out[0], out[1]) if fused else self._classify(out[0])
        bufs = self._output_buffers(batch.shape[0], batch.shape[3])
        batch = np.ascontiguousarray(batch)
        for i in range(0, batch.shape[0], step):
            self._bound_run(batch[i : i + step], [buf[i : i + step] for buf in bufs])
        return (bufs[0], bufs[1]) if fused else self._classify(bufs[0])

    def _run_plain(self, batch: np.ndarray) -> list[np.ndarray]:
        if self._ov is not None:
            return self._ov.run(np.ascontiguousarray(batch))
        return self.session.run(None, {self.info.input_name: batch})

    def _bound_run(self, batch: np.ndarray, outs: list[np.ndarray]) -> None:
        # Outputs are written straight into (slices of) the preallocated buffers.
        b = self._binding
        b.bind_cpu_input(self.info.input_name, batch)
        names = (LABELS_OUT, CONFIDENCE_OUT) if self.config.fused_postprocess else (self.info.output_name,)
        for name, out in zip(names, outs, strict=True):
            b.bind_output(name, "cpu", 0, out.dtype, list(out.shape), out.ctypes.data)
        self.session.run_with_iobinding(b)

    def _classify(self, logits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return classify_batch(logits, self.config.predict_ignore_class)

    def _output_buffers(self, batch: int, w: int) -> tuple[np.ndarray, ...]:
        # Preallocated per batch size and width: outputs are not allocated and faulted in every batch.
        bufs = self._outputs.get((batch, w))
        if bufs is None:
            _, h, _ = self.input_shape
            if self.config.fused_postprocess:
                bufs = (np.empty((batch, h, w), np.uint8), np.empty((batch, h, w), np.float16))
            else:
                bufs = (np.empty((batch, self.num_classes, h, w), np.float32),)
            self._outputs[(batch, w)] = bufs
        return bufs
