# Safety service, CPU-only unit (the 2-core demo box). Inference there takes 0.6-2.5 s per dual batch,
# so the labels are always older than the 300 ms semantic bound: every obstacle the geometric guard
# finds counts as a possible person (SEMANTICS_STALE in every frame), and the labels cannot slow the
# decisions. A sector is cleared by each sensor's Frame (preprocess + guard) up to 800 ms old: the demo's
# simulated sensors run at 2.5 Hz (400 ms period; deploy/graphs/demo.yaml), so scan age 500 ms +
# processing 300 ms = the 800 ms stale bound, T = 0.8 s + 20 + 10 + 50 + 200 ms = 1.08 s. Fields at
# 1.0 m/s: stop (1.0 x 1.08 + 1.0^2 / 2) x 1.1 + 0.35 = 2.09 m, slowdown 3.59 m, persons +0.8 m long
# and +0.8 m each side.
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
  reaction:                 # T = 1.08 s (scan age + processing = the 800 ms accepted age of a Frame)
    scan_age_ms: 500
    inference_ms: 300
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
    speed_bands_mps: [0.5, 1.0]
  detection:
    ground_z_m: 0.0
    obstacle_min_height_m: 0.10
    person_min_height_m: 0.05
    raised_ground_min_height_m: 0.15
    max_height_m: 2.5
    min_confidence: 0.5
    min_points_obstacle: 3
    min_points_person: 2
    min_segmentation_points: 1000  # a blinded sensor's segmentation is empty, not clear
  watchdog:                 # stale bound max(2 x 400 ms, 800 ms) = 800 ms (Frames at 2.5 Hz)
    perception_period_ms: 400
    stale_periods: 2
    stale_floor_ms: 800
    max_future_ms: 50
    vehicle_timeout_ms: 100
    standstill_speed_mps: 0.05
    semantic_stale_ms: 300
  release: {hold_ms: 1000, hysteresis_m: 0.3}
  speed: {max_speed_mps: 1.0, slow_speed_mps: 0.5}
  guard:                    # services/safety/guard.py: ground per scan, obstacles by height above it
    sectors: 360
    bin_m: 0.25
    range_m: 15.0
    obstacle_height_m: 0.2
    ground_tolerance_m: 0.08
    max_slope: 0.15           # pitch + ramps: 15 % per metre
    missing_run_m: 1.0
    blind_groups: 8
    min_seen_fraction: 0.5
  sensors:
    front:
      sectors: [forward]
      guard:
        origin_xy_m: [1.3, 0.0]           # deploy/config/mounts.yaml (tests/deploy check they agree)
        # the truck as the sensor sees it (deploy/config/self_mask.yaml: body, guard, mast, forks), grown
        self_mask: [[-0.9, 1.3, -0.7, 0.7, -0.1, 2.3], [1.1, 1.55, -0.55, 0.55, -0.1, 2.3], [1.35, 2.8, -0.55, 0.55, -0.1, 0.25]]
        ground_range_m: [3.0, 8.0]        # roof sensor, 2.3 m up, -45 deg lowest beam: ground from 2.3 m
        ground_azimuth_deg: [-70.0, 70.0]
    rear_down:
      # sees behind the truck; the body hides the ground ahead of the front face from it
      sectors: [reverse]
      guard:
        origin_xy_m: [-0.7, 0.0]
        self_mask: [[-0.9, 1.3, -0.7, 0.7, -0.1, 2.3], [1.1, 1.55, -0.55, 0.55, -0.1, 2.3], [1.35, 2.8, -0.55, 0.55, -0.1, 0.25]]
        ground_range_m: [1.5, 8.0]
        ground_azimuth_deg: [120.0, 240.0]
