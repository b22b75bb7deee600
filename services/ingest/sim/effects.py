"""Image-space sensor effects of a simulated frame: mixed pixels at depth edges, dust and rain specks.

Both work on the staggered images of one frame (dict of range_m float32, reflectivity, signal, labels,
instances; 0 = no return), in place, with the frame's generator; constants from calibration.yaml.

- Mixed pixels: where two neighbouring columns of a row (neighbouring azimuths of one beam) differ in
  range by more than min_gap_m, the beam of the farther pixel also grazed the nearer edge: with p_mix it
  returns a range in between (the "veil" behind edges; on no surface, so labelled 0, unlabeled, which
  training and evaluation ignore), with p_drop nothing.
- Specks: isolated returns in the air (dust; raindrops in rainy yards), log-uniform in range, mostly
  near the sensor, reading low; they replace a pixel's return where nearer, labelled 0 (unlabeled).
"""

from __future__ import annotations

import numpy as np

from services.ingest.sim.materials import calibration


def edge_effects(img: dict[str, np.ndarray], rng: np.random.Generator) -> None:
    cfg = calibration()["mixed_pixels"]
    r = img["range_m"]
    a, b = r[:, :-1], r[:, 1:]
    edge = (a > 0) & (b > 0) & (np.abs(a - b) > np.float32(cfg["min_gap_m"]))
    rows, cols = np.nonzero(edge)
    if rows.size == 0:
        return
    far_is_right = b[rows, cols] > a[rows, cols]
    far_c = np.where(far_is_right, cols + 1, cols)
    near_c = np.where(far_is_right, cols, cols + 1)
    u = rng.random(rows.size)
    mix = u < cfg["p_mix"]
    drop = (u >= cfg["p_mix"]) & (u < cfg["p_mix"] + cfg["p_drop"])
    fr, fc, nc = rows[mix], far_c[mix], near_c[mix]
    near, far = r[fr, nc], r[fr, fc]
    r[fr, fc] = near + rng.random(fr.size).astype(np.float32) * (far - near)
    refl = img["reflectivity"]
    lo, hi = (float(v) for v in calibration()["reflectivity"]["mixed_fill"])
    darker = np.minimum(refl[fr, fc], refl[fr, nc]).astype(np.float32)
    fill = lo + (hi - lo) * rng.random(fr.size).astype(np.float32)
    refl[fr, fc] = np.clip(np.rint(darker * fill), 1, 255).astype(np.uint8)  # neither surface fills it
    img["labels"][fr, fc] = 0  # on no surface: unlabeled (ignored in training and evaluation)
    img["instances"][fr, fc] = 0
    dr, dc = rows[drop], far_c[drop]
    for key in img:
        img[key][dr, dc] = 0


def specks(img: dict[str, np.ndarray], rng: np.random.Generator, rain: bool) -> None:
    cfg = calibration()["specks"]
    r = img["range_m"].reshape(-1)
    p = float(cfg["dust_p"]) + (float(cfg["rain_p"]) if rain else 0.0)
    k = int(rng.binomial(r.size, p))
    if k == 0:
        return
    pix = rng.integers(0, r.size, k)
    lo, hi = (float(v) for v in cfg["range_m"])
    dist = (lo * (hi / lo) ** rng.random(k)).astype(np.float32)
    nearer = (r[pix] == 0) | (dist < r[pix])
    pix, dist = pix[nearer], dist[nearer]
    r[pix] = dist
    lo_r, hi_r = (int(v) for v in cfg["reflectivity"])
    img["reflectivity"].reshape(-1)[pix] = rng.integers(lo_r, hi_r + 1, pix.size)
    img["signal"].reshape(-1)[pix] = 5
    img["labels"].reshape(-1)[pix] = 0
    img["instances"].reshape(-1)[pix] = 0
