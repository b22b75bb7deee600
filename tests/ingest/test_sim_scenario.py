"""Scenario files: the shipped ones load and mean what they say; bad ones fail naming the file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from forksense.scenario import Place, RouteSpec, ScenarioError, load_scenario
from services.ingest.sim.yard import build_yard

SCENARIOS = Path(__file__).resolve().parents[2] / "deploy" / "scenarios"


def test_shipped_scenarios_load_and_build():
    paths = sorted(SCENARIOS.glob("*.yaml"))
    names = {p.stem for p in paths}
    assert {"default", "person_behind_rack", "iso_test_pieces"} <= names
    for path in paths:
        scenario = load_scenario(path)
        yard = build_yard(scenario)
        assert scenario.route is not None and yard.route == scenario.route


def test_unknown_key_names_the_file_and_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nyard: {seed: 1, seeds: 2}\n")
    with pytest.raises(ScenarioError) as err:
        load_scenario(bad)
    msg = str(err.value)
    assert str(bad) in msg and "yard.seeds" in msg and "\n" not in msg


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("name: x\nroute: {waypoints_m: [[0, 0]]}\n", "route.waypoints_m"),
        ("name: x\nactors: [{kind: dragon, path: [{x_m: 0, y_m: 0}]}]\n", "actors.0.kind"),
        ("name: x\nactors: [{kind: person, path: [{route_s_m: 3}]}]\n", "no route"),
        ("name: x\nroute: {waypoints_m: [[0, 0], [1, 0]], planned_speed_mps: 9}\n", "planned_speed_mps"),
        ("- just\n- a list\n", "mapping"),
        ("name: [unclosed\n", "cannot read"),
    ],
)
def test_bad_scenarios_fail_clearly(tmp_path, text, needle):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=needle) as err:
        load_scenario(path)
    assert str(err.value).startswith(str(path))


def test_missing_file_fails_clearly(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")


def test_a_place_is_absolute_or_along_the_route():
    with pytest.raises(ValueError):
        Place(x_m=1.0, y_m=2.0, route_s_m=3.0)
    with pytest.raises(ValueError):
        Place(x_m=1.0)
    route = RouteSpec(waypoints_m=[(0, 0), (10, 0), (10, 10)])
    assert route.length_m() == pytest.approx(20.0)
    assert route.place(Place(route_s_m=4.0, lateral_m=2.0)) == pytest.approx((4.0, 2.0))
    x, y, yaw = route.pose_at(15.0)
    assert (x, y, yaw) == pytest.approx((10.0, 5.0, math.pi / 2))
    assert route.place(Place(route_s_m=15.0, lateral_m=1.0)) == pytest.approx((9.0, 5.0))
    assert route.pose_at(99.0)[:2] == pytest.approx((10.0, 10.0))  # clamped at the end


def test_looped_route_wraps():
    route = RouteSpec(waypoints_m=[(0, 0), (10, 0), (10, 10)], loop=True)
    assert route.length_m() == pytest.approx(20 + math.hypot(10, 10))
    assert route.pose_at(route.length_m() + 4.0)[:2] == pytest.approx((4.0, 0.0))


def test_person_behind_rack_steps_out_six_metres_ahead_at_four_seconds():
    scenario = load_scenario(SCENARIOS / "person_behind_rack.yaml")
    yard = build_yard(scenario)
    person = next(a for a in yard.actors if a.kind == "person")
    v = scenario.route.planned_speed_mps
    fork_tip_s = v * 4.0 + 2.7
    start = person.path.at(4.0)[:2]
    assert scenario.route.place(Place(route_s_m=fork_tip_s + 6.0, lateral_m=-4.3)) == pytest.approx(start)
    assert person.path.at(3.0)[:2] == pytest.approx(start)  # waits until t = 4 s
    later = person.path.at(5.0)[:2]
    assert math.dist(start, later) == pytest.approx(1.4)
    # the scripted rack stands (so it is static scenery) between the truck's lane and the person
    cx, cy = scenario.route.place(Place(route_s_m=8.9, lateral_m=-4.3))
    rack = [
        p for p in yard.static if p.cls == 4 and abs(p.pose[0, 3] - cx) < 5.5 and abs(p.pose[1, 3] - cy) < 0.7
    ]
    assert len(rack) > 10 and max(p.pose[0, 3] for p in rack) < start[0]


def test_iso_scenario_has_the_standard_test_pieces():
    yard = build_yard(load_scenario(SCENARIOS / "iso_test_pieces.yaml"))
    sizes = sorted({(round(2 * p.half[0], 3), round(2 * p.half[2], 3)) for p in yard.static if p.cls == 3})
    assert sizes == [(0.07, 0.4), (0.2, 0.6)]
