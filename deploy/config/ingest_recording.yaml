# Ingest of a recorded pcap/OSF as if live: paced by its own stamps (rate 1 = real time), restamped to
# the wall clock so the safety stage's staleness checks see live data, looped.
vehicle: fk1
sensor: front
silent_after_ms: 500
publish_truth: true
source:
  kind: recording
  path: recordings/front.osf
  metadata_path: null
  sensor_index: 0
  rate: 1.0
  loop: true
  restamp: true
