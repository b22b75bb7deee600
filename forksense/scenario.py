"""Scenario files (deploy/scenarios/*.yaml): the yard, the truck's route and scripted actors.

Shared by the yard simulator (services/ingest/sim) and the vehicle simulator: both read the route and the
planned speed from here. Pure pydantic + PyYAML; no numpy, no Zenoh.

Coordinates are the yard frame (metres, x east, y north, z up). The procedural yard always lays its main
aisle along the x axis centred on y = 0, so a route along y = -2 drives on the right-hand lane of it.

A place is either absolute (`x_m`, `y_m`) or relative to the route (`route_s_m` along the route polyline,
`lateral_m` to the left of its direction). "A person 6 m ahead of the truck at t = 4 s" on a 1.5 m/s
route is `route_s_m: 12` (1.5 * 4 + 6).

Example:

    name: person_crossing
    duration_s: 12
    yard: {seed: 3}
    route: {waypoints_m: [[-30, -2], [30, -2]], planned_speed_mps: 1.5}
    actors:
      - kind: person
        path: [{route_s_m: 12, lateral_m: 4}, {route_s_m: 12, lateral_m: -4}]
        speed_mps: 1.4
        start_t_s: 4
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from forksense.config import ConfigError, load

ActorKind = Literal[
    "person",  # articulated person (walks when moving; `pose` for others), optional hi-vis vest
    "forklift",
    "car",
    "rack",  # one outdoor pallet rack row, 4 bays along the heading
    "pallet",  # a loaded pallet on the ground
    "test_piece_standing",  # ISO 3691-4 cylinder 200 mm x 600 mm, upright
    "test_piece_lying",  # the same cylinder lying on the ground, axis across the heading
    "test_piece_leg",  # ISO 3691-4 cylinder 70 mm x 400 mm, upright
]


PersonPose = Literal["stand", "walk", "crouch", "carry", "bend", "kneel", "sit"]


class ScenarioError(ConfigError):
    """A scenario file that cannot be read; the message names the file and the problem in one line."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Place(_Strict):
    """A point in the yard: absolute (x_m, y_m) or along the route (route_s_m, lateral_m to the left)."""

    x_m: float | None = None
    y_m: float | None = None
    route_s_m: float | None = None
    lateral_m: float = 0.0

    @model_validator(mode="after")
    def _one_form(self) -> Place:
        absolute = self.x_m is not None and self.y_m is not None
        if absolute == (self.route_s_m is not None) or (self.x_m is None) != (self.y_m is None):
            raise ValueError("a place needs either x_m and y_m, or route_s_m (with optional lateral_m)")
        return self


class YardSpec(_Strict):
    """The procedural yard. Counts left at None are drawn from the seed."""

    seed: int = 0
    size_m: tuple[float, float] = (90.0, 60.0)
    procedural: bool = True  # False: only the ground, the perimeter and the scripted actors
    cross_aisles_x_m: list[float] | None = None  # where cross aisles (7 m wide, along y) run; None: drawn
    racks: int | None = Field(default=None, ge=0, le=12)
    parked_forklifts: int | None = Field(default=None, ge=0, le=12)
    moving_forklifts: int | None = Field(default=None, ge=0, le=8)
    cars: int | None = Field(default=None, ge=0, le=30)
    persons: int | None = Field(default=None, ge=0, le=30)
    test_pieces: int | None = Field(default=None, ge=0, le=10)
    clear_route_m: float = Field(default=2.5, ge=0.0)  # procedural content keeps this far off the route


class RouteSpec(_Strict):
    """The truck's path: a polyline driven at the planned speed (the vehicle simulator may slow down)."""

    waypoints_m: list[tuple[float, float]] = Field(min_length=2)
    planned_speed_mps: float = Field(default=1.5, ge=0.0, le=3.0)
    loop: bool = False  # drive back to the first waypoint and around again

    def points(self) -> list[tuple[float, float]]:
        pts = list(self.waypoints_m)
        return pts + [pts[0]] if self.loop else pts

    def length_m(self) -> float:
        pts = self.points()
        return sum(math.dist(a, b) for a, b in zip(pts[:-1], pts[1:], strict=True))

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_rad) at arc length s_m; clamped at the end, wrapped when looping."""
        pts = self.points()
        total = self.length_m()
        s = s_m % total if self.loop and total > 0 else min(max(s_m, 0.0), total)
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            seg = math.dist(a, b)
            if s <= seg or b is pts[-1]:
                f = 0.0 if seg == 0 else min(s / seg, 1.0)
                yaw = math.atan2(b[1] - a[1], b[0] - a[0])
                return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), yaw)
            s -= seg
        raise AssertionError("unreachable")

    def place(self, p: Place) -> tuple[float, float]:
        """The yard position of a place."""
        if p.route_s_m is None:
            return (float(p.x_m), float(p.y_m))  # type: ignore[arg-type]
        x, y, yaw = self.pose_at(p.route_s_m)
        return (x - math.sin(yaw) * p.lateral_m, y + math.cos(yaw) * p.lateral_m)


@dataclass
class Path2D:
    """A walk or drive: stand at points[0] until start_t_s, then follow the polyline at speed_mps."""

    points: list[tuple[float, float]]
    speed_mps: float = 0.0
    start_t_s: float = 0.0
    loop: bool = False
    yaw_rad: float | None = None

    def at(self, t_s: float) -> tuple[float, float, float, float]:
        """(x, y, yaw, distance travelled) at time t."""
        pts = self.points + ([self.points[0]] if self.loop and len(self.points) > 2 else [])
        if self.loop and len(self.points) == 2:
            pts = [self.points[0], self.points[1], self.points[0]]
        segs = [(a, b, math.dist(a, b)) for a, b in zip(pts[:-1], pts[1:], strict=True)]
        total = sum(s for _, _, s in segs)
        dist = max(0.0, t_s - self.start_t_s) * self.speed_mps
        s = dist % total if self.loop and total > 0 else min(dist, total)
        if not segs:
            yaw = self.yaw_rad or 0.0
            return (*pts[0], yaw, 0.0)
        for a, b, seg in segs:
            if s <= seg or (a, b, seg) == segs[-1]:
                f = 0.0 if seg == 0 else min(s / seg, 1.0)
                yaw = math.atan2(b[1] - a[1], b[0] - a[0]) if self.yaw_rad is None else self.yaw_rad
                moving = dist < total or self.loop
                return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), yaw, dist if moving else 0.0)
            s -= seg
        raise AssertionError("unreachable")


class ActorSpec(_Strict):
    """A scripted actor: waits at path[0] until start_t_s, then follows the path at speed_mps."""

    kind: ActorKind
    path: list[Place] = Field(min_length=1)
    speed_mps: float = Field(default=0.0, ge=0.0, le=10.0)
    start_t_s: float = 0.0
    yaw_deg: float | None = None  # heading while standing; default: along the path (or the route)
    loop: bool = False
    vest: bool = False  # persons: retroreflective vest tape
    pose: PersonPose | None = None  # persons: default walk when moving, else stand


class Scenario(_Strict):
    name: str
    description: str = ""
    duration_s: float = Field(default=20.0, gt=0.0)
    yard: YardSpec = YardSpec()
    route: RouteSpec | None = None  # None: the simulator draws a route along the yard's aisles
    actors: list[ActorSpec] = []

    @model_validator(mode="after")
    def _route_places_need_route(self) -> Scenario:
        uses_route = any(p.route_s_m is not None for a in self.actors for p in a.path)
        if uses_route and self.route is None:
            raise ValueError("actors use route_s_m but the scenario has no route")
        return self


def track(spec: ActorSpec, route: RouteSpec) -> Path2D:
    """Where a scripted actor is over time (the yard simulator moves it so; the demo's reaction
    measurement reads the same)."""
    pts = [route.place(p) for p in spec.path]
    yaw = None if spec.yaw_deg is None else math.radians(spec.yaw_deg)
    if yaw is None and len(pts) == 1:
        yaw = route.pose_at(spec.path[0].route_s_m or 0.0)[2]
    return Path2D(pts, spec.speed_mps, spec.start_t_s, spec.loop, yaw)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML; any problem raises ScenarioError naming the file."""
    return load(Scenario, path, error=ScenarioError, what="scenario")
