# The vehicle layout: three compute units, each with its own Zenoh router (deploy/zenoh/router_<unit>.json5).
#   sensor: ingest + preprocess of both OS0-128 (raw scans never leave this unit) and the recorder
#           (it records the scans, so it sits where they are: 2 x 4 MB at 10 Hz stay off the unit links)
#   gpu:    inference of both sensors in one batch
#   safety: the safety stage and the truck's CAN bus (socketcan can0)
# Routers link to each other over mutual TLS (tls/localhost:*, certificates from deploy/certs/make_certs.sh)
# and enforce access control; services are Zenoh clients of their own unit's router over loopback TCP, so
# every message between units crosses a router. One-machine test: all endpoints are loopback with distinct
# ports; on the vehicle run `forksense up deploy/graphs/vehicle_3unit.yaml --unit <name>` on each unit (the
# TLS endpoints then name the units' addresses). Endpoints here equal those of the routers' JSON5 files.
name: vehicle_3unit
description: three compute units (sensor, gpu, safety), mTLS between routers, access control
vehicle: fk1
model: models/shipped/forksense_edge.onnx  # preprocess and inference take their input spec from its card
units:
  - name: sensor
    router:
      config: deploy/zenoh/router_sensor.json5
      listen: ["tcp/127.0.0.1:7447", "tls/localhost:7457"]
      connect: []
    service_connect: ["tcp/127.0.0.1:7447"]
  - name: gpu
    router:
      config: deploy/zenoh/router_gpu.json5
      listen: ["tcp/127.0.0.1:7448", "tls/localhost:7458"]
      connect: ["tls/localhost:7457"]
    service_connect: ["tcp/127.0.0.1:7448"]
  - name: safety
    router:
      config: deploy/zenoh/router_safety.json5
      listen: ["tcp/127.0.0.1:7449", "tls/localhost:7459"]
      connect: ["tls/localhost:7457", "tls/localhost:7458"]
    service_connect: ["tcp/127.0.0.1:7449"]
services:
  - name: ingest_front
    module: services.ingest.service
    config: deploy/config/ingest_live_front.yaml
    set: {zenoh.mode: client}
    unit: sensor
  - name: ingest_rear_down
    module: services.ingest.service
    config: deploy/config/ingest_live_front.yaml
    set:
      zenoh.mode: client
      sensor: rear_down
      source.lidar_port: 7504
      source.imu_port: 7505
      source.metadata_path: /etc/forksense/os0_rear_down.json
    unit: sensor
  - name: preprocess_front
    module: services.preprocess.service
    config: deploy/config/preprocess_front.yaml
    set: {zenoh.mode: client}
    unit: sensor
  - name: preprocess_rear_down
    module: services.preprocess.service
    config: deploy/config/preprocess_rear_down.yaml
    set: {zenoh.mode: client}
    unit: sensor
  - name: recorder
    module: services.recorder.service
    config: deploy/config/recorder.yaml
    set: {zenoh.mode: client, file.keep_mb: 20000}  # a 20 GB ring of .rrd files: the oldest go first
    unit: sensor
  - name: inference
    module: services.inference.service
    config: deploy/config/inference.yaml
    set: {zenoh.mode: client}
    unit: gpu
    restart: {policy: always}
  - name: safety
    module: services.safety.service
    config: deploy/config/safety_gpu.yaml
    set: {zenoh.mode: client, can.interface: socketcan, can.channel: can0}
    unit: safety
    restart: {policy: always, backoff_initial_ms: 200}
