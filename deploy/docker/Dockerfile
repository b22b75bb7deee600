# forksense:edge - every service of every compute unit on a CPU (routers, ingest, preprocess, inference on
# the CPU provider, safety, the simulated vehicle, recorder): the same tree and virtualenv as a systemd
# install (/opt/forksense, /opt/forksense/.venv), so a container runs exactly the launcher's command line,
# `python -m services.<name>.service --config ... --set ... --zenoh-connect ...`. No PyTorch (train extra).
# Made by deploy/images.sh, which first makes the two images this file starts from, without any registry:
#   BASE    forksense-base:bookworm, a debootstrapped Debian 12 (python3.11)
#   WHEELS  forksense-wheels:<lock>, the hash-checked wheels of deploy/docker/requirements-edge.txt
# The legacy builder (docker-compose 1.29, docker 20.10) and BuildKit both build it. Layers are ordered by
# how often they change: system, dependencies (the lock), project metadata (pyproject.toml), then the code,
# so a code change rebuilds only the last layers.
# Certificates and private keys are never part of an image (.dockerignore; deploy/certs is not copied):
# compose mounts each unit's own files at run time.
ARG BASE=forksense-base:bookworm
ARG WHEELS=forksense-wheels:latest
FROM ${WHEELS} AS wheels

FROM ${BASE} AS venv
COPY --from=wheels /wheels /tmp/wheels
COPY deploy/docker/requirements-edge.txt /tmp/requirements-edge.txt
# --no-index: nothing but the wheelhouse; --require-hashes: only the files the lock names.
RUN python3.11 -m venv /opt/forksense/.venv \
    && /opt/forksense/.venv/bin/pip install --no-cache-dir --disable-pip-version-check --no-index \
       --find-links /tmp/wheels --require-hashes --no-deps -r /tmp/requirements-edge.txt \
    && /opt/forksense/.venv/bin/pip check
# The project's metadata only (its entry points: python-can finds the `zenoh` CAN interface there); the
# code itself is found on PYTHONPATH=/opt/forksense, where the launcher and systemd keep it too.
COPY pyproject.toml /tmp/meta/pyproject.toml
RUN touch /tmp/meta/README.md \
    && /opt/forksense/.venv/bin/pip install --no-cache-dir --disable-pip-version-check --no-index \
       --no-deps --no-build-isolation /tmp/meta \
    && /opt/forksense/.venv/bin/python -c "import importlib.metadata as m; \
assert any(e.name == 'zenoh' for e in m.entry_points(group='can.interface'))"
# Left out of the edge image (~370 MB; the image must stay under 1.5 GB): the rerun viewer executable (the
# recorder writes .rrd files and streams to a viewer elsewhere, grpc.mode: connect, with the SDK alone;
# grpc.mode: serve needs the full rerun-sdk), OpenVINO's Intel GPU and NPU plugins (the CPU unit runs its
# CPU plugin; the GPU unit runs forksense:gpu), headers and test suites, and the installers (pip,
# setuptools, wheel: nothing is installed at run time).
RUN cd /opt/forksense/.venv/lib/python3.11/site-packages \
    && rm -rf rerun_sdk/rerun_cli ../../../bin/rerun \
       openvino/libs/libopenvino_intel_gpu_plugin.so openvino/libs/libopenvino_intel_npu_plugin.so \
       openvino/include pyarrow/include onnx/backend/test/data \
    && find numpy numba pyarrow matplotlib -type d -name tests -prune -exec rm -rf {} + \
    && /opt/forksense/.venv/bin/python -m pip uninstall --quiet --yes wheel setuptools pip

FROM ${BASE}
# NUMBA_CACHE_DIR: numba keeps compiled kernels only where it may write; the tree is read-only for the
# services' user, so the cache lives in a folder of its own, filled at build time by that user.
ENV PYTHONUNBUFFERED=1 \
    PYTHONPATH=/opt/forksense \
    NUMBA_CACHE_DIR=/var/cache/forksense/numba \
    PATH=/opt/forksense/.venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
RUN useradd --system --uid 10001 --user-group --home-dir /opt/forksense --shell /usr/sbin/nologin forksense \
    && install -d -o forksense -g forksense /var/lib/forksense /var/cache/forksense/numba
COPY --from=venv /opt/forksense/.venv /opt/forksense/.venv
WORKDIR /opt/forksense
# Only what the services read at run time (never deploy/certs).
COPY proto ./proto
COPY models ./models
COPY deploy/config ./deploy/config
COPY deploy/scenarios ./deploy/scenarios
COPY deploy/zenoh ./deploy/zenoh
COPY deploy/graphs ./deploy/graphs
COPY forksense ./forksense
COPY node ./node
COPY services ./services
# Byte-compile the tree, and compile the numba kernels of preprocessing and of the safety stage's guard
# into the image (a first start would take ~5 s more each; the safety stage is off the bus meanwhile).
RUN python -m compileall -q forksense node services models
USER forksense
RUN python -c "from forksense.lidar import kernels; kernels.warm_up()" \
    && python -c "from services.safety import guard; guard.warm_up()"
ENTRYPOINT ["/opt/forksense/.venv/bin/python"]
CMD ["-m", "services.cli", "--help"]
