# Preprocess service of the rear, downward-angled roof sensor (OS0-128, 2048x10): it looks backwards
# (yaw 180 deg) and 35 deg down, covering the ground right behind the counterweight.
# Its sensor -> vehicle pose is the `rear_down` entry of the mounts file.
vehicle: fk1
sensor: rear_down
mounts_file: deploy/config/mounts.yaml
input:
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  height: 128
  width: 2048
  reflectivity_scale: 255.0
  normals: forward
  normals_max_jump_m: 0.5      # neighbours further apart in range than this + rel_jump * range: no normal
  normals_rel_jump: 0.1
max_invalid_fraction: 0.01
