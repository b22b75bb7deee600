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

    def metadata(self, columns: int = 1024, sn: int = 992200000001, port: int = 7502, rows: int = 64) -> str:
        """Metadata of the SDK's default sensor in mode columns x 10; rows=128: an OS0-128-like one
        (beams over +-45 deg, the OS0's staggering pattern) whose frames fit the shipped model."""
        core = self.core
        info = core.SensorInfo.from_default(getattr(core.LidarMode, f"_{columns}x10"))
        if rows != info.h:
            import numpy as np

            info.format.pixels_per_column = rows
            info.beam_altitude_angles = list(np.linspace(45.0, -45.0, rows))
            info.beam_azimuth_angles = [0.0] * rows
            info.format.pixel_shift_by_row = [(12, 4, -4, -12)[k % 4] * columns // 1024 for k in range(rows)]
            info.prod_line = f"OS-0-{rows}"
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

    def ground_scan(self, metadata_json: str, frame_id: int, mount_T, seed: int = 0):
        """A scan of flat ground (vehicle z = 0) seen by a sensor mounted at mount_T (sensor -> vehicle),
        plus a box-shaped wall 8 m ahead and 2 cm range noise; staggered, as a sensor sends it."""
        import numpy as np

        scan = self.scan(metadata_json, frame_id, labels=False, seed=seed)
        info = self.core.SensorInfo(metadata_json)
        lut = self.core.XYZLut(info)
        one = np.full((info.h, info.w), 1000, np.uint32)
        p1, p2 = lut(one), lut(2 * one)  # staggered xyz at 1 m and 2 m: p(r) = o + r * d
        d, o = p2 - p1, 2 * p1 - p2
        R, t = np.asarray(mount_T)[:3, :3], np.asarray(mount_T)[:3, 3]
        d_v, o_v = d @ R.T, o @ R.T + t  # rays in the vehicle frame
        with np.errstate(divide="ignore", invalid="ignore"):
            r_ground = -o_v[..., 2] / d_v[..., 2]
            r_wall = (8.0 - o_v[..., 0]) / d_v[..., 0]
        r_ground[~(r_ground > 0.5)] = np.inf
        wall_z = o_v[..., 2] + r_wall * d_v[..., 2]
        r_wall[~((r_wall > 0.5) & (wall_z > 0) & (wall_z < 2.5))] = np.inf
        r = np.minimum(r_ground, r_wall)
        rng = np.random.default_rng(seed * 1000 + frame_id)
        r = r + rng.normal(0, 0.02, r.shape)
        scan.range_mm = np.where(np.isfinite(r) & (r < 60), np.round(r * 1000), 0).astype(np.uint32)
        return scan

    def write_ground_recording(
        self, path, columns: int, frames: int, mount_T, sn: int = 992200000001, rows: int = 128
    ):
        """A pcap (JSON beside it) or OSF of `frames` ground scans at rows x columns x 10 Hz (written
        with ouster-sdk's own writers); returns its path."""
        from pathlib import Path

        from forksense.lidar import ouster_io

        path = Path(path)
        meta = self.metadata(columns=columns, sn=sn, rows=rows)
        scans = [self.ground_scan(meta, k, mount_T) for k in range(frames)]
        if path.suffix == ".pcap":
            ouster_io.write_pcap(path, meta, scans)
        else:
            with ouster_io.OsfWriter(path, [meta]) as w:
                for s in scans:
                    w.write(0, s)
        return path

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
