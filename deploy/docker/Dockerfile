# One image for every CPU service of forksense (ingest, preprocess, safety, recorder, vehicle-sim): the same
# tree and virtualenv as a systemd install (/opt/forksense/.venv), so a container runs exactly the command
# line of the launcher's graph: `python -m services.<name>.service --config ... --set ... --zenoh-connect ...`.
# Build from the repository root: docker build -f deploy/docker/Dockerfile -t forksense:cpu .
# Certificates and private keys are never part of an image (Dockerfile.dockerignore, and deploy/certs is not
# copied): compose mounts each unit's certificate directory at run time.
FROM python:3.11-slim-bookworm

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONPATH=/opt/forksense

# libgomp: OpenMP of onnxruntime and embree; iproute2: `ip -details link show can0` when debugging CAN.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 iproute2 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /opt/forksense --shell /usr/sbin/nologin forksense \
    && install -d -o forksense -g forksense /var/lib/forksense

WORKDIR /opt/forksense
# Dependencies first (pinned in pyproject.toml), so that a code change does not reinstall them.
COPY pyproject.toml README.md ./
COPY services ./services
COPY models ./models
COPY proto ./proto
RUN python -m venv .venv && .venv/bin/pip install -e .
# Only the files the services read at run time (not deploy/certs).
COPY deploy/config ./deploy/config
COPY deploy/scenarios ./deploy/scenarios
COPY deploy/zenoh ./deploy/zenoh
COPY deploy/graphs ./deploy/graphs
# Compile the numba preprocessing kernels into the image (the first start would otherwise take ~5 s).
RUN .venv/bin/python -c "from forksense.lidar import kernels; kernels.warm_up()"

USER forksense
ENTRYPOINT ["/opt/forksense/.venv/bin/python"]
CMD ["-m", "services.cli", "--help"]
