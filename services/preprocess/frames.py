"""LidarScan message -> Frame message: the preprocess stage without the middleware.

`FrameBuilder.build(scan, fetch_metadata)` decodes the scan, keeps one SensorGeometry per metadata hash
(fetching the metadata JSON only when LidarScan.metadata_sha256 changes), runs the preprocessing facade
and packs the Frame per the configured InputSpec. Point sources (LidarScan.xyz_m) need no metadata.
A scan that cannot be used gives (None, reason) with a short counter name, never an exception.

Protobuf through forksense/contracts/messages and codec only; no Zenoh (service.py is the glue).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable

import numpy as np

from forksense.contracts import codec
from forksense.contracts.messages import Frame, Header, LidarScan, derive_header
from forksense.lidar import kernels
from forksense.lidar.geometry import PreprocessError, SensorGeometry
from forksense.lidar.preprocessing import (
    Preprocessed,
    normals_settings,
    pack,
    preprocess_points,
    preprocess_ranges,
)
from services.preprocess.config import PreprocessConfig

VEHICLE_FRAME_ID = "vehicle"


class FrameBuilder:
    def __init__(self, cfg: PreprocessConfig) -> None:
        self.cfg = cfg
        self.spec = cfg.input
        self.spec_sha256 = cfg.input.sha256()
        self.extrinsics = cfg.mount.transform()
        self.geometry: SensorGeometry | None = None
        self.last_error = ""
        kernels.warm_up(len(self.spec.channels))  # compile/load the kernels now, not on the first scan

    def geometry_for(self, sha: str, fetch_metadata: Callable[[], str | None]) -> SensorGeometry | None:
        """The cached geometry if the scan's metadata hash is unchanged, else one built from a fetch."""
        if self.geometry is not None and (not sha or self.geometry.metadata_sha256 == sha):
            return self.geometry
        meta = fetch_metadata()
        if meta is None:
            self.last_error = "no sensor metadata"
            return None
        got = hashlib.sha256(meta.encode()).hexdigest()
        if sha and got != sha:
            self.last_error = f"metadata sha256 {got[:12]} does not match the scan's {sha[:12]}"
            return None
        self.geometry = SensorGeometry.from_metadata(meta, self.extrinsics)
        return self.geometry

    def preprocess(self, scan: LidarScan, fetch_metadata: Callable[[], str | None]) -> Preprocessed | None:
        refl = codec.from_tensor(scan.reflectivity, np.uint8, (None, None))
        kw = normals_settings(self.spec)
        if not codec.is_empty(scan.xyz_m):
            xyz = codec.from_tensor(scan.xyz_m, np.float32, (*refl.shape, 3))
            return preprocess_points(xyz, refl, self.extrinsics, **kw)
        rng = codec.from_tensor(scan.range_mm, np.uint32, refl.shape)
        geo = self.geometry_for(scan.metadata_sha256, fetch_metadata)
        if geo is None:
            return None
        return preprocess_ranges(rng, refl, geo, staggered=not scan.destaggered, **kw)

    def build(
        self, scan: LidarScan, fetch_metadata: Callable[[], str | None]
    ) -> tuple[codec.Split | None, str]:
        """(Frame, "") or (None, counter name) with the reason in `last_error`."""
        try:
            p = self.preprocess(scan, fetch_metadata)
            if p is None:
                return None, "drop_no_metadata"
            frame = self.frame(scan.header, p)
        except codec.PayloadError as exc:
            self.last_error = str(exc)
            return None, "drop_malformed"
        except PreprocessError as exc:
            self.last_error = str(exc)
            return None, "drop_bad_scan"
        return frame, ""

    def valid(self, parent: Header, p: Preprocessed) -> bool:
        too_many_bad = p.invalid_returns > self.cfg.max_invalid_fraction * p.valid.size
        return bool(parent.valid and p.valid_count > 0 and not too_many_bad)

    def frame(self, parent: Header, p: Preprocessed) -> codec.Split:
        """The Frame for a preprocessed scan: header stamps carried over, `valid` propagated."""
        f = Frame(
            header=derive_header(parent, VEHICLE_FRAME_ID, valid=self.valid(parent, p)),
            sensor=self.cfg.sensor,
            channels=list(self.spec.channels),
            mean=list(self.spec.mean),
            std=list(self.spec.std),
            input_spec_sha256=self.spec_sha256,
            invalid_returns=p.invalid_returns,
        )
        arrays = {"input": pack(p, self.spec), "valid_mask": p.valid.view(np.uint8), "xyz_m": p.xyz_chw()}
        return codec.split(f, arrays)
