# Preprocess service of the rear, downward-angled roof sensor (OS0-128, 2048x10): it looks backwards
# (yaw 180 deg) and 35 deg down, covering the ground right behind the counterweight.
# These values equal the simulator's DEFAULT_MOUNTS (services/ingest/sim/simulator.py); a test checks it.
vehicle: fk1
sensor: rear_down
mount:
  xyz_m: [-0.7, 0.0, 2.3]
  rpy_deg: [0.0, 35.0, 180.0]  # roll, pitch (+ = nose down), yaw
input:
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  height: 128
  width: 2048
  reflectivity_scale: 255.0
  normals: forward
max_jump_m: 0.5
rel_jump: 0.1
max_invalid_fraction: 0.01
