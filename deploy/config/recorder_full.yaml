# Recorder at full rate (every message, every point): ~4.4 MiB and ~1.4 ms per sensor frame; for short
# debugging sessions only. Files rotate every 256 MB.
vehicle: fk1
sensors: [front, rear_down]
file:
  path: recording.rrd
  rotate_mb: 256
decimation:
  every_nth: {scan: 1, frame: 1, segmentation: 1, sim_truth: 1, safety_command: 1, vehicle_state: 1, sim_pose: 1, health: 1}
  points_every_nth: 1
