"""FrameBuilder: LidarScan messages in, Frame messages out (no Zenoh)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from ouster.sdk import core

from forksense.contracts import codec
from forksense.contracts.messages import Header, LidarScan, StageStamp
from forksense.contracts.modelcard import InputSpec
from forksense.lidar.geometry import SensorGeometry, destagger
from forksense.lidar.preprocessing import pack, preprocess_ranges
from services.preprocess.config import PreprocessConfig
from services.preprocess.frames import FrameBuilder

INFO = core.SensorInfo.from_default(core.LidarMode._512x10)  # OS-1-64 512x10: small, no files needed
META = INFO.to_json_string()
SHA = hashlib.sha256(META.encode()).hexdigest()
H, W = INFO.h, INFO.w


def _cfg(**kw) -> PreprocessConfig:
    spec = InputSpec(height=H, width=W, mean=(1.0,) * 8, std=(2.0,) * 8)
    return PreprocessConfig(sensor="front", input=spec, **kw)  # the mounts file's front sensor


def _ranges(seed=0):
    rng = np.random.default_rng(seed)
    r = np.where(rng.random((H, W)) < 0.7, rng.integers(800, 30_000, (H, W)), 0).astype(np.uint32)
    return r, rng.integers(0, 255, (H, W)).astype(np.uint8)


def _scan(range_mm=None, refl=None, xyz=None, sha=SHA, valid=True) -> LidarScan:
    msg = LidarScan(header=Header(stamp_ns=123, valid=valid, frame_id="os_sensor/front"), sensor="front")
    msg.header.stages.append(StageStamp(stage="ingest", start_ns=1, end_ns=2))
    msg.metadata_sha256 = sha
    codec.to_tensor(refl, msg.reflectivity)
    codec.to_tensor(np.zeros(refl.shape[1], np.uint64), msg.column_timestamp_ns)
    if range_mm is not None:
        codec.to_tensor(range_mm, msg.range_mm)
    if xyz is not None:
        codec.to_tensor(xyz, msg.xyz_m)
    return msg


class Fetcher:
    def __init__(self, meta=META):
        self.meta, self.calls = meta, 0

    def __call__(self):
        self.calls += 1
        return self.meta


def test_frame_carries_packed_input_mask_points_and_stamps():
    cfg = _cfg()
    b, fetch = FrameBuilder(cfg), Fetcher()
    r, refl = _ranges()
    frame, reason = b.build(_scan(r, refl), fetch)
    assert reason == "" and frame.header.valid and frame.header.stamp_ns == 123
    assert frame.header.frame_id == "vehicle" and [s.stage for s in frame.header.stages] == ["ingest"]
    assert frame.input_spec_sha256 == cfg.input.sha256() and list(frame.channels) == list(cfg.input.channels)
    expected = preprocess_ranges(r, refl, SensorGeometry.from_metadata(META, cfg.mount.transform()))
    x = codec.from_tensor(frame.input, np.float32, (8, H, W))
    np.testing.assert_allclose(x, pack(expected, cfg.input), atol=1e-6)  # cv2 SIMD paths: 1 ulp
    mask = codec.from_tensor(frame.valid_mask, np.uint8, (H, W))
    np.testing.assert_array_equal(mask.astype(bool), destagger(r, INFO.format.pixel_shift_by_row) > 0)
    xyz = codec.from_tensor(frame.xyz_m, np.float32, (3, H, W))
    np.testing.assert_array_equal(xyz[2], expected.z)


def test_normal_thresholds_come_from_the_input_spec():
    r, refl = _ranges()
    geo = SensorGeometry.from_metadata(META, _cfg().mount.transform())
    tight = dict(normals_max_jump_m=0.01, normals_rel_jump=0.0)
    spec = InputSpec(height=H, width=W, mean=(1.0,) * 8, std=(2.0,) * 8, **tight)
    frame, _ = FrameBuilder(PreprocessConfig(sensor="front", input=spec)).build(_scan(r, refl), Fetcher())
    x = codec.from_tensor(frame.input, np.float32, (8, H, W))
    expected = preprocess_ranges(r, refl, geo, max_jump_m=0.01, rel_jump=0.0)
    np.testing.assert_allclose(x, pack(expected, spec), atol=1e-6)
    loose = pack(preprocess_ranges(r, refl, geo), spec)
    assert not np.allclose(x[5:], loose[5:], atol=1e-3)  # the thresholds do change the normals
    with pytest.raises(ValueError, match="max_jump_m"):
        PreprocessConfig(sensor="front", max_jump_m=0.5)  # no second copy of the threshold


def test_metadata_fetched_once_and_again_when_the_hash_changes():
    b, fetch = FrameBuilder(_cfg()), Fetcher()
    r, refl = _ranges()
    for _ in range(3):
        assert b.build(_scan(r, refl), fetch)[0] is not None
    assert fetch.calls == 1
    other = INFO.to_json_string().replace('"prod_sn"', '"prod_sn" ', 1)  # same sensor, other JSON text
    assert (
        b.build(_scan(r, refl, sha=hashlib.sha256(other.encode()).hexdigest()), Fetcher(other))[0] is not None
    )
    frame, reason = b.build(_scan(r, refl, sha="f" * 64), fetch)
    assert frame is None and reason == "drop_no_metadata" and "does not match" in b.last_error
    assert b.build(_scan(r, refl), Fetcher(None)) == (None, "drop_no_metadata")


def test_point_sources_need_no_metadata():
    b = FrameBuilder(_cfg())
    xyz = np.zeros((H, W, 3), np.float32)
    xyz[:, :, 0] = 5.0
    frame, reason = b.build(_scan(refl=np.zeros((H, W), np.uint8), xyz=xyz, sha=""), Fetcher(None))
    assert reason == "" and frame.header.valid
    pts = codec.from_tensor(frame.xyz_m, np.float32, (3, H, W))
    np.testing.assert_allclose(pts[:, 0, 0], [6.3, 0, 2.3], atol=1e-5)


def test_valid_propagates_from_input_empty_scans_and_nan():
    b, fetch = FrameBuilder(_cfg()), Fetcher()
    r, refl = _ranges()
    assert not b.build(_scan(r, refl, valid=False), fetch)[0].header.valid
    assert not b.build(_scan(np.zeros_like(r), refl), fetch)[0].header.valid
    xyz = np.full((H, W, 3), 4.0, np.float32)
    xyz[: H // 2] = np.nan  # half the pixels NaN: far over max_invalid_fraction
    frame, _ = b.build(_scan(refl=refl, xyz=xyz, sha=""), fetch)
    assert not frame.header.valid and frame.invalid_returns == (H // 2) * W
    assert np.isfinite(codec.from_tensor(frame.input, np.float32)).all()


def test_malformed_and_mismatched_scans_are_counted_drops():
    b, fetch = FrameBuilder(_cfg()), Fetcher()
    r, refl = _ranges()
    bad = _scan(r, refl)
    bad.range_mm.data = bad.range_mm.data[:-4]
    assert b.build(bad, fetch) == (None, "drop_malformed")
    small = _scan(refl=np.zeros((8, 16), np.uint8), xyz=np.ones((8, 16, 3), np.float32), sha="")
    frame, reason = b.build(small, fetch)
    assert frame is None and reason == "drop_bad_scan" and "the model takes" in b.last_error
