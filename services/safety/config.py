"""Safety limits: every figure the policy uses, as a strict pydantic model (units in names).

Pure: imports neither Zenoh nor protobuf, so the policy and its tests load it directly. The service's own
settings (CAN bus, Zenoh, rates) wrap this in services/safety/service.py. Profiles: deploy/config/
safety_gpu.yaml (perception at 10 Hz) and safety_cpu.yaml (perception at ~2 Hz: longer reaction time,
longer fields, lower speed cap, longer staleness bound).
"""

from __future__ import annotations

from typing import Literal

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


class ReactionBudget(_Strict):
    """Detection-to-braking budget (docs/design.md, safety stage); T of the field lengths is its sum."""

    scan_age_ms: float = Field(100, ge=0)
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


class WatchdogSettings(_Strict):
    perception_period_ms: float = Field(100, gt=0)
    stale_periods: float = Field(2.0, gt=0)
    stale_floor_ms: float = Field(250, gt=0)
    max_future_ms: float = Field(50, ge=0)  # capture stamps further in the future are invalid
    vehicle_timeout_ms: float = Field(100, gt=0)
    standstill_speed_mps: float = Field(0.05, ge=0)

    @property
    def stale_bound_ms(self) -> float:
        return max(self.stale_periods * self.perception_period_ms, self.stale_floor_ms)


class ReleaseSettings(_Strict):
    hold_ms: float = Field(500, ge=0)
    hysteresis_m: float = Field(0.3, ge=0)  # fields are this much longer and wider for release


class SpeedSettings(_Strict):
    max_speed_mps: float = Field(2.0, gt=0, le=5.0)  # cap in DRIVE (5.0 = SpeedCap range in the DBC)
    slow_speed_mps: float = Field(0.5, gt=0)  # cap in SLOW


class SensorCover(_Strict):
    sectors: list[Literal["forward", "reverse"]] = Field(min_length=1)


class SafetyLimits(_Strict):
    truck: TruckGeometry = TruckGeometry()
    reaction: ReactionBudget = ReactionBudget()
    fields: FieldSettings = FieldSettings()
    detection: DetectionSettings = DetectionSettings()
    watchdog: WatchdogSettings = WatchdogSettings()
    release: ReleaseSettings = ReleaseSettings()
    speed: SpeedSettings = SpeedSettings()
    sensors: dict[str, SensorCover] = Field(
        default_factory=lambda: {
            "front": SensorCover(sectors=["forward"]),
            "rear_down": SensorCover(sectors=["forward", "reverse"]),
        },
        min_length=1,
    )

    @model_validator(mode="after")
    def _speeds_fit_bands(self) -> SafetyLimits:
        if self.speed.slow_speed_mps > self.speed.max_speed_mps:
            raise ValueError("speed.slow_speed_mps exceeds speed.max_speed_mps")
        if self.speed.max_speed_mps > self.fields.speed_bands_mps[-1]:
            raise ValueError("speed.max_speed_mps is above the last speed band: no field covers it")
        return self
