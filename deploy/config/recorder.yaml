# Recorder on the demo / vehicle: every stream the table marks as recorded (keys: null), decimated,
# to rotated .rrd files. A live viewer: uncomment grpc (loopback only; `serve` starts a local proxy,
# then `rerun --connect rerun+http://127.0.0.1:9876/proxy`).
vehicle: fk1
keys: null                # or a list of key expressions, e.g. ["fk/fk1/perception/**", "fk/fk1/safety/**"]
ring_depth: 8             # per given key (default keys: the table's depth, 16 for 50 Hz control streams)
sensors: [front, rear_down]
file:
  path: recording.rrd     # then recording.001.rrd, recording.002.rrd, ...
  rotate_mb: 512
  rotate_s: null          # capture time per file, e.g. 600
  min_free_mb: 256        # refuse to start below this; pause (counted) when the disk gets there
  check_period_s: 1.0
  keep_mb: null           # retention, e.g. 20000: the series' oldest files are deleted past this total
                          # (and on a full disk before pausing); null keeps every file
grpc: null
# grpc:
#   mode: serve           # or connect (to a viewer/proxy already listening)
#   url: rerun+http://127.0.0.1:9876/proxy
#   memory_limit: 512MiB
decimation:
  every_nth:              # log every Nth message per stream (1 = all); safety state changes always
    scan: 5
    frame: 5
    segmentation: 2
    sim_truth: 5
    safety_command: 5
    vehicle_state: 5
    sim_pose: 5
    health: 1
  points_every_nth: 4     # of each segmentation's labelled points
  image_columns_every_nth: 1
truck:                    # where the drawn safety fields start (vehicle frame, rear axle origin)
  front_x_m: 2.3
  rear_x_m: -0.6
  wheelbase_m: 1.6
mounts_file: deploy/config/mounts.yaml  # sensor -> vehicle poses of `sensors`, drawn as static transforms
