# The three-unit vehicle layout of deploy/graphs/vehicle_3unit.yaml as containers on one host (the same
# processes, configs and command lines as `forksense up`; tests/deploy/test_deploy_compose.py keeps the two
# equal). One Zenoh router per unit (eclipse/zenoh, config deploy/zenoh/router_<unit>.json5: mutual TLS
# between routers, access control), each service its own container, a client of its unit's router.
# Every container uses the host network: all shipped endpoints are loopback (tcp/127.0.0.1, tls/localhost),
# the LiDARs stream UDP to the host and the truck's CAN bus (socketcan can0) is a host network interface.
# ipc: host lets Zenoh's shared memory carry the 4-8 MB scans between the containers of a unit.
#
# Before `docker compose up`: deploy/certs/make_certs.sh (certificates into deploy/certs/generated/, each
# router mounts only its own key), the sensors' metadata in /etc/forksense/ (os0_front.json,
# os0_rear_down.json), can0 up on the host (ip link set can0 up type can bitrate 500000). On the vehicle each
# unit starts only its own services, e.g. `docker compose up -d router_gpu inference` on the GPU unit:
#   sensor: router_sensor ingest_front ingest_rear_down preprocess_front preprocess_rear_down recorder
#   gpu:    router_gpu inference
#   safety: router_safety safety
name: forksense

x-router: &router
  image: eclipse/zenoh:1.10.2    # the zenoh version of pyproject.toml; its entrypoint runs /zenohd "$@"
  init: true
  network_mode: host
  ipc: host
  restart: unless-stopped
  working_dir: /opt/forksense   # the configs' certificate paths are relative to it

x-service: &service
  image: forksense:cpu
  build: {context: ., dockerfile: deploy/docker/Dockerfile}
  network_mode: host
  ipc: host
  restart: on-failure
  stop_grace_period: 10s        # SIGTERM: the runtime closes its Zenoh session cleanly
  volumes:
    - /etc/forksense:/etc/forksense:ro

services:
  router_sensor:
    <<: *router
    command: ["-c", "/opt/forksense/deploy/zenoh/router_sensor.json5"]
    volumes:
      - ./deploy/zenoh:/opt/forksense/deploy/zenoh:ro
      - ./deploy/certs/generated/ca.pem:/opt/forksense/deploy/certs/generated/ca.pem:ro
      - ./deploy/certs/generated/sensor.pem:/opt/forksense/deploy/certs/generated/sensor.pem:ro
      - ./deploy/certs/generated/sensor.key:/opt/forksense/deploy/certs/generated/sensor.key:ro

  router_gpu:
    <<: *router
    command: ["-c", "/opt/forksense/deploy/zenoh/router_gpu.json5"]
    volumes:
      - ./deploy/zenoh:/opt/forksense/deploy/zenoh:ro
      - ./deploy/certs/generated/ca.pem:/opt/forksense/deploy/certs/generated/ca.pem:ro
      - ./deploy/certs/generated/gpu.pem:/opt/forksense/deploy/certs/generated/gpu.pem:ro
      - ./deploy/certs/generated/gpu.key:/opt/forksense/deploy/certs/generated/gpu.key:ro

  router_safety:
    <<: *router
    command: ["-c", "/opt/forksense/deploy/zenoh/router_safety.json5"]
    volumes:
      - ./deploy/zenoh:/opt/forksense/deploy/zenoh:ro
      - ./deploy/certs/generated/ca.pem:/opt/forksense/deploy/certs/generated/ca.pem:ro
      - ./deploy/certs/generated/safety.pem:/opt/forksense/deploy/certs/generated/safety.pem:ro
      - ./deploy/certs/generated/safety.key:/opt/forksense/deploy/certs/generated/safety.key:ro

  # --- sensor unit ---------------------------------------------------------------------------------------
  ingest_front:
    <<: *service
    depends_on: [router_sensor]
    command: ["-m", "services.ingest.service", "--config", "/opt/forksense/deploy/config/ingest_live_front.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  ingest_rear_down:
    <<: *service
    depends_on: [router_sensor]
    command: ["-m", "services.ingest.service", "--config", "/opt/forksense/deploy/config/ingest_live_front.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "sensor=\"rear_down\"",
              "--set", "source.lidar_port=7504", "--set", "source.imu_port=7505",
              "--set", "source.metadata_path=\"/etc/forksense/os0_rear_down.json\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  preprocess_front:
    <<: *service
    depends_on: [router_sensor]
    command: ["-m", "services.preprocess.service", "--config", "/opt/forksense/deploy/config/preprocess_front.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  preprocess_rear_down:
    <<: *service
    depends_on: [router_sensor]
    command: ["-m", "services.preprocess.service",
              "--config", "/opt/forksense/deploy/config/preprocess_rear_down.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  recorder:
    <<: *service
    depends_on: [router_sensor]
    working_dir: /var/lib/forksense   # recording.rrd, recording.001.rrd, ... land in the volume
    cpu_shares: 16                    # lowest CPU share (default 1024): nice 19's weight
    volumes:
      - /etc/forksense:/etc/forksense:ro
      - recordings:/var/lib/forksense
    command: ["-m", "services.recorder.service", "--config", "/opt/forksense/deploy/config/recorder.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "file.keep_mb=20000",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  # --- gpu unit ------------------------------------------------------------------------------------------
  inference:
    <<: *service
    image: forksense:gpu
    build: {context: ., dockerfile: deploy/docker/Dockerfile.gpu}
    restart: always
    depends_on: [router_gpu]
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

  # --- safety unit ---------------------------------------------------------------------------------------
  safety:
    <<: *service
    restart: always
    depends_on: [router_safety]
    # socketcan can0 is an interface of the host's network namespace: host networking gives the container
    # the bus. A CAN_RAW socket needs no capability (NET_ADMIN only configures the link, which the host
    # does). SYS_NICE + rtprio: the 50 Hz cyclic sender may run at real-time priority.
    network_mode: host
    cap_add: [SYS_NICE]
    ulimits:
      rtprio: 50
    command: ["-m", "services.safety.service", "--config", "/opt/forksense/deploy/config/safety_gpu.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "can.interface=\"socketcan\"",
              "--set", "can.channel=\"can0\"", "--zenoh-connect", "tcp/127.0.0.1:7449"]

volumes:
  recordings:
  trt-cache:
