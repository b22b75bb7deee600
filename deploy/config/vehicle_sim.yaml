# Simulated truck controller: drives the scenario's route at v = min(v_plan, SafetyCommand cap),
# brakes at 1.0 m/s^2 (loaded), and brakes to a stop by itself after 100 ms without a valid frame.
vehicle: fk1
can: {interface: zenoh, channel: vcan0, log_path: null}
scenario: deploy/scenarios/default.yaml
rate_hz: 50
wheelbase_m: 1.6
accel_mps2: 0.5
decel_mps2: 1.0
max_steer_rad: 1.0
