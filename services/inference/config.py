"""The inference service's config: one strict pydantic model, read from deploy/config/inference*.yaml.

Units are in the names; unknown keys are refused. The preprocessing's InputSpec is repeated here so
that the model card can be checked at start (and each Frame's `input_spec_sha256` at run time).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from services.common.modelcard import InputSpec
from services.inference.pairing import PairingConfig

# Fastest first; a provider this onnxruntime build lacks is skipped (and logged).
DEFAULT_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
SHIPPED_DIR = Path(__file__).resolve().parents[2] / "models" / "shipped"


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


class RuntimeConfig(Strict):
    model_path: Path | None = None  # None = the one model under models/shipped/
    providers: tuple[str, ...] = DEFAULT_PROVIDERS
    provider_options: dict[str, dict[str, str]] = {}  # e.g. TensorRT: trt_fp16_enable, trt_engine_cache_path
    tuning: SessionTuning = SessionTuning()
    io_binding: bool = True
    warmup_runs: int = Field(2, ge=0)
    max_batch: int = Field(2, ge=1)  # output buffers are kept for batch sizes 1..max_batch


class InferenceConfig(Strict):
    vehicle: str = "fk1"
    service: str = "inference"
    pairing: PairingConfig = PairingConfig()
    runtime: RuntimeConfig = RuntimeConfig()
    input: InputSpec = InputSpec()  # what preprocessing packs; must equal the model card's
    predict_ignore_class: bool = False  # see postprocess.py: a valid return is never labelled 0

    @property
    def sensors(self) -> tuple[str, ...]:
        return self.pairing.sensors


class ConfigError(ValueError):
    """A config file that cannot be read or validated; the message is one line naming the file."""


def load_config(path: str | Path) -> InferenceConfig:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text()) or {}
        return InferenceConfig.model_validate(data)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {str(exc).splitlines()[0]}") from None
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "(top level)"
        raise ConfigError(f"{p}: {where}: {first['msg']} ({exc.error_count()} error(s))") from None
