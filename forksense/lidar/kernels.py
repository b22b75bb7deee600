"""Compiled (numba) per-pixel kernels of the preprocessing hot path, one pass over the scan each.

`scan_kernel` does destagger + metres + non-finite masking + vehicle-frame points + sensor range +
forward-difference normals in one row-lagged sweep (row i's normals are computed right after row i+1's
points, so every neighbour is still in cache); `forward_normals` is the same normals on given points;
`pack_kernel` writes the normalised model input. They compute exactly what the numpy + OpenCV steps
they replace compute (tests/common/test_preprocess_regression.py compares them against that code), in
float32, on one thread (no parallel=True: the service owns one core per sensor).

cache=True keeps the compiled code under __pycache__, so only the first start after an install compiles
(a few seconds); `warm_up()` compiles up front so the first scan is not late.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

# Arrays of whatever dtype the caller passes: numba compiles one version per dtype combination.
_A = npt.NDArray[Any]
_Float = float | np.floating[Any]  # numba passes float32 scalars between kernels
_Count = int | np.int64
_JIT = njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
_F0 = np.float32(0.0)


@_JIT
def _edges_u(r: _A, valid: _A, i: int, rel: _Float, jump: _Float, fu: _A) -> None:
    """fu[i, j]: pixel j and its right neighbour (the azimuth wraps) are one surface.

    Branch-free (& not `and`): the masks are noisy, a branch per pixel costs more than the test.
    """
    w = valid.shape[1]
    for j in range(w):
        jn = j + 1 if j + 1 < w else 0
        near = abs(r[i, jn] - r[i, j]) <= r[i, j] * rel + jump
        fu[i, j] = valid[i, j] & valid[i, jn] & near


@_JIT
def _edges_v(r: _A, valid: _A, i: int, rel: _Float, jump: _Float, fv: _A) -> None:
    """fv[i, j]: pixel (i, j) and the one below are one surface; the last row has none below."""
    h, w = valid.shape
    if i + 1 >= h:
        for j in range(w):
            fv[i, j] = False
        return
    for j in range(w):
        near = abs(r[i + 1, j] - r[i, j]) <= r[i, j] * rel + jump
        fv[i, j] = valid[i, j] & valid[i + 1, j] & near


@_JIT
def _normal_at(
    p: _A, rays: _A, i: int, j: int, ju: int, jn: int, iv: int, ivn: int, good: bool, n: _A, ok: _A
) -> None:
    """n[:, i, j] = unit (P(i, jn) - P(i, ju)) x (P(ivn, j) - P(iv, j)), facing the ray; 0 if not good."""
    a0 = p[0, i, jn] - p[0, i, ju]
    a1 = p[1, i, jn] - p[1, i, ju]
    a2 = p[2, i, jn] - p[2, i, ju]
    b0 = p[0, ivn, j] - p[0, iv, j]
    b1 = p[1, ivn, j] - p[1, iv, j]
    b2 = p[2, ivn, j] - p[2, iv, j]
    c0 = a1 * b2 - a2 * b1
    c1 = a2 * b0 - a0 * b2
    c2 = a0 * b1 - a1 * b0
    mag = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    good = good & (mag > 1e-10)  # collinear neighbours (duplicated points) have no normal
    facing = -(c0 * rays[0, i, j] + c1 * rays[1, i, j] + c2 * rays[2, i, j])
    s = np.float32(1.0) / max(mag, np.float32(1e-30))
    s = s if good else _F0
    s = np.float32(math.copysign(s, facing))  # point against the ray: towards the sensor
    ok[i, j] = good
    n[0, i, j] = c0 * s
    n[1, i, j] = c1 * s
    n[2, i, j] = c2 * s


@_JIT
def _normals_row(p: _A, rays: _A, fu: _A, fv: _A, i: int, n: _A, ok: _A) -> None:
    """Forward normals of row i, unit length, facing the rays; no-normal pixels get 0.

    First every pixel with its forward neighbours (no branches: the loop vectorises), then the few
    pixels where a forward neighbour is unusable but the backward one in that direction is.
    """
    h, w = fu.shape
    up, down = max(i - 1, 0), min(i + 1, h - 1)
    for j in range(w - 1):
        _normal_at(p, rays, i, j, j, j + 1, i, down, fu[i, j] & fv[i, j], n, ok)
    _normal_at(p, rays, i, w - 1, w - 1, 0, i, down, fu[i, w - 1] & fv[i, w - 1], n, ok)  # the wrap
    for j in range(w):
        u, v = fu[i, j], fv[i, j]
        jb = j - 1 if j > 0 else w - 1
        if not (u & v) and (u | fu[i, jb]) & (v | (fv[up, j] & (i > 0))):
            ju = j if u else jb  # the pixels whose forward difference stands in
            iv = i if v else up
            _normal_at(p, rays, i, j, ju, ju + 1 if ju + 1 < w else 0, iv, iv + 1, True, n, ok)


@_JIT
def forward_normals(p: _A, valid: _A, r: _A, rays: _A, rel: _Float, jump: _Float, n: _A, ok: _A) -> None:
    """Forward normals of a whole (3, H, W) point image into n (3, H, W) and ok (H, W)."""
    rel32, jump32 = np.float32(rel), np.float32(jump)
    fu = np.empty(valid.shape, np.bool_)
    fv = np.empty(valid.shape, np.bool_)
    for i in range(valid.shape[0]):
        _edges_u(r, valid, i, rel32, jump32, fu)
        _edges_v(r, valid, i, rel32, jump32, fv)
    for i in range(valid.shape[0]):
        _normals_row(p, rays, fu, fv, i, n, ok)


@_JIT
def _points_run(
    src_r: _A, src_refl: _A, k0: int, d: _A, o: _A, t: _A, i: int, j0: int, j1: int,
    xyz: _A, rng: _A, refl: _A, valid: _A,
) -> _Count:  # fmt: skip
    """Pixels j0..j1-1 of row i from the contiguous source run starting at flat index k0.

    mm -> m, non-finite/negative masked, points, sensor range, reflectivity. Branch-free (selects
    and 0/1 factors: the no-return pattern is noisy) and contiguous, so the loop vectorises.
    """
    bad: _Count = 0
    mm = np.float32(0.001)
    t0, t1, t2 = t[0], t[1], t[2]
    for j in range(j0, j1):
        k = k0 + j - j0
        v = np.float32(src_r[k])
        usable = (v >= 0) & (v - v == 0)  # NaN, inf, negative: counted and treated as no return
        bad += np.int64(not usable)
        rm = (v if usable else _F0) * mm
        hit = rm > 0
        m = np.float32(hit)
        valid[i, j] = hit
        refl[i, j] = np.float32(src_refl[k]) * m
        xyz[0, i, j] = d[0, i, j] * rm + o[0, i, j] * m
        xyz[1, i, j] = d[1, i, j] * rm + o[1, i, j] * m
        xyz[2, i, j] = d[2, i, j] * rm + o[2, i, j] * m
        q0 = d[0, i, j] * rm + (o[0, i, j] - t0)  # sensor origin to point, in vehicle axes
        q1 = d[1, i, j] * rm + (o[1, i, j] - t1)
        q2 = d[2, i, j] * rm + (o[2, i, j] - t2)
        rng[i, j] = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2) * m
    return bad


@_JIT
def _points_row(
    src_r: _A, src_refl: _A, shifts: _A, d: _A, o: _A, t: _A, i: int, xyz: _A, rng: _A, refl: _A, valid: _A
) -> _Count:
    """Row i destaggered: out[i, j] = src[i, (j - shift) mod W], i.e. two contiguous runs."""
    w = valid.shape[1]
    s = shifts[i] % w
    base = i * w
    bad = _points_run(src_r, src_refl, base + w - s, d, o, t, i, 0, s, xyz, rng, refl, valid)
    return bad + _points_run(src_r, src_refl, base, d, o, t, i, s, w, xyz, rng, refl, valid)


@_JIT
def scan_kernel(
    src_r: _A, src_refl: _A, shifts: _A, d: _A, o: _A, t: _A, normals: bool, rel: _Float, jump: _Float,
    xyz: _A, rng: _A, refl: _A, valid: _A, n: _A, ok: _A,
) -> _Count:  # fmt: skip
    """The whole range-image path in one sweep; returns the count of non-finite/negative ranges.

    src_r / src_refl: flat images (H*W) in sensor order; shifts (H,): each row's destagger shift
    (0 for images already destaggered); d, o (3, H, W): vehicle-frame rays and beam origins;
    t (3,): the sensor origin.
    normals=False leaves n and ok untouched (the Scharr variant runs separately).
    """
    h = valid.shape[0]
    rel32, jump32 = np.float32(rel), np.float32(jump)
    fu = np.empty(valid.shape, np.bool_)
    fv = np.empty(valid.shape, np.bool_)
    bad: _Count = 0
    for i in range(h + 1):
        if i < h:
            bad += _points_row(src_r, src_refl, shifts, d, o, t, i, xyz, rng, refl, valid)
        if normals and i < h:
            _edges_u(rng, valid, i, rel32, jump32, fu)
        if normals and i > 0:  # rows i-2..i are done: row i-1's edges, then its normals
            _edges_v(rng, valid, i - 1, rel32, jump32, fv)
            _normals_row(xyz, d, fu, fv, i - 1, n, ok)
    return bad


@_JIT
def pack_kernel(planes: tuple[_A, ...], valid: _A, scale: _A, offset: _A, out: _A) -> None:
    """out[c] = planes[c] * scale[c] + offset[c] * valid (planes are 0 where not valid, so 0 there)."""
    h, w = valid.shape
    for c in range(len(planes)):
        src = planes[c]
        a, b = scale[c], offset[c]
        for i in range(h):
            for j in range(w):
                out[c, i, j] = src[i, j] * a + (b if valid[i, j] else _F0)


def warm_up(channels: int = 8) -> None:
    """Compile (or load from the cache) the kernels for the dtypes the services use and a model
    input of `channels` planes, so that the first scan is not late (~5 s cold, ~0.2 s cached)."""
    h, w = 3, 4
    f3 = np.zeros((3, h, w), np.float32)
    f = np.zeros((h, w), np.float32)
    b = np.zeros((h, w), bool)
    idx = np.zeros(h, np.int64)
    n3, ok = np.zeros_like(f3), np.zeros_like(b)
    for rdt in (np.uint32, np.float32):
        r = np.zeros(h * w, rdt)
        scan_kernel(r, np.zeros(h * w, np.uint8), idx, f3, f3, np.zeros(3, np.float32), True, 0.1, 0.5,
                    f3.copy(), f.copy(), f.copy(), b.copy(), n3, ok)  # fmt: skip
    forward_normals(f3, b, f, f3, 0.1, 0.5, n3, ok)
    c = max(int(channels), 1)
    planes = tuple(f for _ in range(c))
    pack_kernel(planes, b, np.ones(c, np.float32), np.zeros(c, np.float32), np.zeros((c, h, w), np.float32))
