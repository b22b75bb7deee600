# Safety service, CPU-only unit: perception at ~2 Hz (500 ms period, ~750 ms inference latency).
# Data up to 1.25 s old is accepted, so T = 1.25 s + 20 + 10 + 50 + 200 ms = 1.53 s; with a lower speed
# cap the fields stay short enough to drive: at 0.6 m/s stop 1.56 m, slowdown 2.46 m. The demo drives
# slowly instead of sitting in a permanent stale-input STOP.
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
  reaction:                 # T = 1.53 s
    scan_age_ms: 500
    inference_ms: 750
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
    speed_bands_mps: [0.3, 0.45, 0.6]
  detection:
    ground_z_m: 0.0
    obstacle_min_height_m: 0.10
    person_min_height_m: 0.05
    raised_ground_min_height_m: 0.15
    max_height_m: 2.5
    min_confidence: 0.5
    min_points_obstacle: 3
    min_points_person: 2
  watchdog:                 # stale bound max(2.5 x 500 ms, 250 ms) = 1250 ms
    perception_period_ms: 500
    stale_periods: 2.5
    stale_floor_ms: 250
    max_future_ms: 50
    vehicle_timeout_ms: 100
    standstill_speed_mps: 0.05
  release: {hold_ms: 1000, hysteresis_m: 0.3}
  speed: {max_speed_mps: 0.6, slow_speed_mps: 0.3}
  sensors:
    front: {sectors: [forward]}
    rear_down: {sectors: [forward, reverse]}
