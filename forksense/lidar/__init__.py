"""LiDAR algorithms and readers: geometry, destagger, normals, preprocessing, mounts, Ouster/KITTI I/O."""
