"""Safety limits: every figure the policy uses, as a strict pydantic model (units in names).

Pure: imports neither Zenoh nor protobuf, so the policy and its tests load it directly. The service's own
settings (CAN bus, Zenoh, rates) wrap this in services/safety/service.py. Profiles: deploy/config/
safety_gpu.yaml (perception at 10 Hz) and safety_cpu.yaml (perception at ~2 Hz: longer reaction time,
longer fields, lower speed cap, longer staleness bound).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    # no inf/nan: YAML's .nan/.inf pass gt/ge bounds or none (ground_z_m = .nan made every height test
    # false, so no point ever counted and the truck drove blind); an infinite timeout is never stale
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class TruckGeometry(_Strict):
    """Vehicle frame: ISO 8855, origin at the rear (steered) axle centre. The front axle is fixed."""

    wheelbase_m: float = Field(1.6, gt=0)
    width_m: float = Field(1.2, gt=0)
    front_overhang_m: float = Field(1.2, ge=0)  # front axle to the front face (fork tips)
    rear_overhang_m: float = Field(0.6, ge=0)  # rear axle to the back of the counterweight
    max_steering_angle_rad: float = Field(1.3, gt=0, le=1.6)
    # fields cover every angle reachable within the reaction time from the reported one; 0: the
    # reported angle only (a truck whose steering cannot move while the brake builds up)
    max_steering_rate_radps: float = Field(0.8, ge=0)


class ReactionBudget(_Strict):
    """Detection-to-braking budget (docs/design.md, safety stage); T of the field lengths is its sum."""

    scan_age_ms: float = Field(150, ge=0)
    inference_ms: float = Field(100, ge=0)
    output_cycle_ms: float = Field(20, ge=0)
    can_ms: float = Field(10, ge=0)
    controller_ms: float = Field(50, ge=0)
    brake_buildup_ms: float = Field(200, ge=0)

    @property
    def reaction_time_s(self) -> float:
        parts = (self.scan_age_ms, self.inference_ms, self.output_cycle_ms, self.can_ms)
        return (sum(parts) + self.controller_ms + self.brake_buildup_ms) / 1000.0


class FieldSettings(_Strict):
    deceleration_mps2: float = Field(1.0, gt=0)  # loaded truck, worst floor
    tolerance_factor: float = Field(1.1, ge=1.0)
    length_margin_m: float = Field(0.35, ge=0)
    slowdown_time_s: float = Field(1.5, ge=0)  # slowdown field = stop field + this x v
    lateral_margin_m: float = Field(0.2, ge=0)  # each side
    person_lateral_margin_m: float = Field(0.8, ge=0)  # extra each side: a person walking into the path
    person_length_margin_m: float = Field(0.8, ge=0)  # extra along the path
    speed_bands_mps: list[float] = Field(default_factory=lambda: [0.5, 1.0, 1.5, 2.0])

    @model_validator(mode="after")
    def _bands_increase(self) -> FieldSettings:
        bands = self.speed_bands_mps
        if not bands or bands[0] <= 0 or any(b >= c for b, c in zip(bands, bands[1:], strict=False)):
            raise ValueError("speed_bands_mps must be positive and strictly increasing")
        return self


class DetectionSettings(_Strict):
    ground_z_m: float = 0.0  # ground height in the vehicle frame
    obstacle_min_height_m: float = Field(0.10, ge=0)
    person_min_height_m: float = Field(0.05, ge=0)
    raised_ground_min_height_m: float = Field(0.15, ge=0)  # other_ground above this counts
    max_height_m: float = Field(2.5, gt=0)  # above the truck's height plus margin: ignored
    min_confidence: float = Field(0.5, ge=0, le=1)  # below: the point counts as an obstacle
    min_points_obstacle: int = Field(3, ge=1)
    min_points_person: int = Field(1, ge=1)
    # fewer points than this in a segmentation: INVALID (a blinded sensor's is empty, not clear)
    min_segmentation_points: int = Field(1, ge=1)


class WatchdogSettings(_Strict):
    perception_period_ms: float = Field(100, gt=0)
    stale_periods: float = Field(2.0, gt=0)
    stale_floor_ms: float = Field(250, gt=0)
    max_future_ms: float = Field(50, ge=0)  # capture stamps further in the future are invalid
    vehicle_timeout_ms: float = Field(100, gt=0)
    standstill_speed_mps: float = Field(0.05, ge=0)
    # segmentations of a sensor with a guard older than this are stale: its labels are not used and
    # every geometric obstacle counts as a possible person (SEMANTICS_STALE). Sensors without a guard
    # use stale_bound_ms for their segmentations.
    semantic_stale_ms: float = Field(250, gt=0)

    @property
    def stale_bound_ms(self) -> float:
        return max(self.stale_periods * self.perception_period_ms, self.stale_floor_ms)


class ReleaseSettings(_Strict):
    hold_ms: float = Field(500, gt=0)  # 0 would release at the first clear cycle: no hold at all
    # auto: a person STOP releases after hold_ms like any other; manual: it stays until an operator's
    # reset at standstill (sites whose risk assessment asks for it)
    person_release: Literal["auto", "manual"] = "auto"
    hysteresis_m: float = Field(0.3, ge=0)  # fields are this much longer and wider for release


class SpeedSettings(_Strict):
    max_speed_mps: float = Field(2.0, gt=0, le=5.0)  # cap in DRIVE (5.0 = SpeedCap range in the DBC)
    slow_speed_mps: float = Field(0.5, gt=0)  # cap in SLOW


Box = tuple[float, float, float, float, float, float]  # x_min, x_max, y_min, y_max, z_min, z_max


class GuardMount(_Strict):
    """Where one sensor sits and what it must see, for the geometric guard (services/safety/guard.py).

    Ranges and azimuths are horizontal, about the sensor's (x, y) in the vehicle frame: azimuth 0 =
    vehicle +x, counter-clockwise, degrees in [-180, 360]."""

    origin_xy_m: tuple[float, float]  # the sensor's x, y in the vehicle frame (deploy/config/mounts.yaml)
    self_mask: list[Box] = Field(default_factory=list)  # the truck's body, mast, forks, load: dropped
    # the truck's self-mask file (deploy/config/self_mask.yaml: what the simulator renders as the ego
    # body): its boxes, grown by its margin, are added to self_mask, so one file describes the truck
    self_mask_file: str | None = None
    ground_range_m: tuple[float, float] = (2.0, 8.0)  # the ground must return in this band ...
    ground_azimuth_deg: tuple[float, float] = (-70.0, 70.0)  # ... within these azimuths

    @model_validator(mode="before")
    @classmethod
    def _with_mask_file(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not data.get("self_mask_file"):
            return data
        from forksense.lidar.self_mask import load_self_mask  # reads a file: only when one is named

        mask = load_self_mask(data["self_mask_file"])  # SelfMaskError (a ValueError): one line, the file
        m = mask.margin_m
        grown = [(b[0] - m, b[1] + m, b[2] - m, b[3] + m, b[4] - m, b[5] + m) for b in mask.boxes().tolist()]
        return {**data, "self_mask": [*data.get("self_mask", []), *grown]}

    @model_validator(mode="after")
    def _ordered(self) -> GuardMount:
        for name in ("ground_range_m", "ground_azimuth_deg"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} must be [low, high] with low < high")
        if (
            self.ground_range_m[0] < 0
            or not -180 <= self.ground_azimuth_deg[0] < self.ground_azimuth_deg[1] <= 360
        ):
            raise ValueError("ground_range_m must be >= 0 and ground_azimuth_deg within [-180, 360]")
        for box in self.self_mask:
            if not (box[0] < box[1] and box[2] < box[3] and box[4] < box[5]):
                raise ValueError(
                    f"self_mask box {list(box)} is not [x0, x1, y0, y1, z0, z1] with each low < high"
                )
        return self


class GuardSettings(_Strict):
    """The geometric guard's ground model and thresholds (services/safety/guard.py)."""

    sectors: int = Field(360, ge=8, le=4096)  # azimuth sectors of the polar grid
    bin_m: float = Field(0.25, gt=0)  # range bins of the polar grid
    range_m: float = Field(15.0, gt=0)  # returns further away are not looked at
    obstacle_height_m: float = Field(0.2, gt=0)  # a return this high above the local ground counts
    ground_tolerance_m: float = Field(0.08, ge=0)  # a cell's lowest return this near the ground: ground
    max_slope: float = Field(0.15, ge=0, le=1.0)  # ground may rise or fall this much per metre (pitch, ramps)
    missing_run_m: float = Field(1.0, gt=0)  # no return over this much range where ground is expected: hazard
    blind_groups: int = Field(8, ge=1, le=64)  # the ground band's azimuths in this many groups ...
    min_seen_fraction: float = Field(0.5, ge=0, le=1)  # ... each needs returns in this share of its sectors


class SensorCover(_Strict):
    sectors: list[Literal["forward", "reverse"]] = Field(min_length=1)
    guard: GuardMount | None = None  # None: covered by its segmentations alone (labels trusted)


class SafetyLimits(_Strict):
    truck: TruckGeometry = TruckGeometry()
    reaction: ReactionBudget = ReactionBudget()
    fields: FieldSettings = FieldSettings()
    detection: DetectionSettings = DetectionSettings()
    watchdog: WatchdogSettings = WatchdogSettings()
    release: ReleaseSettings = ReleaseSettings()
    speed: SpeedSettings = SpeedSettings()
    guard: GuardSettings = GuardSettings()
    sensors: dict[str, SensorCover] = Field(
        default_factory=lambda: {
            "front": SensorCover(sectors=["forward"]),
            "rear_down": SensorCover(sectors=["forward", "reverse"]),
        },
        min_length=1,
    )

    @model_validator(mode="after")
    def _budget_covers_stale_bound(self) -> SafetyLimits:
        """The fields are sized for data as old as the reaction budget says; the watchdog must not
        accept older data (scan age + inference covers the oldest input a sector may be cleared by)."""
        budget = self.reaction.scan_age_ms + self.reaction.inference_ms
        bound = self.watchdog.stale_bound_ms
        if budget < bound:
            raise ValueError(
                f"reaction.scan_age_ms + reaction.inference_ms = {budget:g} ms is below the watchdog's "
                f"stale bound max(stale_periods x perception_period_ms, stale_floor_ms) = {bound:g} ms: "
                "the fields would be too short for the oldest input accepted"
            )
        return self

    @model_validator(mode="after")
    def _speeds_fit_bands(self) -> SafetyLimits:
        if self.speed.slow_speed_mps > self.speed.max_speed_mps:
            raise ValueError("speed.slow_speed_mps exceeds speed.max_speed_mps")
        if self.speed.max_speed_mps > self.fields.speed_bands_mps[-1]:
            raise ValueError("speed.max_speed_mps is above the last speed band: no field covers it")
        return self
