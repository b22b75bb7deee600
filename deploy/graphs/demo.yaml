# The main job on the embedded default (`forksense demo`): the whole graph on this machine, each box its
# own process, one Zenoh router on loopback. Two simulated OS0-128, the shipped model on the CPU, the
# safety stage on the project's Zenoh CAN bus with the simulated vehicle controller (closed loop: the
# truck's pose goes back into the simulator), and the recorder. `forksense demo` fills in the output
# paths and a free router port; `forksense up deploy/graphs/demo.yaml` runs the same graph until Ctrl-C.
name: demo
description: closed-loop simulation on one CPU-only machine
vehicle: fk1
model: models/shipped/forksense_edge.onnx  # preprocess and inference take their input spec from its card
units:
  - name: local
    router: {listen: ["tcp/127.0.0.1:7447"]}
services:
  - name: ingest_front
    module: services.ingest.service
    config: deploy/config/ingest_front.yaml
    set: {source.period_ms: 400}   # 2.5 Hz per sensor: a 2-core box cannot ray-cast and segment 2 x 10 Hz
    restart: {policy: always}
  - name: ingest_rear_down
    module: services.ingest.service
    config: deploy/config/ingest_rear_down.yaml
    set: {source.period_ms: 400}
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
    nice: 10  # the labels only add restriction: the geometric path (ingest, preprocess, safety) goes first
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
