"""The inference service's config: strict pydantic models, read from deploy/config/inference*.yaml.

Units are in the names; unknown keys are refused. The preprocessing's InputSpec is repeated here so
that the model card can be checked at start (and each Frame's `input_spec_sha256` at run time).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from forksense.config import ServiceSettings
from forksense.contracts.modelcard import InputSpec
from services.inference.pairing import PairingConfig

# Fastest first; a provider this onnxruntime build lacks is skipped (and logged).
DEFAULT_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SessionTuning(Strict):
    """ONNX Runtime session options; the defaults suit a small CPU edge unit shared with other services."""

    intra_op_threads: int = Field(0, ge=0)  # 0 = one per physical core (ORT default)
    inter_op_threads: int = Field(1, ge=0)
    graph_optimization: Literal["disable", "basic", "extended", "all"] = "all"
    memory_arena: bool = True  # the CPU arena reuses the large activation buffers between runs
    memory_pattern: bool = True
    allow_spinning: bool = False  # idle ORT threads spinning would starve the other services' cores


class OpenVinoSettings(Strict):
    """OpenVINO on the CPU unit (services/inference/openvino_backend.py)."""

    # fp32; bf16 (AMX-BF16); int8: a QDQ model from `forksense quantize`, INT8 convs, bf16 elsewhere
    precision: Literal["fp32", "bf16", "int8"] = "bf16"
    threads: int = Field(0, ge=0)  # 0 = OpenVINO's choice (one per core)
    pin_threads: bool = False  # the other services share the cores: a pinned thread cannot move


class RuntimeConfig(Strict):
    model_path: Path | None = None  # None = the one model under models/shipped/
    # onnxruntime: the providers below (TensorRT/CUDA on the GPU unit, CPU); openvino: the CPU unit
    backend: Literal["onnxruntime", "openvino"] = "onnxruntime"
    openvino: OpenVinoSettings = OpenVinoSettings()
    providers: tuple[str, ...] = DEFAULT_PROVIDERS
    provider_options: dict[str, dict[str, str]] = {}  # e.g. TensorRT: trt_fp16_enable, trt_engine_cache_path
    tuning: SessionTuning = SessionTuning()
    io_binding: bool = True
    warmup_runs: int = Field(2, ge=0)
    max_batch: int = Field(2, ge=1)  # output buffers are kept for batch sizes 1..max_batch
    # argmax + confidence inside the graph: the logits (21 MB per batch of 2) never leave the session
    fused_postprocess: bool = True
    predict_ignore_class: bool = False  # see postprocess.py: a valid return is never labelled 0
    # run a batch item by item (same outputs): on a small CPU a batch of 2 need not beat 2 x 1, and
    # the bench decides; a GPU keeps the real batch
    split_batch: bool = False


class InferenceConfig(ServiceSettings):
    pairing: PairingConfig = PairingConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    input: InputSpec = InputSpec()  # what preprocessing packs; must equal the model card's
    # loop sleep while no frame waits: adds <= 5 ms to a 100 ms period; idle CPU ~2 % (2 ms: ~4 %)
    idle_poll_ms: float = Field(5.0, gt=0)

    @property
    def sensors(self) -> tuple[str, ...]:
        return self.pairing.sensors
