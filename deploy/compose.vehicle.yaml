# The truck: deploy/graphs/vehicle_3unit.yaml as containers, on top of compose.yaml (same units, routers,
# certificates and access control; tests/deploy/test_deploy_compose.py keeps the merged file equal to the
# graph). What changes: the two OS0-128 stream UDP to the sensor unit (their metadata and site config in
# /etc/forksense), inference runs forksense:gpu on the GPU (TensorRT > CUDA > CPU), safety drives the truck's
# CAN bus (socketcan can0 of the safety unit's host network), and no simulated controller runs.
#   docker-compose -f compose.yaml -f deploy/compose.vehicle.yaml up -d router_sensor ingest_front \
#     ingest_rear_down preprocess_front preprocess_rear_down recorder       # on the sensor unit
#   docker-compose -f compose.yaml -f deploy/compose.vehicle.yaml up -d router_gpu inference     # gpu unit
#   docker-compose -f compose.yaml -f deploy/compose.vehicle.yaml up -d router_safety safety     # safety unit
# Each unit's host holds only its own <unit>.key, <unit>.pem and ca.pem (FORKSENSE_CERTS, docs/deploy.md).
services:
  ingest_front:
    volumes:
      - /etc/forksense:/etc/forksense:ro   # os0_front.json, os0_rear_down.json: the sensors' metadata
    command: ["-m", "services.ingest.service", "--config", "/opt/forksense/deploy/config/ingest_live_front.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  ingest_rear_down:
    volumes:
      - /etc/forksense:/etc/forksense:ro
    command: ["-m", "services.ingest.service", "--config", "/opt/forksense/deploy/config/ingest_live_front.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "sensor=\"rear_down\"",
              "--set", "source.lidar_port=7504", "--set", "source.imu_port=7505",
              "--set", "source.metadata_path=\"/etc/forksense/os0_rear_down.json\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  recorder:
    command: ["-m", "services.recorder.service", "--config", "/opt/forksense/deploy/config/recorder.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "file.keep_mb=20000",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  inference:
    image: forksense:gpu   # deploy/images.sh gpu (deploy/docker/Dockerfile.gpu)
    volumes:
      - trt-cache:/tmp/forksense_trt_cache   # TensorRT engines take minutes to build: keep them
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    command: ["-m", "services.inference.service", "--config", "/opt/forksense/deploy/config/inference.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7448"]

  safety:
    # socketcan can0 is an interface of the host's network namespace: host networking gives the container
    # the bus. A CAN_RAW socket needs no capability (NET_ADMIN only configures the link, which the host does).
    # SYS_NICE + rtprio: the 50 Hz cyclic sender may run at real-time priority (SCHED_FIFO 50, as under
    # systemd); a host that refuses RLIMIT_RTPRIO to containers (some sandboxes) cannot start it.
    cap_add: [SYS_NICE]
    ulimits:
      rtprio: 50
    command: ["-m", "services.safety.service", "--config", "/opt/forksense/deploy/config/safety_gpu.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "can.interface=\"socketcan\"",
              "--set", "can.channel=\"can0\"", "--zenoh-connect", "tcp/127.0.0.1:7449"]

  vehicle_sim:
    profiles: ["sim"]   # the truck's own controller is on can0: never started unless asked for

volumes:
  trt-cache:
