"""`forksense segment --rrd`: the offline segmentation as a rerun recording (OUT/segment.rrd) to look at.

Per frame and sensor: the labelled points in the vehicle frame (`vehicle/<sensor>/points`, class
colours from the class table), the label and confidence images (`<sensor>/labels`, `<sensor>/confidence`),
on the timelines `frame` (per-sensor index) and `time` (the scan's stamp). Written to a file only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from forksense.contracts.classes import CLASSES
from forksense.lidar.preprocessing import Preprocessed


class RrdWriter:
    def __init__(self, path: Path, application_id: str = "forksense_segment") -> None:
        import rerun as rr

        self.rr = rr
        self.path = path
        self.rec = rr.RecordingStream(application_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.rec.save(str(path))
        info = [rr.AnnotationInfo(id=c.id, label=c.name, color=c.color) for c in CLASSES]
        self.rec.log("/", rr.AnnotationContext(info), static=True)
        self.rec.log("vehicle", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def __call__(
        self,
        sensor: str,
        index: int,
        p: Preprocessed,
        labels: np.ndarray,
        confidence: np.ndarray,
        stamp_ns: int,
    ) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("frame", sequence=index)
        rec.set_time("time", timestamp=np.datetime64(int(stamp_ns), "ns"))
        valid = p.valid
        points = np.stack([p.x[valid], p.y[valid], p.z[valid]], axis=1)
        rec.log(f"vehicle/{sensor}/points", rr.Points3D(points, class_ids=labels[valid], radii=0.03))
        rec.log(f"{sensor}/labels", rr.SegmentationImage(labels))
        rec.log(f"{sensor}/confidence", rr.DepthImage(confidence, meter=1.0))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
