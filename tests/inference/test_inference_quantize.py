"""INT8 quantisation: a loadable QDQ model with its own card, compared with fp32 on held-out frames."""

from __future__ import annotations

import numpy as np
import onnx
import pytest

from forksense.contracts.modelcard import ModelCard, card_path
from forksense.lidar.preprocessing import NPZ_ARRAYS
from services.inference.config import RuntimeConfig
from services.inference.quantize import QuantizeError, quantize
from services.inference.runtime import InferenceRuntime


def write_npz_frames(folder, spec, n, seed=0):
    """Preprocessed-layout .npz frames (the `forksense preprocess` arrays) of a ground plane with boxes."""
    rng = np.random.default_rng(seed)
    folder.mkdir()
    h, w = spec.height, spec.width
    for i in range(n):
        valid = rng.random((h, w)) > 0.2
        planes = {
            "x": rng.uniform(-20, 20, (h, w)),
            "y": rng.uniform(-20, 20, (h, w)),
            "z": rng.uniform(-1, 3, (h, w)),
            "range": rng.uniform(0.5, 40, (h, w)),
            "reflectivity": rng.uniform(0, 255, (h, w)),
            "nx": rng.uniform(-1, 1, (h, w)),
            "ny": rng.uniform(-1, 1, (h, w)),
            "nz": rng.uniform(-1, 1, (h, w)),
        }
        arrays = {k: (v * valid).astype(np.float32) for k, v in planes.items()}
        arrays["valid"] = valid
        arrays["labels"] = (rng.integers(1, 10, (h, w)) * valid).astype(np.uint8)
        assert set(NPZ_ARRAYS) <= set(arrays)
        np.savez(folder / f"{i:06d}.npz", **arrays)
    return folder


@pytest.mark.slow
def test_quantize_writes_a_qdq_model_with_a_card(tmp_path, tiny_model, tiny_spec):
    data = write_npz_frames(tmp_path / "calib", tiny_spec, 6)
    out = tmp_path / "tiny_int8.onnx"
    metrics = quantize(tiny_model, data, out, calib_frames=4, holdout_frames=2)
    graph = onnx.load(str(out)).graph
    ops = {n.op_type for n in graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    # only convolutions run quantised: every dequantised tensor feeds a Conv (the attention's softmax
    # weights of ~1/(H*W) must stay float, see QUANTIZED_OPS)
    dq_out = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    q_in = {n.input[0] for n in graph.node if n.op_type == "QuantizeLinear"}
    softmax = next(n for n in graph.node if n.op_type == "Softmax")
    assert softmax.input[0] not in dq_out and softmax.output[0] not in q_in
    last = next(n for n in graph.node if "logits" in n.output)
    assert last.op_type == "Conv"  # the logits stay float
    assert metrics["heldout_frames"] == 2
    assert 50.0 <= metrics["int8_argmax_agreement_pct"] <= 100.0
    assert "int8_accuracy_pct" in metrics
    card = ModelCard.load(card_path(out))
    assert card.name == "tiny_int8" and "QDQ" in card.notes
    assert card.metrics["int8_argmax_agreement_pct"] == metrics["int8_argmax_agreement_pct"]
    rt = InferenceRuntime(RuntimeConfig(model_path=out, warmup_runs=1), tiny_spec)  # card and hash check out
    labels, _ = rt.run(np.zeros((2, *rt.input_shape), np.float32))
    assert labels.shape == (2, tiny_spec.height, tiny_spec.width)


def test_quantize_bad_inputs_are_one_line_errors(tmp_path, tiny_model, tiny_spec):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(QuantizeError, match="neither a SemanticKITTI-layout folder"):
        quantize(tiny_model, empty, tmp_path / "o.onnx")
    with pytest.raises(QuantizeError, match="model file not found"):
        quantize(tmp_path / "none.onnx", empty, tmp_path / "o.onnx")
    wrong = write_npz_frames(tmp_path / "wrong", tiny_spec.model_copy(update={"width": 32}), 2)
    with pytest.raises(QuantizeError, match="the model takes"):
        quantize(tiny_model, wrong, tmp_path / "o.onnx")


def test_cli_exit_code_2_on_bad_data(tmp_path, tiny_model, capsys):
    from services.cli import main

    assert (
        main(["quantize", str(tiny_model), "--calib", str(tmp_path), "--out", str(tmp_path / "o.onnx")]) == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("forksense quantize:")


@pytest.mark.slow
def test_quantize_cli_on_simulator_frames_and_evaluate_both(tmp_path, capsys, tiny_exporter):
    """The whole path: sim generate -> quantize (SemanticKITTI input) -> forksense evaluate on both models."""
    import json

    from forksense.contracts.modelcard import InputSpec
    from services.cli import main

    sim = tmp_path / "sim"
    assert (
        main(
            [
                "sim",
                "generate",
                "--out",
                str(sim),
                "--sequences",
                "1",
                "--frames",
                "3",
                "--seed",
                "5",
                "--resolution",
                "32x512",
                "--no-progress",
            ]
        )
        == 0
    )
    fp32 = tiny_exporter(tmp_path / "tiny32.onnx", InputSpec(height=32, width=512))
    out = tmp_path / "tiny32_int8.onnx"
    capsys.readouterr()
    assert (
        main(
            [
                "quantize",
                str(fp32),
                "--calib",
                str(sim),
                "--out",
                str(out),
                "--frames",
                "4",
                "--holdout",
                "2",
                "--json",
            ]
        )
        == 0
    )
    metrics = json.loads(capsys.readouterr().out)
    assert (
        metrics["heldout_frames"] == 2 and "int8_accuracy_pct" in metrics and "fp32_accuracy_pct" in metrics
    )
    for model in (fp32, out):
        assert main(["evaluate", "--model", str(model), "--data", str(sim), "--split", "all", "--json"]) == 0
        result = json.loads(capsys.readouterr().out)
        assert 0 <= result["miou"] <= 100 and result["points"] > 0


@pytest.mark.parametrize("n,count,expected", [(10, 3, [0, 4, 9]), (3, 5, [0, 1, 2]), (0, 4, []), (5, 1, [0])])
def test_calibration_frames_are_spread_over_the_data(n, count, expected):
    from services.inference.quantize import _evenly

    assert _evenly(n, count) == expected


def test_heldout_frames_come_from_the_other_folder(tmp_path, tiny_spec):
    from services.inference.quantize import split_samples

    a = write_npz_frames(tmp_path / "a", tiny_spec, 4, seed=1)
    b = write_npz_frames(tmp_path / "b", tiny_spec, 3, seed=2)
    calib, held = split_samples(a, tiny_spec, 4, 2, b)
    assert len(calib) == 4 and len(held) == 2
    first_b = np.load(b / "000000.npz")["labels"]
    np.testing.assert_array_equal(held[0].labels, first_b)
    calib, held = split_samples(a, tiny_spec, 3, 1, None)  # without: disjoint frames of the same folder
    assert len(calib) == 3 and len(held) == 1
    assert not any(np.array_equal(held[0].input, c.input) for c in calib)
