# The main job on live sensors: two Ouster OS0-128 (any 128-row mode: 512/1024/2048 x 10/20 Hz)
# streaming UDP to this machine, preprocess, inference with the shipped model, the safety stage on the
# Zenoh CAN bus and the recorder. Set each sensor's metadata file (saved from the sensor) and ports in
# deploy/config/ingest_live_*.yaml, the mounts with --mounts (forksense calibrate writes them):
#   forksense up deploy/graphs/live.yaml --mounts my_mounts.yaml --logs out/live/logs
# On a real truck the vehicle controller takes the safety commands from the CAN bus; vehicle_sim below
# stands in for it on a bench (remove it on a truck).
name: live
description: two live Ouster sensors through the whole graph on one machine
vehicle: fk1
model: models/shipped/forksense_edge.onnx
units:
  - name: local
    router: {listen: ["tcp/127.0.0.1:7447"]}
services:
  - name: ingest_front
    module: services.ingest.service
    config: deploy/config/ingest_live_front.yaml
    restart: {policy: always}
  - name: ingest_rear_down
    module: services.ingest.service
    config: deploy/config/ingest_live_rear_down.yaml
    restart: {policy: always}
  - name: preprocess_front
    module: services.preprocess.service
    config: deploy/config/preprocess_front.yaml
    restart: {policy: always}
  - name: preprocess_rear_down
    module: services.preprocess.service
    config: deploy/config/preprocess_rear_down.yaml
    restart: {policy: always}
  - name: inference
    module: services.inference.service
    config: deploy/config/inference_cpu.yaml
    restart: {policy: always}
  - name: safety
    module: services.safety.service
    config: deploy/config/safety_cpu.yaml
    restart: {policy: always, backoff_initial_ms: 200}
  - name: vehicle_sim
    module: services.vehicle.service
    config: deploy/config/vehicle_sim.yaml
    restart: {policy: always}
  - name: recorder
    module: services.recorder.service
    config: deploy/config/recorder.yaml
    restart: {policy: on-failure}
