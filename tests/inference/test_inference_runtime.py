"""The ONNX Runtime wrapper: provider choice and fallback, card checks, bad model files, I/O binding."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import onnxruntime as ort
import pytest

from forksense.contracts.modelcard import InputSpec, ModelCard, card_path
from services.inference.config import RuntimeConfig
from services.inference.postprocess import classify_batch
from services.inference.runtime import InferenceRuntime, ModelError, choose_providers, resolve_model_path


def make(model, spec, **kw):
    return InferenceRuntime(RuntimeConfig(model_path=model, warmup_runs=1, **kw), spec)


def copy_model(model, tmp_path, name="m.onnx"):
    dst = tmp_path / name
    shutil.copy(model, dst)
    shutil.copy(card_path(model), card_path(dst))
    return dst


def test_choose_providers_keeps_order_and_skips_absent():
    chosen, skipped = choose_providers(
        ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"),
        ["CUDAExecutionProvider", "CPUExecutionProvider"],
    )
    assert chosen == ["CUDAExecutionProvider", "CPUExecutionProvider"]
    assert skipped == ["TensorrtExecutionProvider"]


def test_tensorrt_falls_back_to_cpu_and_says_so(tiny_model, tiny_spec, caplog):
    if "TensorrtExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime build has TensorRT; the fallback cannot be shown here")
    with caplog.at_level(logging.INFO, logger="forksense.inference.runtime"):
        rt = make(tiny_model, tiny_spec, providers=("TensorrtExecutionProvider", "CPUExecutionProvider"))
    assert rt.info.providers == ("CPUExecutionProvider",)
    text = caplog.text
    assert "providers available" in text and "skipped: TensorrtExecutionProvider" in text
    assert "runs on CPUExecutionProvider" in text


def test_no_available_provider_is_a_model_error(tiny_model, tiny_spec):
    with pytest.raises(ModelError, match="none of the requested providers"):
        make(tiny_model, tiny_spec, providers=("NoSuchExecutionProvider",))


@pytest.mark.parametrize("split", [False, True])
@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("io_binding", [True, False])
def test_run_matches_plain_ort_and_numpy_reference(tiny_model, tiny_spec, io_binding, fused, split):
    rt = make(tiny_model, tiny_spec, io_binding=io_binding, fused_postprocess=fused, split_batch=split)
    x = np.random.default_rng(0).normal(size=(2, *rt.input_shape)).astype(np.float32)
    labels, conf = (a.copy() for a in rt.run(x))
    assert labels.shape == conf.shape == (2, tiny_spec.height, tiny_spec.width)
    assert labels.dtype == np.uint8 and conf.dtype == np.float16
    plain = ort.InferenceSession(str(tiny_model), providers=["CPUExecutionProvider"])
    ref_labels, ref_conf = classify_batch(plain.run(None, {"input": x})[0])
    np.testing.assert_array_equal(labels, ref_labels)
    np.testing.assert_allclose(conf.astype(np.float32), ref_conf.astype(np.float32), atol=2e-3)
    one = [rt.run(x[i : i + 1])[0].copy() for i in range(2)]  # batch of 1 gives the same answer
    np.testing.assert_array_equal(np.concatenate(one), labels)


def test_fused_ignore_class_option(tiny_model, tiny_spec):
    x = np.random.default_rng(1).normal(size=(1, 8, tiny_spec.height, tiny_spec.width)).astype(np.float32)
    plain = ort.InferenceSession(str(tiny_model), providers=["CPUExecutionProvider"])
    logits = plain.run(None, {"input": x})[0]
    for predict_ignore in (True, False):
        labels, _ = make(tiny_model, tiny_spec, predict_ignore_class=predict_ignore).run(x)
        np.testing.assert_array_equal(labels, classify_batch(logits, predict_ignore)[0])


def test_names_and_shapes_read_from_model(tiny_model, tiny_spec):
    rt = make(tiny_model, tiny_spec)
    assert (rt.info.input_name, rt.info.output_name) == ("input", "logits")
    assert rt.info.input_shape == ("batch", 8, tiny_spec.height, tiny_spec.width)  # dynamic batch
    assert rt.info.output_shape == ("batch", 10, tiny_spec.height, tiny_spec.width)
    assert rt.num_classes == 10 and len(rt.info.sha256) == 64


def test_wrong_batch_refused(tiny_model, tiny_spec):
    rt = make(tiny_model, tiny_spec)
    with pytest.raises(ValueError, match="float32"):
        rt.run(np.zeros((1, 8, 3, 3), np.float32))


@pytest.mark.parametrize(
    "change,field",
    [
        ({"channels": ("x", "y", "z", "range", "reflectivity", "nx", "ny", "nz")}, "channels"),
        ({"mean": (1.0,) + (0.0,) * 7}, "mean"),
        ({"std": (2.0,) * 8}, "std"),
        ({"width": 128}, "width"),
        ({"height": 32}, "height"),
    ],
)
def test_card_mismatch_refused(tiny_model, tiny_spec, change, field):
    other = InputSpec(**(tiny_spec.model_dump() | change))
    with pytest.raises(ModelError, match=f"does not match the preprocessing: {field}"):
        make(tiny_model, other)


def test_card_with_other_classes_refused(tiny_model, tiny_spec, tmp_path):
    m = copy_model(tiny_model, tmp_path)
    card = ModelCard.load(card_path(m))
    card.model_copy(update={"classes": card.classes[:-1]}).save(card_path(m))
    with pytest.raises(ModelError, match="classes"):
        make(m, tiny_spec)


def test_missing_model(tmp_path, tiny_spec):
    with pytest.raises(ModelError, match="model file not found"):
        make(tmp_path / "nope.onnx", tiny_spec)


def test_missing_card(tiny_model, tiny_spec, tmp_path):
    m = tmp_path / "m.onnx"
    shutil.copy(tiny_model, m)
    with pytest.raises(ModelError, match="card m.card.json not found"):
        make(m, tiny_spec)


def test_corrupt_card(tiny_model, tiny_spec, tmp_path):
    m = copy_model(tiny_model, tmp_path)
    card_path(m).write_text("{not json")
    with pytest.raises(ModelError, match="model card cannot be read"):
        make(m, tiny_spec)


def test_corrupt_model_detected_by_hash(tiny_model, tiny_spec, tmp_path):
    m = copy_model(tiny_model, tmp_path)
    m.write_bytes(m.read_bytes()[:200])
    with pytest.raises(ModelError, match="differs from its card"):
        make(m, tiny_spec)


def test_corrupt_model_without_hash_is_a_load_error(tiny_model, tiny_spec, tmp_path):
    m = copy_model(tiny_model, tmp_path)
    m.write_bytes(b"this is not an onnx file")
    card = ModelCard.load(card_path(m))
    card.model_copy(update={"onnx_sha256": ""}).save(card_path(m))
    with pytest.raises(ModelError, match="cannot load the model") as err:
        make(m, tiny_spec)
    assert "\n" not in str(err.value)


def test_card_names_other_io_refused(tiny_model, tiny_spec, tmp_path):
    m = copy_model(tiny_model, tmp_path)
    card = ModelCard.load(card_path(m))
    card.model_copy(update={"output_name": "scores"}).save(card_path(m))
    with pytest.raises(ModelError, match="card says"):
        make(m, tiny_spec)


def test_shipped_model_resolution(tmp_path):
    with pytest.raises(ModelError, match="0 shipped models"):
        resolve_model_path(None, tmp_path)
    (tmp_path / "net.onnx").write_bytes(b"")
    (tmp_path / "net_int8.onnx").write_bytes(b"")
    assert resolve_model_path(None, tmp_path).name == "net.onnx"


@pytest.mark.parametrize("name", ["inference.yaml", "inference_cpu.yaml"])
def test_deploy_configs_validate(name):
    from pathlib import Path

    from forksense.config import load
    from forksense.contracts.modelcard import ModelCard
    from services.inference.config import InferenceConfig

    root = Path(__file__).parents[2]
    cfg = load(InferenceConfig, root / "deploy" / "config" / name)
    # the deploy configs carry the shipped model card's input section (normalisation included)
    card = ModelCard.load(card_path(resolve_model_path(None)))
    assert cfg.runtime.providers[-1] == "CPUExecutionProvider" and cfg.input == card.input


def test_unknown_config_key_refused():
    from forksense.config import ConfigError, load
    from services.inference.config import InferenceConfig

    with pytest.raises(ConfigError, match="runtime.tuning.threads: unknown key"):
        load(InferenceConfig, None, {"runtime.tuning.threads": 2})


def test_model_of_several_widths_runs_each(tiny_exporter, tmp_path):
    """A card that takes 32 and 64 columns (two sensor modes): each width runs, others are refused."""
    spec = InputSpec(height=16, width=64, widths=(32, 64))
    model = tiny_exporter(tmp_path / "dyn.onnx", spec)
    rt = make(model, spec)
    assert rt.widths == (32, 64)
    direct = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    for w in (32, 64):
        x = rng.normal(size=(2, 8, 16, w)).astype(np.float32)
        labels, _ = rt.run(x)
        ref, _ = classify_batch(direct.run(None, {"input": x})[0])
        np.testing.assert_array_equal(labels, ref)
    with pytest.raises(ValueError, match="width 48"):
        rt.run(np.zeros((1, 8, 16, 48), np.float32))


def test_card_of_several_widths_needs_a_dynamic_graph(tiny_exporter, tmp_path):
    spec = InputSpec(height=16, width=64, widths=(32, 64))
    model = tiny_exporter(tmp_path / "fixed.onnx", spec, fixed_width=True)
    with pytest.raises(ModelError, match="widths 32/64"):
        make(model, spec)
