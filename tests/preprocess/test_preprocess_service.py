"""The preprocess service as a real process on loopback: LidarScan + metadata queryable in, Frame out."""

from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest
from helpers import latest_health, open_test_session, start_with_config, stop, zenoh_section
from ouster.sdk import core

from forksense.contracts.codec import decode, from_tensor, to_tensor
from forksense.contracts.messages import Frame, Header, LidarScan
from forksense.contracts.modelcard import InputSpec
from node.runtime import now_ns

INFO = core.SensorInfo.from_default(core.LidarMode._512x10)
META = INFO.to_json_string()
SPEC = InputSpec(height=INFO.h, width=INFO.w)


def start_service(tmp_path, port):
    cfg = {
        "zenoh": zenoh_section(listen=[port]),
        "health_period_ms": 200,
        "sensor": "front",
        "input": SPEC.model_dump(mode="json"),
    }
    return start_with_config(["services.preprocess.service"], cfg, tmp_path / "preprocess.yaml")


def scan(seq: int, sha: str) -> bytes:
    rng = np.random.default_rng(seq)
    r = np.where(rng.random((INFO.h, INFO.w)) < 0.6, rng.integers(1000, 20000, (INFO.h, INFO.w)), 0)
    msg = LidarScan(header=Header(stamp_ns=now_ns(), valid=True), sensor="front", metadata_sha256=sha)
    to_tensor(r.astype(np.uint32), msg.range_mm)
    to_tensor(rng.integers(0, 255, (INFO.h, INFO.w)).astype(np.uint8), msg.reflectivity)
    to_tensor(np.zeros(INFO.w, np.uint64), msg.column_timestamp_ns)
    return msg.SerializeToString()


@pytest.mark.integration
def test_scans_in_frames_out_with_metadata_from_the_queryable(tmp_path, free_port):
    import zenoh

    port = free_port
    proc = start_service(tmp_path, port)
    session = open_test_session(connect=[port])
    queries = []

    def on_query(q):
        queries.append(1)
        q.reply("fk/fk1/lidar/front/info", META.encode())

    try:
        info = session.declare_queryable("fk/fk1/lidar/front/info", on_query)
        pub = session.declare_publisher("fk/fk1/lidar/front/scan")
        frames = session.declare_subscriber("fk/fk1/lidar/front/frame", zenoh.handlers.FifoChannel(64))
        health = session.declare_subscriber("fk/fk1/health/preprocess_front", zenoh.handlers.RingChannel(1))
        sha = hashlib.sha256(META.encode()).hexdigest()
        got: list[Frame] = []
        deadline, k = time.monotonic() + 30, 0
        while time.monotonic() < deadline and len(got) < 3:
            assert proc.poll() is None, proc.stderr.read()
            k += 1
            pub.put(scan(k, sha))
            pub.put(b"\x00garbage")  # counted as malformed, never a crash
            time.sleep(0.15)
            while (sample := frames.try_recv()) is not None:
                got.append(decode(Frame, sample.payload.to_bytes()))
        assert len(got) >= 3, "no frames received"
        for f in got:
            assert f.header.valid and f.sensor == "front" and f.input_spec_sha256 == SPEC.sha256()
            assert f.header.stages[-1].stage == "preprocess"
            x = from_tensor(f.input, np.float32, (8, INFO.h, INFO.w))
            assert np.isfinite(x).all()
        assert len(queries) == 1, "metadata must be fetched once per metadata hash"
        time.sleep(0.5)  # Health comes every 200 ms: let one carry the last counts
        assert latest_health(health).counters["malformed:scan"] >= 1
        info.undeclare()
    finally:
        session.close()
        _, _, err = stop(proc)
    assert proc.returncode == 0, err
