# Default demo (forksense demo): a loop along the main aisle, out on the right-hand lane (y = -2) and back
# on the other (y = +2), at 1.5 m/s. A person crosses the main aisle ahead of the truck at t = 10 s and a
# forklift shuttles up and down the cross aisle at x = 0, crossing the truck's path now and then.
# Schema: forksense/scenario.py.
name: default_demo
description: loop on the main aisle, a person crossing at t=10 s, a forklift in the middle cross aisle
duration_s: 60
yard:
  seed: 11
  size_m: [90, 60]
  cross_aisles_x_m: [-22, 0, 22]
  moving_forklifts: 0  # the scripted one below only
  persons: 4
route:
  waypoints_m: [[-32, -2], [32, -2], [35, 0], [32, 2], [-32, 2], [-35, 0]]
  planned_speed_mps: 1.5
  loop: true
actors:
  # t = 10 s: the truck is at s = 15 m; the person starts 9 m ahead, 6 m to the right, and walks across.
  - kind: person
    path: [{route_s_m: 24, lateral_m: -6}, {route_s_m: 24, lateral_m: 6}]
    speed_mps: 1.4
    start_t_s: 10
    vest: true
  - kind: forklift
    path: [{x_m: 1.75, y_m: 22}, {x_m: 1.75, y_m: -22}]
    speed_mps: 1.5
    loop: true
