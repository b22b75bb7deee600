"""Shared pytest fixtures: the genuine Ouster data, synthetic Ouster scans, a free loopback port and a real
Zenoh router process (plain helpers for tests with real processes are in tests/helpers.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import helpers
import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SHARED_OUSTER = REPO_ROOT.parent / "shared" / "data" / "ouster"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data/ouster (genuine Ouster recordings, never copied into the repo), or skip."""
    if not SHARED_OUSTER.is_dir():
        pytest.skip("../shared/data/ouster not found: genuine Ouster recordings are needed for this test")
    return SHARED_OUSTER


class SyntheticOuster:
    """Synthetic Ouster metadata and scans for reader/writer tests (no genuine data needed)."""

    def __init__(self) -> None:
        from ouster.sdk import core  # imported only by the tests that ask for this fixture

        self.core = core

    def metadata(self, columns: int = 1024, sn: int = 992200000001, port: int = 7502) -> str:
        core = self.core
        info = core.SensorInfo.from_default(getattr(core.LidarMode, f"_{columns}x10"))
        info.format.udp_profile_lidar = core.UDPProfileLidar.RNG19_RFL8_SIG16_NIR16
        info.sn = sn
        info.config.udp_port_lidar, info.config.udp_port_imu = port, port + 1
        return info.to_json_string()

    def scan(self, metadata_json: str, frame_id: int, labels: bool = True, seed: int = 0):
        import numpy as np

        from forksense.lidar.ouster_io import OusterScan

        info = self.core.SensorInfo(metadata_json)
        rng = np.random.default_rng(seed * 1000 + frame_id)
        shape = (info.h, info.w)
        range_mm = rng.integers(500, 1 << 19, shape, dtype=np.uint32)
        range_mm[rng.random(shape) < 0.4] = 0
        return OusterScan(
            sensor="front",
            frame_counter=frame_id,
            stamp_ns=10**18 + frame_id * 10**8,
            reflectivity=rng.integers(0, 256, shape, dtype=np.uint8),
            column_timestamp_ns=(10**18 + frame_id * 10**8 + np.arange(info.w) * 97_656).astype(np.uint64),
            range_mm=range_mm,
            signal=rng.integers(0, 1 << 16, shape, dtype=np.uint16),
            labels=rng.integers(0, 10, shape, dtype=np.uint8) if labels else None,
            instances=rng.integers(0, 1 << 16, shape, dtype=np.uint16) if labels else None,
            column_status=np.ones(info.w, np.uint32),
        )

    def send(self, metadata_json: str, frame_ids, udp_port: int, gap_s: float) -> None:
        """The scans `frame_ids` (no labels) as lidar packets to 127.0.0.1:udp_port, `gap_s` apart."""
        import socket
        import time

        from forksense.lidar import ouster_io

        core = self.core
        info = core.SensorInfo(metadata_json)
        fmt = core.PacketFormat(info)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for fid in frame_ids:
                frame = ouster_io.scan_to_frame(self.scan(metadata_json, fid, labels=False), info)
                for packet in core.frame_to_packets(frame, fmt, info.init_id, info.sn):
                    sock.sendto(bytes(packet.buf), ("127.0.0.1", udp_port))
                time.sleep(gap_s)  # the SDK's receive buffer is finite


@pytest.fixture
def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    return helpers.free_port()


@pytest.fixture
def router(tmp_path: Path) -> Iterator[str]:
    """A `python -m services.launcher.router` process listening on a free loopback port: yields its
    endpoint (tcp/127.0.0.1:PORT) once it listens, and is ended after the test (log: tmp_path/router.log)."""
    port = helpers.free_port()
    proc = helpers.start_router(port, tmp_path / "router.log")
    try:
        yield helpers.endpoint(port)
    finally:
        helpers.stop_all([proc])


@pytest.fixture(scope="session")
def synthetic_ouster() -> SyntheticOuster:
    return SyntheticOuster()
