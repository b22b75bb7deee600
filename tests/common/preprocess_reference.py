"""A plain numpy + OpenCV implementation of the preprocessing, the reference that
tests/common/test_preprocess_regression.py compares the compiled hot path against.

Only the numeric steps: normals (forward and Scharr, tiled numpy + OpenCV), points and sensor range
(OpenCV accumulate), preprocess_ranges' order of operations and pack. Not used outside the tests.
"""

from __future__ import annotations

import cv2
import numpy as np

from forksense.lidar.geometry import PreprocessError, destagger

METHODS = ("forward", "scharr")
MAX_JUMP_M = 0.5  # range difference always accepted between neighbours of one surface
REL_JUMP = 0.1  # plus this fraction of the nearer range: a grazing ground plane steps ~r*0.0126/sin(a)


def surface_normals(
    xyz: np.ndarray,
    valid: np.ndarray,
    method: str = "forward",
    max_jump_m: float = MAX_JUMP_M,
    rel_jump: float = REL_JUMP,
    range_m: np.ndarray | None = None,
    viewpoint=(0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Normals (H, W, 3) float32 and their validity (H, W) bool for points xyz (H, W, 3).

    `range_m` (H, W) is the distance used for the depth-jump test (default |xyz - viewpoint|);
    `viewpoint` is where the sensor is, in xyz's frame.
    """
    if xyz.ndim != 3 or xyz.shape[2] != 3 or valid.shape != xyz.shape[:2]:
        raise PreprocessError(f"points {xyz.shape} and mask {valid.shape} must be (H, W, 3) and (H, W)")
    planar = np.ascontiguousarray(np.moveaxis(xyz, 2, 0), dtype=np.float32)
    ok = valid & np.isfinite(planar).all(axis=0)
    planar = np.where(ok, planar, 0).astype(np.float32)
    if range_m is None:
        vp = np.asarray(viewpoint, dtype=np.float32)[:, None, None]
        range_m = np.sqrt(((planar - vp) ** 2).sum(axis=0)) * ok
    n, nvalid = normals_planar(
        planar, ok, np.asarray(range_m, np.float32), method, max_jump_m, rel_jump, viewpoint
    )
    return np.ascontiguousarray(np.moveaxis(n, 0, 2)), nvalid


TILE_ROWS = 16  # rows per block: a block's ~25 intermediate planes stay in a core's L2 cache


def normals_planar(
    p: np.ndarray,
    valid: np.ndarray,
    range_m: np.ndarray,
    method: str = "forward",
    max_jump_m: float = MAX_JUMP_M,
    rel_jump: float = REL_JUMP,
    viewpoint=(0.0, 0.0, 0.0),
    rays: np.ndarray | None = None,
    tile_rows: int = TILE_ROWS,
) -> tuple[np.ndarray, np.ndarray]:
    """The hot-path form: p (3, H, W) float32, zero where not valid; returns ((3, H, W), (H, W)).

    `rays` (3, H, W), if given, are the viewing directions (sensor to point; any length), used
    instead of p - viewpoint to orient the normals (a sensor's lookup has them for free).
    Works in blocks of `tile_rows` rows plus one halo row each side: the same result as one block
    (each pixel only sees its 3x3 neighbourhood), about 8x faster on a 128 x 2048 scan here because the
    intermediates stay in cache.
    """
    if method not in METHODS:
        raise PreprocessError(f"unknown normals method {method!r}; known: {list(METHODS)}")
    if rays is None:
        rays = p - np.asarray(viewpoint, dtype=np.float32)[:, None, None]
    h = p.shape[1]
    n = np.empty(p.shape, np.float32)
    ok = np.empty(p.shape[1:], bool)
    for i0 in range(0, h, max(tile_rows, 1)):
        i1 = min(i0 + max(tile_rows, 1), h)
        a, b = max(i0 - 1, 0), min(i1 + 1, h)  # one halo row above and below
        block = (p[:, a:b], valid[a:b], range_m[a:b], rays[:, a:b])
        nb, okb = _normals_block(*block, method, max_jump_m, rel_jump)
        n[:, i0:i1] = nb[:, i0 - a : i1 - a]
        ok[i0:i1] = okb[i0 - a : i1 - a]
    return n, ok


def _normals_block(p, valid, range_m, rays, method, max_jump_m, rel_jump):
    if method == "forward":
        n, ok = _forward_normals(p, valid, range_m, max_jump_m, rel_jump)
    else:
        n, ok = _scharr_normals(p, valid, range_m, max_jump_m, rel_jump)
    _normalise_facing(n, ok, rays)
    return n, ok


def _edge_ok(r: np.ndarray, rn: np.ndarray, thr: np.ndarray, both: np.ndarray) -> np.ndarray:
    """Whether pixels and their neighbours (ranges r, rn) lie on one surface: |rn - r| <= thr."""
    return (cv2.absdiff(r, rn) <= thr) & both


def _forward_normals(p, valid, r, max_jump_m, rel_jump):
    """Un-normalised forward-difference normals; where a forward neighbour is unusable, the backward
    one in the same direction stands in (done sparsely: such pixels are the few on surface edges)."""
    _, h, w = p.shape
    thr = cv2.addWeighted(r, rel_jump, r, 0.0, max_jump_m)  # threshold of the edge's first pixel
    # eu[:, :, j] = P(u+1) - P(u) (column W-1 wraps to 0); the backward difference at j is eu[:, :, j-1].
    eu = np.empty(p.shape, np.float32)
    np.subtract(p[:, :, 1:], p[:, :, :-1], out=eu[:, :, :-1])
    np.subtract(p[:, :, 0], p[:, :, -1], out=eu[:, :, -1])
    fu = np.empty((h, w), bool)
    fu[:, :-1] = _edge_ok(r[:, :-1], r[:, 1:], thr[:, :-1], valid[:, 1:] & valid[:, :-1])
    fu[:, -1] = _edge_ok(r[:, -1:], r[:, :1], thr[:, -1:], valid[:, :1] & valid[:, -1:])[:, 0]
    # ev[:, i] = P(v+1) - P(v); the last row has no forward neighbour, the first no backward one.
    ev = np.empty(p.shape, np.float32)
    np.subtract(p[:, 1:], p[:, :-1], out=ev[:, :-1])
    ev[:, -1] = 0
    fv = np.zeros((h, w), bool)
    fv[:-1] = _edge_ok(r[:-1], r[1:], thr[:-1], valid[1:] & valid[:-1])
    n = _cross(eu, ev)
    ok = fu & fv
    bu = np.roll(fu, 1, axis=1)
    bv = np.zeros((h, w), bool)
    bv[1:] = fv[:-1]
    fix = ~ok & (fu | bu) & (fv | bv)
    rows, cols = np.nonzero(fix)
    if rows.size:
        # tangents of the fallback pixels: forward where usable, else the previous pixel's forward one
        tu = eu[:, rows, np.where(fu[rows, cols], cols, cols - 1)]  # cols - 1 = -1 wraps to W-1
        tv = ev[:, np.where(fv[rows, cols], rows, rows - 1), cols]
        n[:, rows, cols] = np.cross(tu, tv, axis=0)
        ok |= fix
    return n, ok


def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Planar cross product of (3, H, W) images; `out` may be `a` (its rows are read first)."""
    t = np.empty((4, *a.shape[1:]), np.float32)
    np.multiply(a[1], b[2], out=t[0])
    t[0] -= np.multiply(a[2], b[1], out=t[3])
    np.multiply(a[2], b[0], out=t[1])
    t[1] -= np.multiply(a[0], b[2], out=t[3])
    np.multiply(a[0], b[1], out=t[2])
    t[2] -= np.multiply(a[1], b[0], out=t[3])
    if out is None:
        return t[:3]
    out[...] = t[:3]
    return out


def _wrap_filter(img: np.ndarray, fn) -> np.ndarray:
    """Apply a 3x3 cv2 filter with the azimuth wrapping (columns) and replicated rows."""
    padded = cv2.copyMakeBorder(img, 0, 0, 1, 1, cv2.BORDER_WRAP)
    return fn(padded)[:, 1:-1]


def _scharr_normals(p, valid, r, max_jump_m, rel_jump):
    """-(dP/du x dP/dv) with Scharr derivatives; valid where the 3x3 patch is one surface."""
    du = np.stack([_wrap_filter(p[k], lambda a: cv2.Scharr(a, cv2.CV_32F, 1, 0)) for k in range(3)])
    dv = np.stack([_wrap_filter(p[k], lambda a: cv2.Scharr(a, cv2.CV_32F, 0, 1)) for k in range(3)])
    n = _cross(dv, du)  # = -(du x dv), the authors' sign; orientation is fixed afterwards anyway
    kernel = np.ones((3, 3), np.uint8)
    whole = _wrap_filter(valid.astype(np.uint8), lambda a: cv2.erode(a, kernel)).astype(bool)
    r_hi = _wrap_filter(r, lambda a: cv2.dilate(a, kernel))
    # Invalid pixels are excluded by `whole`; the nearest valid range bounds the threshold.
    thr = r * rel_jump + max_jump_m
    ok = whole & (r_hi - r <= thr) & (r - _wrap_filter(r, lambda a: cv2.erode(a, kernel)) <= thr)
    ok[0] = ok[-1] = False  # the top and bottom rows have no rows beyond them to differentiate
    return n, ok


def _normalise_facing(n: np.ndarray, ok: np.ndarray, rays: np.ndarray) -> None:
    """Scale n in place to unit length, facing against the rays (towards the sensor); 0 where not ok."""
    mag = cv2.magnitude(cv2.magnitude(n[0], n[1]), n[2])
    ok &= mag > 1e-10  # collinear neighbours (e.g. duplicated points) have no normal
    # facing = n . ray; the normal must point against the ray, so flip where facing > 0.
    facing = np.multiply(n[0], rays[0])
    cv2.accumulateProduct(n[1], rays[1], facing)
    cv2.accumulateProduct(n[2], rays[2], facing)
    np.negative(facing, out=facing)
    np.maximum(mag, 1e-30, out=mag)
    scale = np.divide(ok, mag, dtype=np.float32)
    np.copysign(scale, facing, out=scale)
    n *= scale


def _finite_ranges_m(range_mm):
    if np.issubdtype(range_mm.dtype, np.integer):
        r = range_mm.astype(np.float32)
        bad = int(np.count_nonzero(r < 0)) if np.issubdtype(range_mm.dtype, np.signedinteger) else 0
    else:
        r = np.asarray(range_mm, dtype=np.float32).copy()
        badmask = ~np.isfinite(r) | (r < 0)
        bad = int(np.count_nonzero(badmask))
        r[badmask] = 0
    if bad and np.issubdtype(range_mm.dtype, np.integer):
        r[r < 0] = 0
    r *= np.float32(0.001)
    return r, bad


def points(geo, range_m, valid):
    mask = valid.view(np.uint8)
    out = np.zeros((3, geo.height, geo.width), dtype=np.float32)
    for k in range(3):
        cv2.accumulateProduct(geo.direction[k], range_m, out[k])
        cv2.accumulate(geo.offset[k], out[k], mask)
    return out


def sensor_range(geo, range_m, valid):
    mask = valid.view(np.uint8)
    r2 = cv2.multiply(range_m, range_m)
    cv2.accumulateProduct(2.0 * geo.ray_dot_offset, range_m, r2)
    cv2.accumulate(geo.offset_sq, r2, mask)
    out = np.zeros_like(r2)
    cv2.copyTo(np.sqrt(r2, out=r2), mask, out)
    return out


def preprocess_ranges(
    range_mm, reflectivity, geo, normals="forward", max_jump_m=MAX_JUMP_M, rel_jump=REL_JUMP, staggered=True
):
    """Returns a dict of the Preprocessed fields, computed by this reference."""
    from ouster.sdk import core

    def order(img):
        if not staggered:
            return np.asarray(img)
        if geo._sdk_info is not None:
            return core.destagger(geo._sdk_info, np.ascontiguousarray(img))
        return destagger(img, geo.pixel_shift_by_row)  # the pixel-shift gather (no SDK info)

    r_m, bad = _finite_ranges_m(order(range_mm))
    valid = r_m > 0
    xyz = points(geo, r_m, valid)
    rng = sensor_range(geo, r_m, valid)
    refl = order(reflectivity).astype(np.float32)
    refl *= valid
    n, nvalid = normals_planar(
        xyz, valid, rng, normals, max_jump_m, rel_jump, geo.sensor_origin, geo.direction
    )
    return dict(
        x=xyz[0],
        y=xyz[1],
        z=xyz[2],
        range=rng,
        reflectivity=refl,
        nx=n[0],
        ny=n[1],
        nz=n[2],
        valid=valid,
        invalid_returns=bad,
        normal_valid=nvalid,
    )


def pack(p, spec):
    out = np.empty((len(spec.channels), spec.height, spec.width), dtype=np.float32)
    validf = p.valid.astype(np.float32)
    for i, name in enumerate(spec.channels):
        scale = 1.0 / spec.std[i]
        if name == "reflectivity":
            scale /= spec.reflectivity_scale
        cv2.addWeighted(getattr(p, name), scale, validf, -spec.mean[i] / spec.std[i], 0.0, dst=out[i])
    return out
