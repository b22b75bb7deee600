# The forksense label map: raw ids ARE the class ids of forksense/contracts/classes.py (identity
# learning map), so datasets written by forksense (simulator, recordings) are SemanticKITTI-format
# folders that need no translation. tests/common/test_kitti.py checks it against the class table.
labels:
  0: unlabeled
  1: car
  2: forklift
  3: person
  4: object
  5: driveable_ground
  6: other_ground
  7: lane_marking
  8: vegetation
  9: building
color_map: # bgr
  0: [0, 0, 0]
  1: [245, 150, 100]
  2: [0, 165, 255]
  3: [30, 30, 255]
  4: [255, 40, 200]
  5: [128, 128, 128]
  6: [75, 0, 75]
  7: [90, 255, 255]
  8: [0, 175, 0]
  9: [255, 200, 0]
learning_map:
  0: 0
  1: 1
  2: 2
  3: 3
  4: 4
  5: 5
  6: 6
  7: 7
  8: 8
  9: 9
learning_map_inv:
  0: 0
  1: 1
  2: 2
  3: 3
  4: 4
  5: 5
  6: 6
  7: 7
  8: 8
  9: 9
learning_ignore:
  0: true
  1: false
  2: false
  3: false
  4: false
  5: false
  6: false
  7: false
  8: false
  9: false
split: # set per dataset by write_dataset_yaml
  train: []
  valid: []
  test: []
