"""The OpenVINO backend: same labels as ONNX Runtime at fp32, close at bf16, INT8 only for QDQ models."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from services.inference.config import OpenVinoSettings, RuntimeConfig
from services.inference.runtime import InferenceRuntime, ModelError

pytest.importorskip("openvino")


def make(model, spec, **kw):
    return InferenceRuntime(RuntimeConfig(model_path=model, warmup_runs=1, **kw), spec)


def _ov(model, spec, precision="fp32", **kw):
    return make(model, spec, backend="openvino", openvino=OpenVinoSettings(precision=precision), **kw)


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("split", [False, True])
def test_openvino_fp32_matches_onnxruntime(tiny_model, tiny_spec, fused, split):
    ort_rt = make(tiny_model, tiny_spec, fused_postprocess=fused)
    ov_rt = _ov(tiny_model, tiny_spec, fused_postprocess=fused, split_batch=split)
    assert ov_rt.info.providers[0].startswith("OpenVINO") and ov_rt.info.providers[0].endswith("fp32")
    x = np.random.default_rng(3).normal(size=(2, *ov_rt.input_shape)).astype(np.float32)
    ref_labels, ref_conf = (a.copy() for a in ort_rt.run(x))
    labels, conf = ov_rt.run(x)
    assert labels.shape == ref_labels.shape and labels.dtype == np.uint8
    assert (labels == ref_labels).mean() > 0.999  # ties between kernels' rounding may flip a pixel
    np.testing.assert_allclose(conf.astype(np.float32), ref_conf.astype(np.float32), atol=2e-3)
    one_labels, _ = ov_rt.run(x[:1])  # batch 1 compiles its own static shape
    assert np.array_equal(one_labels[0], labels[0]) or (one_labels[0] == ref_labels[0]).mean() > 0.999


def test_openvino_bf16_agrees_with_fp32_and_says_what_it_runs(tiny_model, tiny_spec, caplog):
    ref = make(tiny_model, tiny_spec)
    with caplog.at_level(logging.INFO, logger="forksense.inference.openvino"):
        bf16 = _ov(tiny_model, tiny_spec, "bf16")
    x = np.random.default_rng(4).normal(size=(2, *ref.input_shape)).astype(np.float32)
    agree = (bf16.run(x)[0] == ref.run(x)[0].copy()).mean()
    assert agree > 0.9  # bf16 keeps 8 mantissa bits; random weights give many near-ties
    # a CPU without bf16 units runs fp32: the log says so instead of claiming bf16
    ran = bf16._ov.effective_precision
    assert ran in ("bf16", "fp32") and f"runs {ran}" in caplog.text
    assert (ran == "fp32") == ("bf16 requested, this CPU runs fp32" in caplog.text)


def test_openvino_int8_needs_a_quantised_model(tiny_model, tiny_spec):
    with pytest.raises(ModelError, match="needs a quantised"):
        _ov(tiny_model, tiny_spec, "int8")


def test_openvino_refuses_a_wrong_batch(tiny_model, tiny_spec):
    rt = _ov(tiny_model, tiny_spec)
    with pytest.raises(ValueError, match="float32"):
        rt.run(np.zeros((2, 3, 4, 5), np.float32))


def test_unknown_backend_refused():
    with pytest.raises(ValueError):
        RuntimeConfig(backend="tflite")
