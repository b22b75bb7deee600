# Preprocess service of the rear, downward-angled roof sensor (OS0-128, 2048x10): it looks backwards
# (yaw 180 deg) and 35 deg down, covering the ground right behind the counterweight.
# Its sensor -> vehicle pose is the `rear_down` entry of the mounts file.
vehicle: fk1
sensor: rear_down
mounts_file: deploy/config/mounts.yaml
input:
  channels: [range, reflectivity, x, y, z, nx, ny, nz]
  # normalisation of the shipped model (models/shipped/forksense_xs.card.json); graphs hand the card's
  # input section to this service anyway (forksense up / demo), this copy serves standalone runs
  mean: [10.899425859940452, 0.09315214783836907, 1.3689356176901566, 1.2084183299139108, 1.1101639102019292, 0.053778315542548964, -0.08759765189621564, 0.46802332615082537]
  std: [10.17932230994064, 0.08641453953473639, 9.978942395480262, 10.876471517146982, 2.062255569505589, 0.4833976582203993, 0.5523381967613539, 0.4510755921014323]
  height: 128
  width: 2048
  widths: [512, 1024, 2048]  # every 128-row Ouster mode (the model card's accepted widths)
  reflectivity_scale: 255.0
  normals: forward
  normals_max_jump_m: 0.5      # neighbours further apart in range than this + rel_jump * range: no normal
  normals_rel_jump: 0.1
max_invalid_fraction: 0.01
