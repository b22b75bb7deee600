"""OpenVINO as the inference backend on the CPU unit (bf16 or INT8 on AMX), beside ONNX Runtime.

`OpenVinoSession` takes the same ONNX graph the ONNX Runtime path runs (the model with argmax and
confidence fused in, `runtime.fuse_postprocess`) and compiles it for the CPU once per batch size
(static shapes: OpenVINO's CPU plugin picks its fastest kernels for a known shape), lazily on first
use; `InferenceRuntime.warm_up` compiles batch 1 and 2 before the first real frame. Precision:

- `fp32`: INFERENCE_PRECISION_HINT f32 (bit-for-bit the ONNX semantics up to kernel rounding);
- `bf16`: INFERENCE_PRECISION_HINT bf16 (AMX-BF16 / AVX-512 BF16 where the CPU has them);
- `int8`: the model must hold QuantizeLinear/DequantizeLinear pairs (`forksense quantize`); those
  convolutions run as INT8 (AMX-INT8 / VNNI) and the rest at bf16.

Threads are not pinned to cores by default: on the edge unit the other services share both cores, and
a pinned thread that loses its core waits instead of moving. Pure of Zenoh and protobuf.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from services.inference.config import OpenVinoSettings

log = logging.getLogger("forksense.inference.openvino")

_HINT = {"fp32": "f32", "bf16": "bf16", "int8": "bf16"}
_EFFECTIVE = {"f32": "fp32", "bf16": "bf16", "f16": "fp16"}
QDQ_OPS = {"QuantizeLinear", "DequantizeLinear"}


class OpenVinoError(RuntimeError):
    """OpenVINO cannot run the model; one line with the reason."""


def has_qdq(model: Any) -> bool:
    """Whether an ONNX ModelProto holds quantize/dequantize nodes (an INT8 model)."""
    return any(n.op_type in QDQ_OPS for n in model.graph.node)


def compile_properties(settings: OpenVinoSettings) -> dict[str, object]:
    props: dict[str, object] = {
        "INFERENCE_PRECISION_HINT": _HINT[settings.precision],
        "PERFORMANCE_HINT": "LATENCY",
        "NUM_STREAMS": 1,
        "ENABLE_CPU_PINNING": settings.pin_threads,
    }
    if settings.threads:
        props["INFERENCE_NUM_THREADS"] = settings.threads
    return props


class OpenVinoSession:
    """`run(x)` -> list of output arrays (the request's own buffers: read them before the next run)."""

    def __init__(self, onnx_bytes: bytes, input_name: str, settings: OpenVinoSettings) -> None:
        import openvino as ov

        self._ov = ov
        self.core = ov.Core()
        self.settings = settings
        self.input_name = input_name
        self._bytes = onnx_bytes
        self._requests: dict[tuple[int, ...], Any] = {}
        self.effective_precision: str | None = None  # what the CPU plugin compiled to (after a compile)
        self.version = ov.__version__
        try:
            self.output_names = [o.get_any_name() for o in self.core.read_model(onnx_bytes).outputs]
        except Exception as exc:  # OpenVINO raises RuntimeError subclasses of its own
            raise OpenVinoError(f"OpenVINO cannot read the model: {str(exc).splitlines()[0][:200]}") from None

    def _request(self, shape: tuple[int, ...]) -> Any:
        req = self._requests.get(shape)
        if req is None:
            try:
                model = self.core.read_model(self._bytes)
                model.reshape({self.input_name: list(shape)})
                compiled = self.core.compile_model(model, "CPU", compile_properties(self.settings))
            except Exception as exc:
                raise OpenVinoError(
                    f"OpenVINO cannot compile the model for {list(shape)}: {str(exc).splitlines()[0][:200]}"
                ) from None
            got = compiled.get_property("INFERENCE_PRECISION_HINT")  # an ov.Type: f32, bf16
            self.effective_precision = _EFFECTIVE.get(str(got.get_type_name()), str(got))
            log.info("OpenVINO %s compiled %s, runs %s", self.version, list(shape), self.effective_precision)
            if _HINT[self.settings.precision] == "bf16" and self.effective_precision != "bf16":
                # a CPU without AVX512-BF16 / AMX-BF16: OpenVINO quietly runs fp32; say so
                log.warning("OpenVINO: bf16 requested, this CPU runs %s", self.effective_precision)
            req = compiled.create_infer_request()
            self._requests[shape] = req
        return req

    def run(self, x: np.ndarray) -> list[np.ndarray]:
        req = self._request(tuple(x.shape))
        req.infer({0: x}, share_inputs=True)
        return [req.get_output_tensor(i).data for i in range(len(self.output_names))]
