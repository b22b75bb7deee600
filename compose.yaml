# The three-unit layout of deploy/graphs/vehicle_3unit_sim.yaml as containers: the same processes, configs
# and command lines as `forksense up` (tests/deploy/test_deploy_compose.py keeps the two equal).
#   sensor unit:  router_sensor, ingest_front, ingest_rear_down (simulated OS0-128), preprocess_front,
#                 preprocess_rear_down, recorder (to the `recordings` volume)
#   gpu unit:     router_gpu, inference (CPU provider here; deploy/compose.vehicle.yaml: the GPU)
#   safety unit:  router_safety, safety, vehicle_sim (the simulated truck controller on the Zenoh CAN bus)
# One Zenoh router per unit (deploy/zenoh/router_<unit>.json5): mutual TLS between the routers, access
# control; every service is a client of its own unit's router on loopback TCP. Every container uses the host
# network (all endpoints are 127.0.0.1 / localhost); ipc: host lets Zenoh's shared memory carry the scans.
# Each router gets its unit's own key, its unit's certificate and the CA certificate, nothing else: the CA's
# key stays where deploy/certs/make_certs.sh ran. The routers run as uid 10001 (the image's forksense user),
# so each key must be readable by that uid on the host (chown 10001 <unit>.key; chmod 400).
#
#   deploy/images.sh                      # forksense:edge (no registry needed; see docs/deploy.md)
#   deploy/certs/make_certs.sh            # or FORKSENSE_CERTS=<dir with ca.pem and the units' pairs>
#   docker-compose up -d                  # docker-compose 1.29 or `docker compose`
#   deploy/check_compose.sh               # the whole check: 50 Hz, a killed inference, an intruder
# On a truck each unit's host runs only its own services with the vehicle file on top, e.g. on the gpu unit
#   docker-compose -f compose.yaml -f deploy/compose.vehicle.yaml up -d router_gpu inference

x-edge: &edge
  image: forksense:edge
  network_mode: host
  ipc: host
  init: true                    # SIGTERM reaches python; zombies are reaped
  working_dir: /opt/forksense   # the configs' relative paths (certificates, scenarios) start here
  stop_grace_period: 10s        # SIGTERM: the runtime closes its Zenoh session cleanly
  restart: on-failure

x-router: &router
  <<: *edge
  restart: always

services:
  router_sensor:
    <<: *router
    command: ["-m", "services.launcher.router", "--config", "/opt/forksense/deploy/zenoh/router_sensor.json5"]
    volumes:
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/ca.pem:/opt/forksense/deploy/certs/generated/ca.pem:ro
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/sensor.pem:/opt/forksense/deploy/certs/generated/sensor.pem:ro
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/sensor.key:/opt/forksense/deploy/certs/generated/sensor.key:ro

  router_gpu:
    <<: *router
    command: ["-m", "services.launcher.router", "--config", "/opt/forksense/deploy/zenoh/router_gpu.json5"]
    volumes:
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/ca.pem:/opt/forksense/deploy/certs/generated/ca.pem:ro
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/gpu.pem:/opt/forksense/deploy/certs/generated/gpu.pem:ro
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/gpu.key:/opt/forksense/deploy/certs/generated/gpu.key:ro

  router_safety:
    <<: *router
    command: ["-m", "services.launcher.router", "--config", "/opt/forksense/deploy/zenoh/router_safety.json5"]
    volumes:
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/ca.pem:/opt/forksense/deploy/certs/generated/ca.pem:ro
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/safety.pem:/opt/forksense/deploy/certs/generated/safety.pem:ro
      - ${FORKSENSE_CERTS:-./deploy/certs/generated}/safety.key:/opt/forksense/deploy/certs/generated/safety.key:ro

  # --- sensor unit ---------------------------------------------------------------------------------------
  ingest_front:
    <<: *edge
    depends_on: [router_sensor]
    command: ["-m", "services.ingest.service", "--config", "/opt/forksense/deploy/config/ingest_front.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "source.period_ms=400",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  ingest_rear_down:
    <<: *edge
    depends_on: [router_sensor]
    command: ["-m", "services.ingest.service", "--config", "/opt/forksense/deploy/config/ingest_rear_down.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "source.period_ms=400",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  preprocess_front:
    <<: *edge
    depends_on: [router_sensor]
    command: ["-m", "services.preprocess.service", "--config", "/opt/forksense/deploy/config/preprocess_front.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  preprocess_rear_down:
    <<: *edge
    depends_on: [router_sensor]
    command: ["-m", "services.preprocess.service",
              "--config", "/opt/forksense/deploy/config/preprocess_rear_down.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  recorder:
    <<: *edge
    depends_on: [router_sensor]
    working_dir: /var/lib/forksense   # recording.rrd, recording.001.rrd, ... land in the volume
    cpu_shares: 16                    # lowest CPU share (default 1024): nice 19's weight
    volumes:
      - recordings:/var/lib/forksense
    command: ["-m", "services.recorder.service", "--config", "/opt/forksense/deploy/config/recorder.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"", "--set", "file.keep_mb=2000",
              "--zenoh-connect", "tcp/127.0.0.1:7447"]

  # --- gpu unit ------------------------------------------------------------------------------------------
  inference:
    <<: *edge
    restart: always
    depends_on: [router_gpu]
    cpu_shares: 110    # nice 10's weight (the graph's nice: 10): the labels yield to the geometric path
    command: ["-m", "services.inference.service", "--config", "/opt/forksense/deploy/config/inference_cpu.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7448"]

  # --- safety unit ---------------------------------------------------------------------------------------
  safety:
    <<: *edge
    restart: always
    depends_on: [router_safety]
    cpu_shares: 8192   # the 50 Hz sender first when the units share one host (default 1024)
    command: ["-m", "services.safety.service", "--config", "/opt/forksense/deploy/config/safety_cpu.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7449"]

  vehicle_sim:
    <<: *edge
    depends_on: [router_safety]
    command: ["-m", "services.vehicle.service", "--config", "/opt/forksense/deploy/config/vehicle_sim.yaml",
              "--set", "vehicle=\"fk1\"", "--set", "zenoh.mode=\"client\"",
              "--zenoh-connect", "tcp/127.0.0.1:7449"]

volumes:
  recordings:
