# A person steps out from behind a rack 6 m ahead of the fork tips at t = 4 s and walks across at 1.4 m/s.
# The truck drives straight along the right-hand lane at 1.5 m/s: at t = 4 s its rear axle is at s = 6 m,
# its fork tips (2.7 m ahead of the rear axle) at s = 8.7 m, so the person starts at s = 14.7 m. The rack
# row (10.8 m long, 1.1 m deep) ends at s = 14.3 m just right of the lane and hides the person until then.
name: person_behind_rack
description: person steps out from behind a rack 6 m ahead at t=4 s, crosses at 1.4 m/s
duration_s: 14
yard:
  seed: 23
  size_m: [90, 60]
  cross_aisles_x_m: [-22, 0, 22]
  persons: 0
  moving_forklifts: 0
route:
  waypoints_m: [[-30, -2], [30, -2]]
  planned_speed_mps: 1.5
actors:
  - kind: rack
    path: [{route_s_m: 8.9, lateral_m: -4.3}]
    yaw_deg: 0
  - kind: person
    path: [{route_s_m: 14.7, lateral_m: -4.3}, {route_s_m: 14.7, lateral_m: 5}]
    speed_mps: 1.4
    start_t_s: 4
