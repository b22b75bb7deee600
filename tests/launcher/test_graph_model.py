"""Every shipped graph names a model whose card the launcher hands to preprocessing and inference,
so that a graph started with `forksense up` never runs a model on inputs packed for another."""

from pathlib import Path

import pytest

from forksense.contracts.modelcard import ModelCard, card_path
from services.inference.runtime import resolve_model_path
from services.launcher.graph import check_service_configs, load_graph, model_overrides, resolve
from services.launcher.run import apply_overrides

GRAPHS = sorted((Path(__file__).resolve().parents[2] / "deploy" / "graphs").glob("*.yaml"))


@pytest.mark.parametrize("path", GRAPHS, ids=lambda p: p.name)
def test_graph_model_card_reaches_preprocess_and_inference(path):
    graph = load_graph(path)
    assert graph.model is not None, f"{path.name} names no model"
    card = ModelCard.load(card_path(resolve(graph.model)))
    extra = model_overrides(graph)
    users = [
        s for s in graph.services if s.module in ("services.preprocess.service", "services.inference.service")
    ]
    assert users, f"{path.name} has no preprocess/inference service"
    for s in users:
        assert extra[s.name]["input"] == card.input.model_dump(mode="json")
    apply_overrides(graph, extra)
    check_service_configs(graph, path)


@pytest.mark.parametrize("name", ["preprocess_front", "preprocess_rear_down", "inference", "inference_cpu"])
def test_standalone_configs_match_the_shipped_card(name):
    from forksense.config import load
    from services.inference.service import CONFIG_MODEL as INFERENCE
    from services.preprocess.service import CONFIG_MODEL as PREPROCESS

    root = Path(__file__).resolve().parents[2]
    card = ModelCard.load(card_path(resolve_model_path(None)))
    cfg = load(
        INFERENCE if name.startswith("inference") else PREPROCESS, root / "deploy" / "config" / f"{name}.yaml"
    )
    assert card.mismatches(cfg.input) == [], "copy the card's input section into the config after a retrain"
