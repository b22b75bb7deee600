# Safety service, GPU unit: both sensors segmented at 10 Hz (~100 ms inference). A sector is cleared by
# each sensor's Frame (the geometric guard) up to 250 ms old, capture to decision; segmentations up to
# 250 ms old add what the labels say (persons), older ones make every obstacle a possible person. The
# reaction budget covers the whole accepted age: scan age 150 ms + inference 100 ms = 250 ms, T = 0.25 s
# + 20 + 10 + 50 + 200 ms = 0.53 s. Fields at 2 m/s: stop 3.72 m, slowdown 6.72 m (persons +0.8 m long,
# +0.8 m each side).
vehicle: fk1
can:
  interface: zenoh          # socketcan on a truck (channel can0); zenoh for the simulated vehicle
  channel: vcan0
  log_path: null            # the launcher sets DIR/can.log
rate_hz: 50
decision_stale_ms: 60       # the cyclic sender sends FAULT if the decision loop stalls this long
upstream_services: [inference]
publish_vehicle_state: true  # the single producer of vehicle/state (from CAN); the simulator's pose is sim_pose
policy:
  truck: {wheelbase_m: 1.6, width_m: 1.2, front_overhang_m: 1.2, rear_overhang_m: 0.6, max_steering_angle_rad: 1.3}
  reaction:                 # T = 0.53 s; scan_age_ms + inference_ms = the watchdog's stale bound (250 ms)
    scan_age_ms: 150
    inference_ms: 100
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
    speed_bands_mps: [0.5, 1.0, 1.5, 2.0]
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
  watchdog:                 # stale bound max(2 x 100 ms, 250 ms) = 250 ms: 2 periods + one 20 ms cycle + jitter
    perception_period_ms: 100
    stale_periods: 2
    stale_floor_ms: 250
    max_future_ms: 50
    vehicle_timeout_ms: 100
    standstill_speed_mps: 0.05
    semantic_stale_ms: 250
  release: {hold_ms: 500, hysteresis_m: 0.3}
  speed: {max_speed_mps: 2.0, slow_speed_mps: 0.5}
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
