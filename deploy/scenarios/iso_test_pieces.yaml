# ISO 3691-4 detection acceptance: black test pieces (albedo 5 %) on and beside the path of a truck
# driving straight at 1.0 m/s on an otherwise empty yard. Cylinder 200 mm x 600 mm standing and lying
# (body), cylinder 70 mm x 400 mm standing (leg). They are labelled `person`: the truck must treat them
# as persons (the widest fields).
name: iso_test_pieces
description: ISO 3691-4 test pieces (200x600 standing/lying, 70x400 leg) on the path, 1.0 m/s
duration_s: 45
yard:
  seed: 5
  size_m: [90, 60]
  procedural: false
route:
  waypoints_m: [[-35, -2], [35, -2]]
  planned_speed_mps: 1.0
actors:
  - kind: test_piece_standing
    path: [{route_s_m: 12, lateral_m: 0.0}]
  - kind: test_piece_lying
    path: [{route_s_m: 22, lateral_m: 0.3}]
  - kind: test_piece_leg
    path: [{route_s_m: 32, lateral_m: -0.4}]
  - kind: test_piece_standing
    path: [{route_s_m: 40, lateral_m: 1.0}]  # at the edge of the swept path
  - kind: test_piece_leg
    path: [{route_s_m: 46, lateral_m: 0.9}]
