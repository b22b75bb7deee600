"""`forksense sim picture`: one synthetic frame per sensor as a PNG (labels, reflectivity, range).

Each sensor contributes three destaggered panels (azimuth left to right, top beam at the top): class
colours from forksense/contracts/classes.py, reflectivity (0-100 diffuse grey, 101-255 retroreflective in
warm colours), range (turbo, 0-40 m; black = no return). A legend of the classes ends the picture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from forksense.contracts.classes import CLASSES
from forksense.scenario import Scenario
from services.ingest.sim.simulator import SimConfig, YardSimulator

ROW_SCALE = 2  # beams are drawn 2 pixels tall so 128 rows stay readable at 2048 columns
BAND_PX = 22


def label_colours(labels: np.ndarray) -> np.ndarray:
    """RGB image of class ids."""
    table = np.zeros((256, 3), np.uint8)
    for c in CLASSES:
        table[c.id] = c.color
    return table[labels]


def reflectivity_colours(refl: np.ndarray) -> np.ndarray:
    import cv2

    grey = np.clip(refl.astype(np.float32) * 2.55, 0, 255).astype(np.uint8)
    out = np.repeat(grey[..., None], 3, axis=2)
    retro = refl > 100
    warm = cv2.applyColorMap(
        np.clip((refl.astype(np.int32) - 100) * 1.6, 0, 255).astype(np.uint8), cv2.COLORMAP_AUTUMN
    )
    out[retro] = warm[retro][:, ::-1]
    return out


def range_colours(range_mm: np.ndarray, max_m: float = 40.0) -> np.ndarray:
    import cv2

    scaled = np.clip(range_mm.astype(np.float32) / (max_m * 1000.0) * 255, 0, 255).astype(np.uint8)
    out = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    out[range_mm == 0] = 0
    return out


def _panel(rgb: np.ndarray, title: str) -> np.ndarray:
    import cv2

    img = np.repeat(rgb, ROW_SCALE, axis=0)
    band = np.full((BAND_PX, img.shape[1], 3), 30, np.uint8)
    cv2.putText(band, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([band, img])


def _legend(width: int) -> np.ndarray:
    import cv2

    band = np.full((BAND_PX + 6, width, 3), 30, np.uint8)
    x = 6
    for c in CLASSES:
        cv2.rectangle(band, (x, 6), (x + 14, 20), tuple(int(v) for v in c.color), -1)
        cv2.putText(
            band, c.name, (x + 18, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA
        )
        x += 26 + 9 * len(c.name)
    return band


def render_picture(config: SimConfig, seed: int, scenario: Scenario | None, t_s: float) -> np.ndarray:
    """The stacked RGB picture of every configured sensor at time t_s."""
    from ouster.sdk import core

    sim = YardSimulator(config, seed, scenario)
    panels = []
    for sid in sim.sensor_ids:
        scan = sim.render(sid, t_s=t_s)
        info = core.SensorInfo(sim.metadata[sid])

        def d(img, info=info):
            return core.destagger(info, np.ascontiguousarray(img))

        valid = float((scan.range_mm > 0).mean())
        head = f"{sid}  t={t_s:.1f}s  {scan.shape[0]}x{scan.shape[1]}  returns {100 * valid:.0f}%"
        panels.append(_panel(label_colours(d(scan.labels)), f"{head}  | labels"))
        panels.append(_panel(reflectivity_colours(d(scan.reflectivity)), f"{sid}  | reflectivity"))
        panels.append(_panel(range_colours(d(scan.range_mm)), f"{sid}  | range 0-40 m"))
    width = panels[0].shape[1]
    return np.concatenate(panels + [_legend(width)])


def save_picture(path: Path, config: SimConfig, seed: int, scenario: Scenario | None, t_s: float) -> Path:
    import cv2

    rgb = render_picture(config, seed, scenario, t_s)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), rgb[..., ::-1]):
        raise OSError(f"{path}: cannot write PNG")
    return path
