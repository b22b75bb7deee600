"""services.launcher.graph: graph files, their validation and each service's command line."""

import pytest

from forksense.config import ConfigError
from forksense.paths import REPO_ROOT
from services.launcher.graph import check_service_configs, load_graph, resolve, service_argv

GRAPH = """
name: test
vehicle: fk7
units:
  - name: sensor
    router: {{listen: ["tcp/127.0.0.1:7611"]}}
  - name: gpu
    router: {{listen: ["tcp/127.0.0.1:7612", "tcp/127.0.0.1:7613"], connect: ["tcp/127.0.0.1:7611"]}}
    service_connect: ["tcp/127.0.0.1:7614"]
services:
  - name: ingest_front
    module: services.ingest.service
    config: {config}
    set: {{sensor: front, zenoh.shm_pool_mib: 64}}
    unit: sensor
  - name: safety
    module: services.safety.service
    unit: gpu
    restart: {{policy: always, backoff_initial_ms: 100}}
"""


def write_graph(tmp_path, text: str | None = None, config: str | None = None):
    cfg = tmp_path / "ingest.yaml"
    cfg.write_text("sensor: front\n")
    p = tmp_path / "graph.yaml"
    p.write_text(text if text is not None else GRAPH.format(config=config or cfg))
    return p


def one_line_error(path) -> str:
    with pytest.raises(ConfigError) as exc:
        load_graph(path)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(path))
    return msg


def test_valid_graph(tmp_path):
    g = load_graph(write_graph(tmp_path))
    assert (g.name, g.vehicle, [u.name for u in g.units]) == ("test", "fk7", ["sensor", "gpu"])
    ingest, safety = g.services
    assert ingest.config == tmp_path / "ingest.yaml" and ingest.set["zenoh.shm_pool_mib"] == 64
    assert ingest.restart.policy == "on-failure" and safety.restart.policy == "always"
    assert safety.restart.backoff_initial_ms == 100 and safety.stop_timeout_ms == 5000
    assert g.unit("sensor").connect_endpoints() == ["tcp/127.0.0.1:7611"]
    assert g.unit("gpu").connect_endpoints() == ["tcp/127.0.0.1:7614"]


def test_default_unit(tmp_path):
    p = write_graph(tmp_path, "name: t\nservices: [{name: a, module: services.safety.service}]\n")
    g = load_graph(p)
    assert [u.name for u in g.units] == ["local"] and g.services[0].unit == "local"
    assert g.unit("local").connect_endpoints() == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda t: t.replace("vehicle: fk7", "vehicle: fk7\ncolour: red"), "colour: unknown key"),
        (
            lambda t: t.replace("unit: gpu", "unit: gpu\n    restrat: {}"),
            "services.safety.restrat: unknown key",
        ),
        (lambda t: t.replace("policy: always", "policy: sometimes"), "services.safety.restart.policy"),
        (lambda t: t.replace("unit: gpu", "unit: tpu"), "unknown unit 'tpu'"),
        (lambda t: t.replace("name: safety", "name: ingest_front"), "unique: ['ingest_front']"),
        (lambda t: t.replace("name: safety", "name: Safety-1"), "services.Safety-1.name"),
        (lambda t: t.replace("name: test\n", ""), "name: Field required"),
    ],
    ids=[
        "unknown-key",
        "unknown-nested-key",
        "bad-policy",
        "unknown-unit",
        "duplicate",
        "bad-name",
        "no-name",
    ],
)
def test_invalid_graph_is_one_line_naming_the_file(tmp_path, edit, needle):
    cfg = tmp_path / "ingest.yaml"
    p = write_graph(tmp_path, edit(GRAPH.format(config=cfg)))
    assert needle in one_line_error(p)


def test_missing_service_config(tmp_path):
    p = write_graph(tmp_path, config=str(tmp_path / "absent.yaml"))
    msg = one_line_error(p)
    assert "services.ingest_front.config: no such file" in msg and "absent.yaml" in msg


def test_missing_graph_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_graph(tmp_path / "nope.yaml")
    assert "cannot read YAML" in one_line_error(write_graph(tmp_path, "services: [\n"))


def test_relative_paths_resolve_against_the_repository(tmp_path):
    from pathlib import Path

    assert resolve(Path("deploy/config/x.yaml")) == REPO_ROOT / "deploy/config/x.yaml"
    assert resolve(tmp_path) == tmp_path and resolve(None) is None


def test_service_argv(tmp_path):
    g = load_graph(write_graph(tmp_path))
    ingest, safety = g.services
    argv = service_argv(g, ingest, {"log_level": "DEBUG"})
    assert argv[:2] == ["-m", "services.ingest.service"]
    assert argv[argv.index("--config") + 1] == str(tmp_path / "ingest.yaml")
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == ['vehicle="fk7"', 'sensor="front"', "zenoh.shm_pool_mib=64", 'log_level="DEBUG"']
    connects = [argv[i + 1] for i, a in enumerate(argv) if a == "--zenoh-connect"]
    assert connects == ["tcp/127.0.0.1:7611"]
    s_argv = service_argv(g, safety)
    assert "--config" not in s_argv and s_argv[-2:] == ["--zenoh-connect", "tcp/127.0.0.1:7614"]


def test_argv_values_round_trip_through_the_services_parser(tmp_path):
    from node.runtime import _parse_args, overrides_from

    g = load_graph(write_graph(tmp_path))
    spec = g.services[0].model_copy(update={"set": {"a.b": [1, "x"], "flag": True, "s": "yes"}})
    argv = service_argv(g, spec)
    overrides = overrides_from(_parse_args("x", argv[2:]))
    assert overrides["a.b"] == [1, "x"] and overrides["flag"] is True and overrides["s"] == "yes"
    assert overrides["zenoh.connect"] == ["tcp/127.0.0.1:7611"]


def test_service_configs_are_checked_against_the_modules_model(tmp_path):
    p = write_graph(tmp_path)
    g = load_graph(p)
    check_service_configs(g, p)  # valid as written
    (tmp_path / "ingest.yaml").write_text("sensor: front\nbogus_key: 1\n")
    with pytest.raises(ConfigError) as exc:
        check_service_configs(g, p)
    msg = str(exc.value)
    assert (
        "\n" not in msg and msg.startswith(f"{p}: service ingest_front:") and "bogus_key: unknown key" in msg
    )


def test_unknown_service_module(tmp_path):
    p = write_graph(tmp_path, "name: t\nservices: [{name: a, module: services.nope.service}]\n")
    with pytest.raises(ConfigError, match="cannot import service module services.nope.service"):
        check_service_configs(load_graph(p), p)


@pytest.mark.parametrize(
    "edit",
    [
        ("  release: {hold_ms: 500, hysteresis_m: 0.3}", "  release: {hold_ms: 0, hysteresis_m: 0.3}"),
        ("    scan_age_ms: 150", "    scan_age_ms: 50"),
        ("    obstacle_height_m: 0.2", "    obstacle_height_m: -1"),
    ],
    ids=["hold_ms", "budget", "guard"],
)
def test_a_broken_safety_policy_stops_the_preflight_with_one_line(tmp_path, edit):
    """`forksense up` checks every service config before any process starts: the safety policy is a typed
    model there (SafetySettings), so a broken one is one line naming the file and the key."""
    text = (REPO_ROOT / "deploy" / "config" / "safety_gpu.yaml").read_text()
    assert edit[0] in text
    cfg = tmp_path / "safety.yaml"
    cfg.write_text(text.replace(edit[0], edit[1]))
    graph = GRAPH.format(config=tmp_path / "ingest.yaml").replace(
        "    module: services.safety.service\n", f"    module: services.safety.service\n    config: {cfg}\n"
    )
    p = write_graph(tmp_path, graph)
    with pytest.raises(ConfigError) as exc:
        check_service_configs(load_graph(p), p)
    msg = str(exc.value)
    assert "\n" not in msg and f"service safety: {cfg}: policy" in msg, msg
