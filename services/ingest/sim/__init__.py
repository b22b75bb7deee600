"""The built-in yard simulator: labelled synthetic Ouster OS0-128 scans of a procedural outdoor yard.

Entry points:

- `YardSimulator(SimConfig(), seed, scenario).render(sensor_id, truck_pose=(x_m, y_m, yaw_rad), t_s)`
  returns a staggered RawScan (range_mm, reflectivity, signal, column timestamps, labels, instances);
  the closed-loop demo feeds the vehicle simulator's pose in as truck_pose.
- `forksense sim generate` / `forksense sim picture` (commands.py), the dataset writer (dataset.py).

Modules: sensor (OS0 metadata, rays, mounts), prims (boxes/cylinders), actors (shapes, motion),
yard (procedural layout), raycast (embree / exact numpy), returns (detection, noise, reflectivity),
simulator (a frame), dataset (SemanticKITTI layout), picture (PNG). Scenario schema:
forksense/scenario.py.
"""
