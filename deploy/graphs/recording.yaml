# The main job on recorded data: the demo's graph with each sensor's ingest reading a pcap/OSF file at
# its recorded rate (stamps shifted to now, spacing kept), the rest unchanged (preprocess, inference
# with the shipped model, safety on the Zenoh CAN bus, the simulated truck controller, the recorder).
# Point the paths at your files, or let the demo do it:
#   forksense demo --recording front=A.osf,rear_down=B.pcap [--loop] [--mounts M.yaml]
#   forksense up deploy/graphs/recording.yaml [--mounts M.yaml]
# Every recording is opened and checked against the model's rows and widths before anything starts.
name: recording
description: recorded Ouster data through the whole graph on one machine
vehicle: fk1
model: models/shipped/forksense_edge.onnx  # preprocess and inference take their input spec from its card
units:
  - name: local
    router: {listen: ["tcp/127.0.0.1:7447"]}
services:
  - name: ingest_front
    module: services.ingest.service
    config: deploy/config/ingest_recording.yaml
    set: {sensor: front, source.path: recordings/front.osf, publish_truth: false}
    restart: {policy: on-failure}   # a recording that ends (loop: false) is done, not restarted
  - name: ingest_rear_down
    module: services.ingest.service
    config: deploy/config/ingest_recording.yaml
    set: {sensor: rear_down, source.path: recordings/rear_down.osf, publish_truth: false}
    restart: {policy: on-failure}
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
