# The truck's own body as the sensors see it: axis-aligned boxes in the vehicle frame (ISO 8855: origin
# rear-axle centre, x forward, y left, z up; metres). The simulator renders these parts (their returns are
# labelled forklift with instance 65535, forksense.lidar.self_mask.EGO_INSTANCE) and the same boxes are the
# self mask: a point inside a box grown by margin_m is the truck itself, not an obstacle
# (forksense/lidar/self_mask.py: load_self_mask, SelfMask.inside; per-sensor pixel masks come from
# `forksense sim self-mask`). Each part: [x0, x1, y0, y1, z0, z1] and a material of the simulator's
# calibration table. Change it with the truck, then regenerate the pixel masks.
margin_m: 0.05
parts:
  chassis:          {box: [-0.80, 1.10, -0.55, 0.55, 0.15, 1.05], material: painted_steel}
  counterweight:    {box: [-0.80, -0.35, -0.56, 0.56, 0.20, 1.20], material: painted_steel}
  guard_roof:       {box: [-0.70, 0.90, -0.50, 0.50, 2.04, 2.10], material: steel}
  guard_post_rl:    {box: [-0.72, -0.66, 0.44, 0.50, 1.05, 2.04], material: steel}
  guard_post_rr:    {box: [-0.72, -0.66, -0.50, -0.44, 1.05, 2.04], material: steel}
  guard_post_fl:    {box: [0.84, 0.90, 0.44, 0.50, 1.05, 2.04], material: steel}
  guard_post_fr:    {box: [0.84, 0.90, -0.50, -0.44, 1.05, 2.04], material: steel}
  mast:             {box: [1.12, 1.28, -0.42, 0.42, 0.10, 2.20], material: steel}
  carriage:         {box: [1.28, 1.34, -0.50, 0.50, 0.05, 0.60], material: steel}
  fork_left:        {box: [1.34, 2.50, 0.25, 0.37, 0.05, 0.10], material: steel}
  fork_right:       {box: [1.34, 2.50, -0.37, -0.25, 0.05, 0.10], material: steel}
  front_wheels:     {box: [0.30, 0.90, -0.62, 0.62, 0.00, 0.60], material: tyre}
  rear_wheels:      {box: [-0.55, -0.05, -0.56, 0.56, 0.00, 0.50], material: tyre}
