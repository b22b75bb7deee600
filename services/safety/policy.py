"""The safety decision: `decide(inputs, state, limits, now_ns) -> (Decision, new_state)`. Pure.

No I/O, no clock, no globals: the caller passes the time and the previous state in, and gets the new
state back. What depends on a Segmentation alone (its validity, its points that can ever count) is worked
out once per message and memoised on its SensorInput; that never changes a decision (see `_prefilter`).
Called at 50 Hz by services/safety/service.py; tested against tests/safety/expected_outcomes.csv and
property tests (tests/safety/test_decide_cache.py for the memo).

Rules:
- Fail safe, STOP: no input yet; a sensor stale (age > max(stale_periods x period, floor)), invalid
  (`valid` false, malformed arrays, capture stamp in the future) or missing, when no other fresh sensor
  covers the sector of travel (forward / reverse; both at standstill); SLOW instead when another one
  does. Vehicle state missing, invalid, or older than vehicle_timeout_ms; speed above the last band;
  an upstream service reporting unhealthy.
- Fields (services/safety/fields.py) of the band the measured speed falls in, on the predicted path.
  Points count by their class's safety role (forksense/contracts/classes.py): obstacle classes and persons
  inside the height band, other_ground when raised, and any point (ground included) whose confidence is
  below min_confidence when it is above obstacle height. min_points_* points in a field trigger it.
- Escalation is immediate. Release (to a less restrictive state) happens only when the inputs have
  asked for less for hold_ms without a break, judged on fields grown by hysteresis_m in length and width.
  While a hold (or the hysteresis margin) keeps the earlier state, its reasons are reported with
  RELEASE_HOLD, and so is whatever is wrong with the inputs now (INPUT_FAULTS): a sensor that goes stale
  while the truck is held in STOP for a person says STALE_INPUT in that cycle, not after the hold.
- With `release.person_release: manual` a STOP for a person (PERSON_STOP) latches like FAULT: it stays
  until a reset request arrives while the vehicle state is fresh, valid and at standstill, and the
  normal release rules apply from there. The default, `auto`, releases it after hold_ms like any STOP.
- FAULT latches on INTERNAL_ERROR (an exception here) and CONFIG_ERROR (the service could not load its
  limits, see `fault_decision`). It stays until the process restarts (which starts in STOP) or a reset
  request arrives while the vehicle state is fresh, valid and at standstill; a reset goes to STOP, and
  the normal release rules apply from there. The vehicle treats FAULT as STOP.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from forksense.can.dbc import Direction, Reason, SafetyState
from forksense.contracts.classes import CLASSES, SafetyRole
from services.safety import fields as F
from services.safety import guard as G
from services.safety.config import GuardMount, SafetyLimits

NS_PER_MS = 1_000_000
STEER_TOLERANCE_RAD = 0.01  # a reported angle this far beyond the truck's maximum is still plausible
NONE = Reason(0)
HEALTH_BITS = (
    Reason.NO_INPUT
    | Reason.STALE_INPUT
    | Reason.INVALID_INPUT
    | Reason.SENSOR_UNCOVERED
    | Reason.SENSOR_BLIND
    | Reason.SEMANTICS_STALE
)
# reported in every cycle they hold, whatever state a hold keeps (not kept in PolicyState: not sticky)
INPUT_FAULTS = HEALTH_BITS | Reason.VEHICLE_STATE_BAD | Reason.UPSTREAM_UNHEALTHY | Reason.OVERSPEED

# point roles for counting, from the class table (never literal ids); unknown ids count as uncertain
_OBSTACLE, _PERSON, _RAISED, _FREE, _UNCERTAIN = 0, 1, 2, 3, 4
_ROLE_CODE = {
    SafetyRole.OBSTACLE: _OBSTACLE,
    SafetyRole.PERSON: _PERSON,
    SafetyRole.NOT_DRIVEABLE: _RAISED,
    SafetyRole.FREE: _FREE,
    SafetyRole.IGNORED: _UNCERTAIN,
}
ROLE_LUT = np.full(256, _UNCERTAIN, dtype=np.uint8)
for _c in CLASSES:
    ROLE_LUT[_c.id] = _ROLE_CODE[_c.safety]


@dataclass(frozen=True)
class SensorInput:
    """One sensor's latest Segmentation. Treated as immutable (the service builds one per message, on
    read-only views of its tensors): what depends only on the message is computed once, on the first
    decision that needs it, and memoised on the object (`_memo`, see `_cached_well_formed`, `_reduced`)."""

    points_xyz_m: np.ndarray  # N x 3 float32, vehicle frame
    labels: np.ndarray  # N uint8 class ids
    confidence: np.ndarray  # N float16/float32
    stamp_ns: int  # capture time
    valid: bool
    _memo: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)


@dataclass(frozen=True)
class FrameInput:
    """One sensor's latest Frame (before the network), for the geometric guard. Immutable like
    SensorInput: its guard scan is computed once, on the first decision that needs it (`_guard_scan`)."""

    xyz_m: np.ndarray  # 3 x H x W float32, vehicle frame
    valid_mask: np.ndarray  # H x W uint8, 0 = no return
    stamp_ns: int  # capture time
    valid: bool
    _memo: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)


@dataclass(frozen=True)
class VehicleInput:
    speed_mps: float  # magnitude, front axle centre
    steering_angle_rad: float  # > 0 turns left (services/safety/fields.py)
    direction: Direction
    stamp_ns: int  # receipt time
    valid: bool


@dataclass(frozen=True)
class Inputs:
    sensors: Mapping[str, SensorInput] = field(default_factory=dict)  # latest per sensor; absent: none yet
    vehicle: VehicleInput | None = None
    unhealthy_upstream: frozenset[str] = frozenset()
    reset_fault: bool = False  # an operator's reset request (FAULT, and a person STOP in manual mode)
    frames: Mapping[str, FrameInput] = field(default_factory=dict)  # latest Frame per sensor with a guard


@dataclass(frozen=True)
class Decision:
    state: SafetyState
    speed_cap_mps: float
    reason: Reason
    nearest_obstacle_m: float | None = None
    nearest_obstacle_class: int = 0
    nearest_person_m: float | None = None
    perception_age_ms: float = math.inf
    stop_field_length_m: float = 0.0
    slow_field_length_m: float = 0.0
    field_width_m: float = 0.0


@dataclass(frozen=True)
class PolicyState:
    state: SafetyState = SafetyState.STOP
    reason: Reason = Reason.NO_INPUT
    clear_since_ns: int | None = None  # since when the inputs ask for less than `state`
    person_latched: bool = False  # manual release: a person STOP held until an operator's reset


INITIAL_STATE = PolicyState()


@dataclass(frozen=True)
class _Assessment:
    """What the inputs ask for, before the hold/hysteresis rules."""

    level: SafetyState  # with the normal fields
    release_level: SafetyState  # with the grown fields
    reason: Reason
    decision: Decision


def fault_decision(reason: Reason) -> tuple[Decision, PolicyState]:
    """FAULT, latched: for an exception here and for a config the service could not load."""
    decision = Decision(SafetyState.FAULT, 0.0, reason)
    return decision, PolicyState(SafetyState.FAULT, reason, None)


def decide(
    inputs: Inputs, state: PolicyState, limits: SafetyLimits, now_ns: int
) -> tuple[Decision, PolicyState]:
    try:
        return _decide(inputs, state, limits, now_ns)
    except Exception:  # noqa: BLE001 -- whatever went wrong, the output must be a latched safe state
        return fault_decision(Reason.INTERNAL_ERROR)


def _decide(
    inputs: Inputs, state: PolicyState, limits: SafetyLimits, now_ns: int
) -> tuple[Decision, PolicyState]:
    if state.state is SafetyState.FAULT:
        if not reset_allowed(inputs, limits, now_ns):
            return Decision(SafetyState.FAULT, 0.0, state.reason), state
        state = PolicyState(SafetyState.STOP, state.reason, None)
    assessed = _assess(inputs, limits, now_ns)
    if state.person_latched and not reset_allowed(inputs, limits, now_ns):
        # manual release: a person STOP stays until an operator's reset at standstill; what the inputs
        # ask for now is still reported
        kept = replace(state, clear_since_ns=None)
        reason = state.reason | (assessed.reason & INPUT_FAULTS)
        return replace(assessed.decision, state=state.state, speed_cap_mps=0.0, reason=reason), kept
    new_state = _transition(state, assessed, limits, now_ns)
    if _latches(assessed, limits):
        new_state = replace(new_state, person_latched=True)
    cap = _cap(new_state.state, limits)
    reason = new_state.reason | (assessed.reason & INPUT_FAULTS)
    return replace(assessed.decision, state=new_state.state, speed_cap_mps=cap, reason=reason), new_state


def _latches(a: _Assessment, limits: SafetyLimits) -> bool:
    """Manual release: the inputs ask for a person STOP now."""
    return (
        limits.release.person_release == "manual"
        and a.level >= SafetyState.STOP
        and bool(a.reason & Reason.PERSON_STOP)
    )


def reset_allowed(inputs: Inputs, limits: SafetyLimits, now_ns: int) -> bool:
    """An operator's reset request with the vehicle state fresh, valid and at standstill."""
    vehicle = inputs.vehicle
    return (
        inputs.reset_fault
        and _vehicle_reason(vehicle, limits, now_ns) == NONE
        and vehicle is not None
        and vehicle.speed_mps <= limits.watchdog.standstill_speed_mps
    )


def _cap(state: SafetyState, limits: SafetyLimits) -> float:
    if state is SafetyState.DRIVE:
        return limits.speed.max_speed_mps
    if state is SafetyState.SLOW:
        return limits.speed.slow_speed_mps
    return 0.0


def _transition(state: PolicyState, a: _Assessment, limits: SafetyLimits, now_ns: int) -> PolicyState:
    if a.level >= state.state:
        return PolicyState(a.level, a.reason, None)  # escalate (or stay) at once
    if a.release_level >= state.state:
        return PolicyState(state.state, state.reason, None)  # inside the hysteresis margin
    since = now_ns if state.clear_since_ns is None else state.clear_since_ns
    if now_ns - since >= limits.release.hold_ms * NS_PER_MS:
        # released to a level the grown fields still ask for: say why it is not lower yet
        held = Reason.RELEASE_HOLD if a.release_level > a.level else NONE
        return PolicyState(a.release_level, a.reason | held, None)
    return PolicyState(state.state, state.reason | Reason.RELEASE_HOLD, since)


def _vehicle_reason(vehicle: VehicleInput | None, limits: SafetyLimits, now_ns: int) -> Reason:
    if vehicle is None:
        return Reason.NO_INPUT | Reason.VEHICLE_STATE_BAD
    age_ms = (now_ns - vehicle.stamp_ns) / NS_PER_MS
    w = limits.watchdog
    fresh = -w.max_future_ms <= age_ms <= w.vehicle_timeout_ms
    sane = math.isfinite(vehicle.speed_mps) and math.isfinite(vehicle.steering_angle_rad)
    # an angle the truck cannot have: a sensor or wiring fault, whatever path it would predict
    possible = abs(vehicle.steering_angle_rad) <= limits.truck.max_steering_angle_rad + STEER_TOLERANCE_RAD
    return NONE if (vehicle.valid and fresh and sane and possible) else Reason.VEHICLE_STATE_BAD


def _sensor_reason(sensor: SensorInput | None, limits: SafetyLimits, now_ns: int, stale_ms: float) -> Reason:
    if sensor is None:
        return Reason.NO_INPUT
    age_ms = (now_ns - sensor.stamp_ns) / NS_PER_MS
    w = limits.watchdog
    if (
        not sensor.valid
        or age_ms < -w.max_future_ms
        or not _cached_well_formed(sensor)
        or len(sensor.labels) < limits.detection.min_segmentation_points  # a blinded sensor's: empty
    ):
        return Reason.INVALID_INPUT
    return Reason.STALE_INPUT if age_ms > stale_ms else NONE


def _well_formed(sensor: SensorInput) -> bool:
    pts = sensor.points_xyz_m
    n = pts.shape[0] if pts.ndim == 2 else -1
    return (
        pts.ndim == 2
        and pts.shape[1] == 3
        and sensor.labels.shape == (n,)
        and (sensor.confidence.shape == (n,))
        and _labels_are_class_ids(sensor.labels)
        and bool(np.isfinite(pts).all())  # a NaN point is no evidence of a clear field: fail to STOP
    )


def _cached_well_formed(sensor: SensorInput) -> bool:
    """`_well_formed`, once per message. An exception is not memoised: it is raised again next cycle."""
    memo = sensor._memo
    if "well_formed" not in memo:
        memo["well_formed"] = _well_formed(sensor)
    ok: bool = memo["well_formed"]
    return ok


def _labels_are_class_ids(labels: np.ndarray) -> bool:
    """Integers the class LUT can index (0..255): anything else would raise in the LUT lookup and latch
    FAULT (INTERNAL_ERROR) on one malformed message, where INVALID_INPUT recovers with the next good one."""
    if labels.dtype == np.uint8:
        return True  # every value is a LUT index: no pass over the labels on the usual path
    if labels.dtype.kind not in "iu":
        return False
    return labels.size == 0 or (int(labels.min()) >= 0 and int(labels.max()) < ROLE_LUT.size)


def _sectors(vehicle: VehicleInput | None) -> set[str]:
    if vehicle is not None and vehicle.direction is Direction.FORWARD:
        return {"forward"}
    if vehicle is not None and vehicle.direction is Direction.REVERSE:
        return {"reverse"}
    return {"forward", "reverse"}


def _guard_scan(frame: FrameInput, mount: GuardMount, limits: SafetyLimits) -> G.GuardScan:
    """guard.scan once per Frame and limits (identity: SafetyLimits is frozen), then only the returns
    and hazard cells that can ever count (`_reach`). An exception is not memoised."""
    memo = frame._memo
    cached = memo.get("guard")
    if cached is None or cached[0] is not limits:
        raw = G.scan(frame.xyz_m, frame.valid_mask, mount, limits.guard, limits.detection.max_height_m)
        box = _reach(limits)
        memo["guard"] = cached = (
            limits,
            replace(
                raw, obstacle_xy=_in_reach(raw.obstacle_xy, box), hazard_xy=_in_reach(raw.hazard_xy, box)
            ),
        )
    scan: G.GuardScan = cached[1]
    return scan


def prepare_frame(frame: FrameInput, sensor: str, limits: SafetyLimits) -> None:
    """Run the guard scan of a new Frame now (memoised on it), so that `decide` only reads it: for the
    caller that receives Frames in a thread of its own. Raises ValueError on a malformed Frame."""
    cover = limits.sensors.get(sensor)
    if cover is not None and cover.guard is not None:
        _guard_scan(frame, cover.guard, limits)


def _in_reach(xy: np.ndarray, box: tuple[float, float, float]) -> np.ndarray:
    x, y = xy[:, 0], xy[:, 1]
    kept: np.ndarray = xy[(x >= box[0]) & (x <= box[1]) & (np.abs(y) <= box[2])]
    return kept


def _frame_reason(frame: FrameInput | None, mount: GuardMount, limits: SafetyLimits, now_ns: int) -> Reason:
    """The geometry channel of a sensor with a guard: missing, invalid, stale or blind."""
    if frame is None:
        return Reason.NO_INPUT
    age_ms = (now_ns - frame.stamp_ns) / NS_PER_MS
    w = limits.watchdog
    shape_ok = (
        frame.xyz_m.ndim == 3
        and frame.xyz_m.shape[0] == 3
        and frame.valid_mask.shape == frame.xyz_m.shape[1:]
    )
    if not frame.valid or age_ms < -w.max_future_ms or not shape_ok:
        return Reason.INVALID_INPUT
    if age_ms > w.stale_bound_ms:
        return Reason.STALE_INPUT
    return Reason.SENSOR_BLIND if _guard_scan(frame, mount, limits).blind else NONE


@dataclass(frozen=True)
class _Health:
    level: SafetyState
    reason: Reason
    clear_by: list[str]  # sensors whose sector-clearing channel is usable (geometry with a guard)
    labels_from: list[str]  # sensors whose segmentations are used (only to add restriction with a guard)
    guarded: list[str]  # sensors of clear_by with a guard: their Frames' obstacles count
    semantics_fresh: bool  # every guarded sensor's labels are fresh: geometric obstacles need not be persons
    ages_ms: list[float]


def _channels(inputs: Inputs, limits: SafetyLimits, now_ns: int) -> tuple[Reason, _Health]:
    reason, clear_by, labels_from, guarded, ages, fresh = NONE, [], [], [], [], True
    for name, cover in limits.sensors.items():
        seg = inputs.sensors.get(name)
        if cover.guard is None:
            r = _sensor_reason(seg, limits, now_ns, limits.watchdog.stale_bound_ms)
            if r == NONE and seg is not None:
                clear_by.append(name)
                labels_from.append(name)
                ages.append((now_ns - seg.stamp_ns) / NS_PER_MS)
            reason |= r
            continue
        frame = inputs.frames.get(name)
        r = _frame_reason(frame, cover.guard, limits, now_ns)
        reason |= r
        if r == NONE and frame is not None:
            clear_by.append(name)
            guarded.append(name)
            ages.append((now_ns - frame.stamp_ns) / NS_PER_MS)
        if _sensor_reason(seg, limits, now_ns, limits.watchdog.semantic_stale_ms) == NONE:
            labels_from.append(name)
        else:
            fresh = False
            reason |= Reason.SEMANTICS_STALE
    return reason, _Health(SafetyState.DRIVE, NONE, clear_by, labels_from, guarded, fresh, ages)


def _health(inputs: Inputs, limits: SafetyLimits, now_ns: int) -> _Health:
    """Watchdog over all inputs: the level and reasons they ask for alone, and which channels count."""
    reason, h = _channels(inputs, limits, now_ns)
    level = SafetyState.SLOW if reason & ~Reason.SEMANTICS_STALE else SafetyState.DRIVE
    for sector in _sectors(inputs.vehicle):
        if not any(sector in limits.sensors[name].sectors for name in h.clear_by):
            level, reason = SafetyState.STOP, reason | Reason.SENSOR_UNCOVERED
    vehicle_reason = _vehicle_reason(inputs.vehicle, limits, now_ns)
    if vehicle_reason:
        level, reason = SafetyState.STOP, reason | vehicle_reason
    if inputs.unhealthy_upstream:
        level, reason = SafetyState.STOP, reason | Reason.UPSTREAM_UNHEALTHY
    return replace(h, level=level, reason=reason)


def _assess(inputs: Inputs, limits: SafetyLimits, now_ns: int) -> _Assessment:
    h = _health(inputs, limits, now_ns)
    level, reason = h.level, h.reason
    age_ms = max(h.ages_ms) if h.ages_ms else math.inf
    vehicle = inputs.vehicle
    if vehicle is None or reason & Reason.VEHICLE_STATE_BAD:
        return _Assessment(level, level, reason, Decision(level, 0.0, reason, perception_age_ms=age_ms))
    band = F.band_index(vehicle.speed_mps, limits)
    if band is None:
        level, reason = SafetyState.STOP, reason | Reason.OVERSPEED
        band = len(limits.fields.speed_bands_mps) - 1
    fs = F.field_set(limits.fields.speed_bands_mps[band], limits)
    hits = _Hits.collect(inputs, h, vehicle, fs, limits)
    field_level, field_reason = hits.level(fs, limits, grown=False)
    release_level, _ = hits.level(fs, limits, grown=True)
    decision = Decision(
        level,
        0.0,
        reason,
        hits.nearest_obstacle_m,
        hits.nearest_obstacle_class,
        hits.nearest_person_m,
        age_ms,
        fs.obstacle_stop.length_m,
        fs.obstacle_slow.length_m,
        2 * fs.obstacle_stop.half_width_m,
    )
    return _Assessment(max(level, field_level), max(level, release_level), reason | field_reason, decision)


_Part = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _envelope(vehicle: VehicleInput, fs: F.FieldSet, limits: SafetyLimits) -> list[float]:
    """Steering angles whose paths the fields cover: every angle reachable within the reaction time at
    the truck's maximum steering rate, sampled so that neighbouring paths' centre lines part by at most
    the fields' half width at the end of the longest field (their bands overlap)."""
    t = limits.truck
    reach = t.max_steering_rate_radps * limits.reaction.reaction_time_s
    lo = max(-t.max_steering_angle_rad, vehicle.steering_angle_rad - reach)
    hi = min(t.max_steering_angle_rad, vehicle.steering_angle_rad + reach)
    if hi <= lo:
        return [vehicle.steering_angle_rad]
    k_lo, k_hi = (F.path_curvature_1pm(a, t.wheelbase_m) for a in (lo, hi))
    length = fs.person_slow.grown(limits.release.hysteresis_m).length_m
    step = 2.0 * fs.obstacle_stop.half_width_m / (length * length)  # lateral offset ~ dk x L^2 / 2
    n = max(2, int(math.ceil((k_hi - k_lo) / step)) + 1)
    return [math.atan(k * t.wheelbase_m) for k in np.linspace(k_lo, k_hi, n)]


@dataclass(frozen=True)
class _Hits:
    """Path coordinates of the counted points of all usable channels; each point has a weight (a
    hazard cell of the guard weighs as many points as trigger a field on their own)."""

    s_obstacle: np.ndarray
    d_obstacle: np.ndarray
    label_obstacle: np.ndarray
    w_obstacle: np.ndarray
    s_person: np.ndarray
    d_person: np.ndarray
    w_person: np.ndarray

    @staticmethod
    def collect(
        inputs: Inputs, h: _Health, vehicle: VehicleInput, fs: F.FieldSet, limits: SafetyLimits
    ) -> _Hits:
        signs = {Direction.FORWARD: (1,), Direction.REVERSE: (-1,)}.get(vehicle.direction, (1, -1))
        widest = fs.person_slow.grown(limits.release.hysteresis_m)
        angles = _envelope(vehicle, fs, limits)
        paths = [F.make_path(limits, a, sign) for a in angles for sign in signs]
        boxes = np.array([F.bounding_box(path, widest) for path in paths])
        box = (boxes[:, 0].min(), boxes[:, 1].max(), boxes[:, 2].min(), boxes[:, 3].max())
        parts = [
            part
            for n in h.labels_from
            for part in _sensor_hits(_reduced(inputs.sensors[n], limits), paths, box, widest, limits)
        ]
        for name in h.guarded:
            mount = limits.sensors[name].guard
            assert mount is not None  # guarded sensors have one
            scan = _guard_scan(inputs.frames[name], mount, limits)
            parts += _geometry_hits(scan, paths, box, widest, limits, persons=not h.semantics_fresh)
        cat = [np.concatenate([p[i] for p in parts]) if parts else np.empty(0) for i in range(7)]
        return _Hits(*cat)

    @property
    def nearest_obstacle_m(self) -> float | None:
        return float(self.s_obstacle.min()) if self.s_obstacle.size else None

    @property
    def nearest_obstacle_class(self) -> int:
        return int(self.label_obstacle[np.argmin(self.s_obstacle)]) if self.s_obstacle.size else 0

    @property
    def nearest_person_m(self) -> float | None:
        return float(self.s_person.min()) if self.s_person.size else None

    def level(self, fs: F.FieldSet, limits: SafetyLimits, grown: bool) -> tuple[SafetyState, Reason]:
        g = limits.release.hysteresis_m if grown else 0.0
        k_obs, k_per = limits.detection.min_points_obstacle, limits.detection.min_points_person
        person = (self.s_person, self.d_person, self.w_person, k_per)
        obstacle = (self.s_obstacle, self.d_obstacle, self.w_obstacle, k_obs)
        checks = (
            (person, fs.person_stop, SafetyState.STOP, Reason.PERSON_STOP),
            (obstacle, fs.obstacle_stop, SafetyState.STOP, Reason.OBSTACLE_STOP),
            (person, fs.person_slow, SafetyState.SLOW, Reason.PERSON_SLOW),
            (obstacle, fs.obstacle_slow, SafetyState.SLOW, Reason.OBSTACLE_SLOW),
        )
        level, reason = SafetyState.DRIVE, NONE
        for (s, d, w, k), spec, lvl, bit in checks:
            if float(w[F.inside(s, d, spec.grown(g))].sum()) >= k:
                level, reason = max(level, lvl), reason | bit
        return level, reason


def _on_paths(
    x: np.ndarray, y: np.ndarray, paths: list[F.Path], widest: F.FieldSpec
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per path: (s, d, index) of the points near enough to it to ever be in a field."""
    out = []
    for path in paths:
        s, d = F.path_coordinates(path, x, y)
        near = np.flatnonzero(
            (s >= -F.FACE_TOLERANCE_M) & (s <= widest.length_m) & (d <= widest.half_width_m)
        )
        out.append((s[near], d[near], near))
    return out


def _geometry_hits(
    scan: G.GuardScan,
    paths: list[F.Path],
    box: tuple[float, float, float, float],
    widest: F.FieldSpec,
    limits: SafetyLimits,
    persons: bool,
) -> list[_Part]:
    """A guard's obstacle returns (weight 1) and hazard cells (weight min_points_obstacle) as obstacles
    with class 0; the returns also as possible persons while the semantics are stale."""
    xy = np.concatenate([scan.obstacle_xy, scan.hazard_xy])
    weight = np.concatenate(
        [
            np.ones(len(scan.obstacle_xy)),
            np.full(len(scan.hazard_xy), float(limits.detection.min_points_obstacle)),
        ]
    )
    is_return = np.arange(len(xy)) < len(scan.obstacle_xy)
    x, y = xy[:, 0], xy[:, 1]
    keep = np.flatnonzero((x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3]))
    out: list[_Part] = []
    for s, d, near in _on_paths(x[keep], y[keep], paths, widest):
        idx = keep[near]
        labels = np.zeros(len(idx), np.uint8)
        p = is_return[idx] if persons else np.zeros(len(idx), bool)
        out.append((s, d, labels, weight[idx], s[p], d[p], np.ones(int(p.sum()))))
    return out


def _height_band(limits: SafetyLimits) -> tuple[float, float]:
    """(low, high): a point outside low <= z <= high never counts. One definition for `_sensor_hits` and
    `_prefilter`, which must compare z exactly alike (same dtypes, same values: same result)."""
    det = limits.detection
    low = det.ground_z_m + min(
        det.obstacle_min_height_m, det.person_min_height_m, det.raised_ground_min_height_m
    )
    return low, det.ground_z_m + det.max_height_m


def _sensor_hits(
    sensor: SensorInput,
    paths: list[F.Path],
    box: tuple[float, float, float, float],
    widest: F.FieldSpec,
    limits: SafetyLimits,
) -> list[_Part]:
    """Prefilter by bounding box and height, classify, and return path coordinates of counted points."""
    det = limits.detection
    pts = sensor.points_xyz_m
    low, high = _height_band(limits)
    # one cut over the full cloud on the box's narrower side, the rest on what is left
    col, lo, hi = (0, box[0], box[1]) if box[1] - box[0] <= box[3] - box[2] else (1, box[2], box[3])
    first = pts[:, col]
    idx = np.flatnonzero((first >= lo) & (first <= hi))
    sub = pts.take(idx, axis=0)
    x, y, z = sub[:, 0], sub[:, 1], sub[:, 2]
    in_box = (x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])
    keep = np.flatnonzero(in_box & (z >= low) & (z <= high))
    idx, sub = idx.take(keep), sub.take(keep, axis=0)
    h = sub[:, 2] - det.ground_z_m
    labels = sensor.labels.take(idx)
    role = ROLE_LUT[labels]
    uncertain = ~(sensor.confidence.take(idx).astype(np.float32) >= det.min_confidence) | (role == _UNCERTAIN)
    person = (role == _PERSON) & (h >= det.person_min_height_m)
    # ground (driveable or not) where no ground can be: a label never clears a raised point
    raised = ((role == _RAISED) | (role == _FREE)) & (h >= det.raised_ground_min_height_m)
    obstacle = ((role == _OBSTACLE) | uncertain) & (h >= det.obstacle_min_height_m) & ~person
    obstacle |= raised & ~person
    x64, y64 = sub[:, 0].astype(np.float64), sub[:, 1].astype(np.float64)
    out: list[_Part] = []
    for s, d, near in _on_paths(x64, y64, paths, widest):
        o, p = obstacle[near], person[near]
        out.append((s[o], d[o], labels[near][o], np.ones(int(o.sum())), s[p], d[p], np.ones(int(p.sum()))))
    return out


# ---- per-message prefilter ----------------------------------------------------------------------------
# A point can only count (be in `_Hits`) if `_sensor_hits` keeps it: height band, bounding box, and
# `near`: s in [-FACE_TOLERANCE_M, L], d <= W for L, W of the band's widest field (person_slow grown by
# hysteresis). Its foot on the path (arc length |s| from the leading face's centre) is at most |s| away
# from that centre (a chord is never longer than its arc; straight: |s| exactly) and the point at most d
# from its foot, so it lies within max(L, FACE_TOLERANCE_M) + W of the leading face's centre, (lead_x, 0),
# for ANY steering angle, either face. The band is one of the configured ones (the last when overspeed):
# the reach uses the largest L and W over all bands. The prefilter keeps the box around both such discs,
# grown by a margin far above the float rounding of the path coordinates (compared in float64), and the
# height band with `_sensor_hits`'s own comparison (`_height_band`); the per-cycle code then runs
# unchanged on the kept points, in their original order, so it finds the same hits bit for bit (every
# per-cycle test is per point) and the same first minimum.
_REACH_MARGIN_M = 0.1
_REACH_REL_MARGIN = 1e-3


def _reach(limits: SafetyLimits) -> tuple[float, float, float]:
    """(x_min, x_max, y_abs_max) outside of which no point can count, whatever the vehicle state."""
    widest = [
        F.field_set(band, limits).person_slow.grown(limits.release.hysteresis_m)
        for band in limits.fields.speed_bands_mps
    ]
    reach = max(max(w.length_m for w in widest), F.FACE_TOLERANCE_M) + max(w.half_width_m for w in widest)
    leads = [F.make_path(limits, 0.0, sign).lead_x_m for sign in (1, -1)]

    def pad(v: float) -> float:
        return _REACH_MARGIN_M + _REACH_REL_MARGIN * abs(v)

    x_min, x_max = min(leads) - reach, max(leads) + reach
    return x_min - pad(x_min), x_max + pad(x_max), reach + pad(reach)


def _prefilter(sensor: SensorInput, limits: SafetyLimits) -> SensorInput:
    """The points of a well-formed message that can ever count under `limits`, in their order."""
    x_min, x_max, y_abs = (np.float64(v) for v in _reach(limits))  # compared in float64, padded
    low, high = _height_band(limits)  # compared exactly as `_sensor_hits` does
    pts = sensor.points_xyz_m
    z = np.ascontiguousarray(pts[:, 2])  # same values; compares several times faster than strided
    idx = np.flatnonzero((z >= low) & (z <= high))
    sub = pts.take(idx, axis=0)
    x, y = np.ascontiguousarray(sub[:, 0]), np.ascontiguousarray(sub[:, 1])
    keep = np.flatnonzero((x >= x_min) & (x <= x_max) & (y >= -y_abs) & (y <= y_abs))
    idx = idx.take(keep)
    return SensorInput(
        sub.take(keep, axis=0),
        sensor.labels.take(idx),
        sensor.confidence.take(idx),
        sensor.stamp_ns,
        sensor.valid,
    )


def _reduced(sensor: SensorInput, limits: SafetyLimits) -> SensorInput:
    """`_prefilter`, once per message and limits (identity: SafetyLimits is frozen)."""
    memo = sensor._memo
    cached = memo.get("reduced")
    if cached is None or cached[0] is not limits:
        cached = memo["reduced"] = (limits, _prefilter(sensor, limits))
    reduced: SensorInput = cached[1]
    return reduced
