# Default demo (forksense demo): a loop along the main aisle, out on the right-hand lane (y = -2) and back
# on the other (y = +2), at 1.5 m/s planned (the CPU safety profile caps it at 1.0 m/s). Four persons pace
# back and forth across the truck's lane on the first straight, so the truck meets one every few metres:
# each crossing into its person stop field is a scripted intrusion whose capture-to-STOP time the demo's
# summary.json lists under `reactions`. A forklift shuttles up and down the cross aisle at x = 0.
# Schema: forksense/scenario.py.
name: default_demo
description: loop on the main aisle, persons pacing across the lane, a forklift in the middle cross aisle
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
  # pacing from t = 0, 4.5 m either side of the lane, at walking speeds: a crossing every 6-8 s each
  - kind: person
    path: [{route_s_m: 9, lateral_m: -4.5}, {route_s_m: 9, lateral_m: 4.5}]
    speed_mps: 1.4
    loop: true
    vest: true
  - kind: person
    path: [{route_s_m: 16, lateral_m: 4.5}, {route_s_m: 16, lateral_m: -4.5}]
    speed_mps: 1.2
    loop: true
  - kind: person
    path: [{route_s_m: 23, lateral_m: -4.5}, {route_s_m: 23, lateral_m: 4.5}]
    speed_mps: 1.3
    loop: true
    vest: true
  - kind: person
    path: [{route_s_m: 30, lateral_m: 4.5}, {route_s_m: 30, lateral_m: -4.5}]
    speed_mps: 1.1
    loop: true
    pose: carry
  - kind: forklift
    path: [{x_m: 1.75, y_m: 22}, {x_m: 1.75, y_m: -22}]
    speed_mps: 1.5
    loop: true
