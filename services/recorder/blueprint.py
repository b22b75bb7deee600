"""The viewer layout in code, made to be read at a glance. Pure module.

Top left, the 3D view of the vehicle frame on a dark background, from above and behind the truck: the
class-coloured points (ground small and dimmed), the truck, the stop and slow fields and the nearest
person / obstacle markers. Top right, the safety state's own timeline over the plots (speed and cap,
steering, perception age, latency per stage, distances, the sim pose, health) and the text logs.
Bottom, the images: one tab per sensor, each image a full-width row (a 128 x 1024 strip is readable
only that wide). Only the image kinds the recorder taps get a view (`image_kinds`): normals come from
the frame stream, which is not recorded by default.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import rerun.blueprint as rrb

IMAGE_KINDS = ("labels", "truth", "range", "reflectivity", "normals")
# the stream each image kind comes from (forksense/contracts/topics.py names)
IMAGE_SOURCE = {
    "labels": "segmentation",
    "truth": "sim_truth",
    "range": "scan",
    "reflectivity": "scan",
    "normals": "frame",
}
SCENE_BACKGROUND = (18, 20, 24)  # dark: the class colours stand out, the dimmed ground recedes
# the default camera: 10 m behind the rear axle and 8 m up, looking at a point 6 m ahead of it
EYE_POSITION, EYE_TARGET = (-10.0, 0.0, 8.0), (6.0, 0.0, 0.0)
STATE_AXIS = (-0.5, 3.5)  # DRIVE 0, SLOW 1, STOP 2, FAULT 3 (rr_log.state_value)


def image_kinds(streams: Iterable[str]) -> tuple[str, ...]:
    """The image kinds whose stream is among the recorded `streams` (stream table names)."""
    have = set(streams)
    return tuple(k for k in IMAGE_KINDS if IMAGE_SOURCE[k] in have)


def scene() -> rrb.Spatial3DView:
    return rrb.Spatial3DView(
        name="vehicle",
        origin="vehicle",
        contents=["vehicle/**"],
        background=rrb.Background(kind="SolidColor", color=SCENE_BACKGROUND),
        line_grid=rrb.LineGrid3D(visible=True, spacing=5.0, color=(70, 70, 80), stroke_width=1.0),
        eye_controls=rrb.EyeControls3D(position=EYE_POSITION, look_target=EYE_TARGET, eye_up=(0.0, 0.0, 1.0)),
    )


# the images of one tab: two full-width rows fit below the 3D view (prediction and range first)
IMAGE_TABS = (("labels", "range"), ("truth", "reflectivity", "normals"))


def image_tabs(sensor: str, kinds: Sequence[str]) -> list[rrb.Vertical]:
    """One sensor's images in tabs of full-width rows; only the given kinds."""
    tabs = []
    for group in IMAGE_TABS:
        shown = [k for k in group if k in kinds]
        if shown:
            views = [rrb.Spatial2DView(name=f"{sensor} {k}", origin=f"images/{sensor}/{k}") for k in shown]
            tabs.append(rrb.Vertical(*views, name=f"{sensor}: {' + '.join(shown)}"))
    return tabs


def plot_views() -> rrb.Vertical:
    state = rrb.TimeSeriesView(
        name="safety state (0 DRIVE, 1 SLOW, 2 STOP, 3 FAULT)",
        origin="plots/safety",
        axis_y=rrb.ScalarAxis(range=STATE_AXIS, zoom_lock=True),
        plot_legend=rrb.PlotLegend(visible=False),
    )
    plots = rrb.Tabs(
        rrb.TimeSeriesView(name="speed and cap", origin="plots/speed"),
        rrb.TimeSeriesView(name="steering", origin="plots/steering_angle_rad"),
        rrb.TimeSeriesView(name="perception age", origin="plots/perception_age_ms"),
        rrb.TimeSeriesView(name="latency", origin="plots/latency_ms"),
        rrb.TimeSeriesView(name="distances", origin="plots/distance"),
        rrb.TimeSeriesView(name="sim pose", origin="plots/sim_pose"),
        rrb.TimeSeriesView(name="health", origin="plots/health"),
    )
    logs = rrb.Tabs(
        rrb.TextLogView(name="safety log", origin="safety/log"),
        rrb.TextLogView(name="recorder log", origin="recorder/log"),
    )
    return rrb.Vertical(state, plots, logs, row_shares=[1, 2, 1.2])


def build(sensors: Sequence[str], kinds: Sequence[str] = IMAGE_KINDS) -> rrb.Blueprint:
    """Layout for the given sensor ids (from config, never literals) and image kinds (image_kinds())."""
    top = rrb.Horizontal(scene(), plot_views(), column_shares=[3, 2])
    tabs = [tab for s in sensors for tab in image_tabs(s, kinds)]
    layout: rrb.Container = rrb.Vertical(top, rrb.Tabs(*tabs), row_shares=[3, 2]) if tabs else top
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),  # the views get the width; both open with one click
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="capture", state="collapsed"),  # the play bar only
        collapse_panels=False,
    )
