# SemanticKITTI raw label ids (the format SemanticKITTI and SemanticTHAB use) mapped to the forksense
# classes of forksense/contracts/classes.py (docs/design.md, Classes). `labels` and `color_map` (BGR) are the
# standard semantic-kitti.yaml ones; `learning_map` is ours: raw id -> forksense class id.
#
# Choices, following the paper's class definitions (seed paper, "Class Definitions" table):
# - car = "vehicle designed for road traffic": car, bus, truck, other-vehicle, motorcycle, on-rails
#   (and their moving-* variants) all -> car. Trucks are NOT mapped to forklift: SemanticKITTI has no
#   forklifts, and teaching road trucks as forklifts would corrupt the forklift class that the yard data
#   (SemanticTHAB, simulator) defines; both are obstacles to the safety stage anyway.
# - bicyclist / motorcyclist (moving or not) -> person: a rider is a person and gets the widest fields.
# - bicycle (parked, movable) and other-object -> object ("movable object or temporary obstacle").
# - road, parking -> driveable_ground; sidewalk, other-ground -> other_ground (not for the truck).
# - lane-marking (raw 60; SemanticKITTI's own learning map folds it into road) -> lane_marking.
# - terrain (grass, soil) -> vegetation: the paper's vegetation "includes grass".
# - building, fence, other-structure, pole, traffic-sign -> building ("static man-made structure").
# - unlabeled, outlier -> unlabeled (ignored).
labels:
  0: unlabeled
  1: outlier
  10: car
  11: bicycle
  13: bus
  15: motorcycle
  16: on-rails
  18: truck
  20: other-vehicle
  30: person
  31: bicyclist
  32: motorcyclist
  40: road
  44: parking
  48: sidewalk
  49: other-ground
  50: building
  51: fence
  52: other-structure
  60: lane-marking
  70: vegetation
  71: trunk
  72: terrain
  80: pole
  81: traffic-sign
  99: other-object
  252: moving-car
  253: moving-bicyclist
  254: moving-person
  255: moving-motorcyclist
  256: moving-on-rails
  257: moving-bus
  258: moving-truck
  259: moving-other-vehicle
color_map: # bgr
  0: [0, 0, 0]
  1: [0, 0, 255]
  10: [245, 150, 100]
  11: [245, 230, 100]
  13: [250, 80, 100]
  15: [150, 60, 30]
  16: [255, 0, 0]
  18: [180, 30, 80]
  20: [255, 0, 0]
  30: [30, 30, 255]
  31: [200, 40, 255]
  32: [90, 30, 150]
  40: [255, 0, 255]
  44: [255, 150, 255]
  48: [75, 0, 75]
  49: [75, 0, 175]
  50: [0, 200, 255]
  51: [50, 120, 255]
  52: [0, 150, 255]
  60: [170, 255, 150]
  70: [0, 175, 0]
  71: [0, 60, 135]
  72: [80, 240, 150]
  80: [150, 240, 255]
  81: [0, 0, 255]
  99: [255, 255, 50]
  252: [245, 150, 100]
  253: [200, 40, 255]
  254: [30, 30, 255]
  255: [90, 30, 150]
  256: [255, 0, 0]
  257: [250, 80, 100]
  258: [180, 30, 80]
  259: [255, 0, 0]
learning_map:
  0: 0
  1: 0
  10: 1
  11: 4
  13: 1
  15: 1
  16: 1
  18: 1
  20: 1
  30: 3
  31: 3
  32: 3
  40: 5
  44: 5
  48: 6
  49: 6
  50: 9
  51: 9
  52: 9
  60: 7
  70: 8
  71: 8
  72: 8
  80: 9
  81: 9
  99: 4
  252: 1
  253: 3
  254: 3
  255: 3
  256: 1
  257: 1
  258: 1
  259: 1
learning_map_inv: # forksense class id -> representative raw id
  0: 0
  1: 10
  2: 10 # SemanticKITTI has no forklift; written back as car
  3: 30
  4: 99
  5: 40
  6: 49
  7: 60
  8: 70
  9: 50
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
split: # sequence numbers (the standard SemanticKITTI split)
  train: [0, 1, 2, 3, 4, 5, 6, 7, 9, 10]
  valid: [8]
  test: [11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21]
