# Preprocess service of the forward-facing roof sensor (OS0-128, 2048x10).
# mount: sensor -> vehicle (ISO 8855: origin rear-axle centre, x forward, y left, z up).
# These values equal the simulator's DEFAULT_MOUNTS (services/ingest/sim/simulator.py); a test checks it.
vehicle: fk1
sensor: front
mount:
  xyz_m: [1.3, 0.0, 2.3]
  rpy_deg: [0.0, 0.0, 0.0]     # roll, pitch (+ = nose down), yaw
input:                         # must equal the shipped model card's input and deploy/config/inference.yaml
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  height: 128
  width: 2048
  reflectivity_scale: 255.0
  normals: forward
max_jump_m: 0.5                # neighbours further apart in range than this + rel_jump * range share no normal
rel_jump: 0.1
max_invalid_fraction: 0.01     # more NaN/inf pixels than this marks the Frame invalid
