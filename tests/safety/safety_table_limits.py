"""The limits the expected-outcomes table was computed for, written out in full (not the defaults)."""

from services.safety.config import (
    DetectionSettings,
    FieldSettings,
    ReactionBudget,
    ReleaseSettings,
    SafetyLimits,
    SensorCover,
    SpeedSettings,
    TruckGeometry,
    WatchdogSettings,
)

TABLE_LIMITS = SafetyLimits(
    truck=TruckGeometry(
        wheelbase_m=1.6,
        width_m=1.2,
        front_overhang_m=1.2,
        rear_overhang_m=0.6,
        max_steering_rate_radps=0.0,  # the table's fields follow the reported angle only
    ),
    reaction=ReactionBudget(
        scan_age_ms=150,  # scan age + inference = the 250 ms stale bound; T = 0.48 s as the table's
        inference_ms=100,
        output_cycle_ms=20,
        can_ms=10,
        controller_ms=50,
        brake_buildup_ms=150,
    ),
    fields=FieldSettings(
        deceleration_mps2=1.0,
        tolerance_factor=1.1,
        length_margin_m=0.35,
        slowdown_time_s=1.5,
        lateral_margin_m=0.2,
        person_lateral_margin_m=0.8,
        person_length_margin_m=0.8,
        speed_bands_mps=[0.5, 1.0, 1.5, 2.0],
    ),
    detection=DetectionSettings(
        ground_z_m=0.0,
        obstacle_min_height_m=0.10,
        person_min_height_m=0.05,
        raised_ground_min_height_m=0.15,
        max_height_m=2.5,
        min_confidence=0.5,
        min_points_obstacle=1,
        min_points_person=1,
    ),
    watchdog=WatchdogSettings(
        perception_period_ms=100,
        stale_periods=2,
        stale_floor_ms=250,
        max_future_ms=50,
        vehicle_timeout_ms=100,
    ),
    release=ReleaseSettings(hold_ms=500, hysteresis_m=0.3),
    speed=SpeedSettings(max_speed_mps=2.0, slow_speed_mps=0.5),
    sensors={
        "front": SensorCover(sectors=["forward"]),
        "rear_down": SensorCover(sectors=["forward", "reverse"]),
    },
)
WHEELBASE_M = 1.6
FRONT_FACE_X_M = 2.8  # wheelbase + front overhang
BACK_FACE_X_M = -0.6
