# Ingest of the downward-angled sensor from the built-in yard simulator (the demo's default).
vehicle: fk1
sensor: rear_down
silent_after_ms: 500
publish_truth: true
source:
  kind: sim
  seed: 0
  scenario_path: null
  columns: 2048
  rows: 128
  backend: embree
  period_ms: 100
