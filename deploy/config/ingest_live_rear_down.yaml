# Ingest of the rear, downward-looking OS0-128 streaming UDP to this unit (any 128-row mode). The sensor's own configuration
# (udp_dest, mode, PTP) belongs to the vehicle integration: this service never reinitialises it and reads
# its metadata from the file below (saved with `ouster-cli source HOST save` or the sensor's HTTP API).
vehicle: fk1
sensor: rear_down
silent_after_ms: 300  # three scan periods
publish_truth: false
source:
  kind: ouster
  host: 127.0.0.1
  lidar_port: 7504
  imu_port: 7505
  metadata_path: /etc/forksense/os0_rear_down.json
  timeout_ms: 300
