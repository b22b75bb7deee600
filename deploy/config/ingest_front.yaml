# Ingest of the forward-facing sensor from the built-in yard simulator (the demo's default).
# Other sources: see ingest_live_front.yaml (a real OS0 streaming UDP) and ingest_recording.yaml.
vehicle: fk1
sensor: front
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
