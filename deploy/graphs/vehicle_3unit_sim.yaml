# The three-unit layout of vehicle_3unit.yaml in closed-loop simulation: the yard simulator instead of the
# live sensors, and the simulated truck controller on the safety unit's CAN bus (the project's CAN over
# Zenoh, keys fk/fk1/can/**, which the routers let only the safety unit publish), and the recorder on the
# sensor unit. Runs on one machine; needs the certificates (deploy/certs/make_certs.sh). The CPU profiles,
# so that it also runs without a GPU: 2.5 Hz per sensor, as in the demo, the rate the CPU safety config's
# 800 ms Frame bound is set for (11 processes of the three units there: each scan is ray-cast,
# preprocessed and segmented on the CPU). compose.yaml runs this graph.
name: vehicle_3unit_sim
description: three compute units in simulation (yard simulator, simulated truck), mTLS, access control
vehicle: fk1
model: models/shipped/forksense_edge.onnx  # preprocess and inference take their input spec from its card
units:
  - name: sensor
    router:
      config: deploy/zenoh/router_sensor.json5
      listen: ["tcp/127.0.0.1:7447", "tls/localhost:7457"]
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
  - {name: ingest_front, module: services.ingest.service, config: deploy/config/ingest_front.yaml,
     set: {zenoh.mode: client, source.period_ms: 400}, unit: sensor}
  - {name: ingest_rear_down, module: services.ingest.service, config: deploy/config/ingest_rear_down.yaml,
     set: {zenoh.mode: client, source.period_ms: 400}, unit: sensor}
  - {name: preprocess_front, module: services.preprocess.service, config: deploy/config/preprocess_front.yaml,
     set: {zenoh.mode: client}, unit: sensor}
  - {name: preprocess_rear_down, module: services.preprocess.service,
     config: deploy/config/preprocess_rear_down.yaml, set: {zenoh.mode: client}, unit: sensor}
  # nice 10: with every unit on one CPU host the labels (which only add restriction) yield to the
  # geometric path (ingest, preprocess, safety); compose.yaml gives it nice 10's CPU weight
  - {name: inference, module: services.inference.service, config: deploy/config/inference_cpu.yaml,
     set: {zenoh.mode: client}, unit: gpu, nice: 10}
  - {name: safety, module: services.safety.service, config: deploy/config/safety_cpu.yaml,
     set: {zenoh.mode: client}, unit: safety}
  - {name: vehicle_sim, module: services.vehicle.service, config: deploy/config/vehicle_sim.yaml,
     set: {zenoh.mode: client}, unit: safety}
  - {name: recorder, module: services.recorder.service, config: deploy/config/recorder.yaml,
     set: {zenoh.mode: client, file.keep_mb: 2000}, unit: sensor}  # a 2 GB ring of .rrd files
