# Preprocess service of the rear, downward-angled roof sensor (OS0-128, 2048x10): it looks backwards
# (yaw 180 deg) and 35 deg down, covering the ground right behind the counterweight.
# Its sensor -> vehicle pose is the `rear_down` entry of the mounts file.
vehicle: fk1
sensor: rear_down
mounts_file: deploy/config/mounts.yaml
input:
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  # normalisation of the shipped model (models/shipped/forksense_edge.card.json); graphs hand the card's
  # input section to this service anyway (forksense up / demo), this copy serves standalone runs
  mean: [8.53307176426019, 0.04515182835422998, 0.03707374584353725, 0.7697857834013819, 1.2836236902290148, -0.007396325166743938, 0.02124703308449701, 0.4491531744207671]
  std: [8.159972856968755, 0.04126604570394706, 7.966051820994662, 8.538251424413911, 2.1230438469088404, 0.4570317223533246, 0.5627596696993143, 0.4715637211454703]
  height: 128
  width: 2048
  widths: [512, 1024, 2048]  # every 128-row Ouster mode (the model card's accepted widths)
  reflectivity_scale: 255.0
  normals: forward
  normals_max_jump_m: 0.5      # neighbours further apart in range than this + rel_jump * range: no normal
  normals_rel_jump: 0.1
max_invalid_fraction: 0.01
