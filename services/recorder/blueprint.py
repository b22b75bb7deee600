"""The viewer layout in code: 3D view of both sensors' labelled points and the safety fields, the label /
truth / range / reflectivity / normals images per sensor, time series and the text logs. Pure module.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

IMAGE_KINDS = ("labels", "truth", "range", "reflectivity", "normals")


def image_views(sensor: str) -> rrb.Vertical:
    return rrb.Vertical(
        *[
            rrb.Spatial2DView(name=f"{sensor} {kind}", origin=f"images/{sensor}/{kind}")
            for kind in IMAGE_KINDS
        ],
        name=f"{sensor} images",
    )


def plot_views() -> rrb.Tabs:
    return rrb.Tabs(
        rrb.TimeSeriesView(name="speed", origin="plots/speed"),
        rrb.TimeSeriesView(name="latency", origin="plots/latency_ms"),
        rrb.TimeSeriesView(name="distances", origin="plots/distance"),
        rrb.TimeSeriesView(
            name="safety", origin="plots", contents=["plots/safety/**", "plots/perception_age_ms"]
        ),
        rrb.TimeSeriesView(name="health", origin="plots/health"),
    )


def build(sensors: Sequence[str]) -> rrb.Blueprint:
    """Layout for the given sensor ids (from config, never literals)."""
    scene = rrb.Spatial3DView(name="vehicle", origin="vehicle", contents=["vehicle/**"])
    logs = rrb.Tabs(
        rrb.TextLogView(name="safety", origin="safety/log"),
        rrb.TextLogView(name="recorder", origin="recorder/log"),
    )
    images = rrb.Tabs(*[image_views(s) for s in sensors]) if sensors else rrb.Tabs()
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(scene, rrb.Horizontal(plot_views(), logs), row_shares=[3, 2]),
            images,
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="capture"),
        collapse_panels=False,
    )
