# Safety service, CPU-only unit (the 2-core demo box). Measured there with the shipped model
# (tests/system, bench/latency_report.py): inference 0.6-2.5 s per dual batch, capture-to-command p50
# 2.8 s, p99 4.4 s while the box was shared with other jobs. So: perception period 2 s, data up to
# 2.5 x 2 s = 5 s old is accepted, T = 5 s + 20 + 10 + 50 + 200 ms = 5.28 s, and the speed cap drops to
# 0.3 m/s: stop field (0.3 x 5.28 + 0.3^2 / 2) x 1.1 + 0.35 = 2.15 m, slowdown 2.6 m (person +0.8 m).
# The demo drives, slowly, instead of sitting in a permanent stale-input STOP; a GPU unit at 10 Hz
# uses safety_gpu.yaml (T 0.53 s, 2 m/s).
vehicle: fk1
can:
  interface: zenoh
  channel: vcan0
  log_path: null
rate_hz: 50
decision_stale_ms: 60
upstream_services: [inference]
publish_vehicle_state: true  # the single producer of vehicle/state (from CAN); the simulator's pose is sim_pose
policy:
  truck: {wheelbase_m: 1.6, width_m: 1.2, front_overhang_m: 1.2, rear_overhang_m: 0.6, max_steering_angle_rad: 1.3}
  reaction:                 # T = 5.28 s (scan age + inference = the 5 s accepted age)
    scan_age_ms: 3000
    inference_ms: 2000
    output_cycle_ms: 20
    can_ms: 10
    controller_ms: 50
    brake_buildup_ms: 200
  fields:
    deceleration_mps2: 1.0
    tolerance_factor: 1.1
    length_margin_m: 0.35
    slowdown_time_s: 1.5
    lateral_margin_m: 0.2
    person_lateral_margin_m: 0.8
    person_length_margin_m: 0.8
    speed_bands_mps: [0.15, 0.3]
  detection:
    ground_z_m: 0.0
    obstacle_min_height_m: 0.10
    person_min_height_m: 0.05
    raised_ground_min_height_m: 0.15
    max_height_m: 2.5
    min_confidence: 0.5
    min_points_obstacle: 3
    min_points_person: 2
  watchdog:                 # stale bound max(2.5 x 2000 ms, 250 ms) = 5000 ms
    perception_period_ms: 2000
    stale_periods: 2.5
    stale_floor_ms: 250
    max_future_ms: 50
    vehicle_timeout_ms: 100
    standstill_speed_mps: 0.05
  release: {hold_ms: 1000, hysteresis_m: 0.3}
  speed: {max_speed_mps: 0.3, slow_speed_mps: 0.15}
  sensors:
    front: {sectors: [forward]}
    rear_down: {sectors: [forward, reverse]}
