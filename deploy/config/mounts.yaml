# The one file of sensor mounting poses: sensor -> vehicle (ISO 8855: origin rear-axle centre, x forward,
# y left, z up). The simulator renders from it, the preprocess service and `forksense preprocess` project
# with it, the recorder draws it (forksense/lidar/mounts.py; tests/deploy/test_deploy_mounts.py checks
# that all of them agree). Per sensor: xyz_m + rpy_deg (roll, pitch (+ = nose down), yaw; R = Rz Ry Rx),
# or a full 4 x 4 `matrix` (row-major) instead.
mounts:
  front:                        # forward-facing, on the roof above the overhead guard
    xyz_m: [1.3, 0.0, 2.3]
    rpy_deg: [0.0, 0.0, 0.0]
  rear_down:                    # looks backwards (yaw 180 deg) and 35 deg down, behind the counterweight
    xyz_m: [-0.7, 0.0, 2.3]
    rpy_deg: [0.0, 35.0, 180.0]
