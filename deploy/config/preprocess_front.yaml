# Preprocess service of the forward-facing roof sensor (OS0-128, 2048x10).
# Its sensor -> vehicle pose is the `front` entry of the mounts file (the simulator's, the recorder's).
vehicle: fk1
sensor: front
mounts_file: deploy/config/mounts.yaml   # relative to the repository root
input:                         # must equal the shipped model card's input and deploy/config/inference.yaml
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  height: 128
  width: 2048
  reflectivity_scale: 255.0
  normals: forward
  normals_max_jump_m: 0.5      # neighbours further apart in range than this + rel_jump * range: no normal
  normals_rel_jump: 0.1
max_invalid_fraction: 0.01     # more NaN/inf pixels than this marks the Frame invalid
