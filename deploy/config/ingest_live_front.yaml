# Ingest of a real Ouster OS0-128 (2048x10) streaming UDP to this unit. The sensor's own configuration
# (udp_dest, mode, PTP) belongs to the vehicle integration: this service never reinitialises it and reads
# its metadata from the file below (saved with `ouster-cli source HOST save` or the sensor's HTTP API).
vehicle: fk1
sensor: front
silent_after_ms: 300  # three scan periods
publish_truth: false
source:
  kind: ouster
  host: 127.0.0.1
  lidar_port: 7502
  imu_port: 7503
  metadata_path: /etc/forksense/os0_front.json
  timeout_ms: 300
