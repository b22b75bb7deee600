"""The geometric guard: one sensor's Frame (vehicle-frame points + validity) -> what stands in the way.

Pure: no I/O, no clock, no globals; numba kernels over numpy arrays. `scan(xyz, valid, mount, settings)`
runs once per Frame (10 Hz per sensor) and gives a `GuardScan`:

- the ground, per cell of a polar grid about the sensor (`settings.sectors` azimuth sectors x `bin_m`
  range bins up to `range_m`): walking outwards along each sector from the truck's own ground (z = 0,
  under the truck), a cell whose lowest return lies within `ground_tolerance_m + max_slope x (distance
  since the last ground cell)` of the last ground height is ground, and the ground follows it. So the
  ground may climb or fall by `max_slope` per metre (truck pitch, yard slopes, ramps) but not step; a cell
  whose lowest return is higher is raised (something stands on it), lower by more than
  `obstacle_height_m` (+ the slope allowance) is a drop (a dock edge, a pit);
- obstacle points: returns at least `obstacle_height_m` above their cell's ground (and at most
  `max_height_m` above it: overhead structure the truck passes under is not in its way);
- hazard cells: drop cells, and runs of at least `missing_run_m` of cells without any return inside the
  ground band the mount must see (`ground_range_m` x `ground_azimuth_deg`), unless something raised
  nearer in that sector casts the shadow. Missing ground where ground is expected is an obstacle;
- blind: the ground band's azimuths in `blind_groups` groups; a group in which fewer than
  `min_seen_fraction` of the sectors have any return up to the band's far edge (ground, obstacle, a wall)
  means the sensor is blind or blocked there (mud, a bag over it, a failed laser): never "clear".

Returns inside a `self_mask` box (the truck's body, mast, forks, load) are dropped first. Labels never
reach this module: services/safety/policy.py adds what the network says on top, and only to restrict.
The polar grid follows the sensor's own rays, so its cells are as wide as a beam's footprint spreads:
`bin_m` must stay above the ring spacing at the band's far edge (tests/safety/test_safety_guard.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from services.safety.config import GuardMount, GuardSettings

# An obstacle return counts only where a neighbouring pixel (8-neighbourhood of the destaggered image)
# is an obstacle return too, within this distance: a lone return in the air (dust, a raindrop) is no
# obstacle, while anything a truck must stop for covers several pixels at the guard's ranges (columns
# 3 cm and rows 12 cm apart at 10 m on an OS0-128 at 2048 columns).
SPECK_GAP_M = 0.3
_NEIGHBOURS = tuple((dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc)

EMPTY, GROUND, RAISED, DROP = 0, 1, 2, 3  # cell states


@dataclass(frozen=True)
class GuardScan:
    obstacle_xy: np.ndarray  # N x 2 float64, vehicle frame: returns standing above the local ground
    hazard_xy: np.ndarray  # M x 2 float64: centres of drop cells and missing-ground cells
    blind_groups: tuple[int, ...]  # indices of the ground band's azimuth groups that see too little
    returns: int  # returns used (valid, finite, outside the self mask, within range_m)
    ground_cells: int

    @property
    def blind(self) -> bool:
        return bool(self.blind_groups)


@numba.njit(cache=True, nogil=True)
def _bin(
    xyz: np.ndarray,
    valid: np.ndarray,
    ox: float,
    oy: float,
    masks: np.ndarray,
    n_sec: int,
    bin_m: float,
    n_bins: int,
    cell: np.ndarray,
    minz: np.ndarray,
    count: np.ndarray,
) -> int:
    """Cell index of every usable return (-1 otherwise); per cell the lowest z and the count."""
    h, w = valid.shape
    r_max = n_bins * bin_m
    scale = n_sec / (2.0 * math.pi)
    used = 0
    for i in range(h):
        for j in range(w):
            k = i * w + j
            cell[k] = -1
            if valid[i, j] == 0:
                continue
            x, y, z = float(xyz[0, i, j]), float(xyz[1, i, j]), float(xyz[2, i, j])  # float64 throughout
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
                continue
            dx, dy = x - ox, y - oy
            r = math.sqrt(dx * dx + dy * dy)
            if r >= r_max:
                continue
            masked = False
            for m in range(masks.shape[0]):
                b = masks[m]
                if b[0] <= x <= b[1] and b[2] <= y <= b[3] and b[4] <= z <= b[5]:
                    masked = True
                    break
            if masked:
                continue
            s = int((math.atan2(dy, dx) + math.pi) * scale)
            s = min(max(s, 0), n_sec - 1)
            c = s * n_bins + int(r / bin_m)
            cell[k] = c
            count[c] += 1
            if z < minz[c]:
                minz[c] = z
            used += 1
    return used


@numba.njit(cache=True, nogil=True)
def _ground(
    minz: np.ndarray,
    count: np.ndarray,
    n_sec: int,
    n_bins: int,
    bin_m: float,
    tol: float,
    drop: float,
    max_slope: float,
    ground: np.ndarray,
    state: np.ndarray,
) -> int:
    """Walk each sector outwards from the truck's ground (z = 0): ground height and state per cell. Up
    by more than tol (+ slope): raised; down by more than drop (+ slope): a drop; else ground."""
    found = 0
    for s in range(n_sec):
        g, r_last = 0.0, 0.0
        for b in range(n_bins):
            c = s * n_bins + b
            r = (b + 0.5) * bin_m
            ground[c] = g
            if count[c] == 0:
                state[c] = EMPTY
                continue
            climb = max_slope * (r - r_last)
            dz = minz[c] - g
            if dz > tol + climb:
                state[c] = RAISED
            elif dz < -(drop + climb):
                state[c] = DROP
            else:
                state[c] = GROUND
                g, r_last = minz[c], r
                ground[c] = g
                found += 1
    return found


@numba.njit(cache=True, nogil=True)
def _obstacles(
    xyz: np.ndarray, cell: np.ndarray, ground: np.ndarray, low: float, high: float, flags: np.ndarray
) -> int:
    """flags[k] = 1 for a return between low and high above its cell's ground."""
    w = xyz.shape[2]
    n = 0
    for k in range(cell.shape[0]):
        flags[k] = 0
        c = cell[k]
        if c < 0:
            continue
        hgt = float(xyz[2, k // w, k % w]) - ground[c]
        if low <= hgt <= high:
            flags[k] = 1
            n += 1
    return n


def _band(mount: GuardMount, settings: GuardSettings, n_bins: int) -> tuple[np.ndarray, int, int]:
    """(sector indices of the ground band's azimuths, first bin, last bin + 1)."""
    n_sec = settings.sectors
    lo, hi = mount.ground_azimuth_deg
    centres = np.degrees((np.arange(n_sec) + 0.5) * (2 * math.pi / n_sec) - math.pi)
    inside = ((centres - lo) % 360.0) <= (hi - lo)
    b0 = min(int(math.ceil(mount.ground_range_m[0] / settings.bin_m)), n_bins)
    b1 = min(int(mount.ground_range_m[1] / settings.bin_m), n_bins)
    return np.flatnonzero(inside), b0, b1


def _hazards(state: np.ndarray, sectors: np.ndarray, b0: int, b1: int, settings: GuardSettings) -> np.ndarray:
    """Cells (sector x bin) that are drops, or part of a run of missing ground not in a shadow."""
    grid = state.reshape(settings.sectors, -1)
    hazard = grid == DROP
    run = max(1, int(math.ceil(settings.missing_run_m / settings.bin_m)))
    # behind something raised, or beyond a drop, no ground return is expected in that sector; a sector
    # the edge of a shadow only grazes may hold no return of the thing that casts it: one sector more
    shadow = np.maximum.accumulate((grid == RAISED) | (grid == DROP), axis=1)
    shadow = shadow | np.roll(shadow, 1, axis=0) | np.roll(shadow, -1, axis=0)
    missing = (grid[sectors, b0:b1] == EMPTY) & ~shadow[sectors, b0:b1]
    if missing.shape[1] >= run:  # a cell in a window of `run` missing cells
        windows = np.lib.stride_tricks.sliding_window_view(missing, run, axis=1).all(axis=2)
        spread = np.zeros_like(missing)
        for offset in range(run):
            spread[:, offset : offset + windows.shape[1]] |= windows
        hazard[sectors, b0:b1] |= spread
    return np.flatnonzero(hazard.ravel())


def _blind(count: np.ndarray, sectors: np.ndarray, b1: int, settings: GuardSettings) -> tuple[int, ...]:
    seen = count.reshape(settings.sectors, -1)[sectors, :b1].any(axis=1)
    groups = np.array_split(seen, min(settings.blind_groups, max(1, seen.size)))
    return tuple(i for i, g in enumerate(groups) if g.size == 0 or g.mean() < settings.min_seen_fraction)


def _cell_centres(cells: np.ndarray, mount: GuardMount, settings: GuardSettings, n_bins: int) -> np.ndarray:
    s, b = np.divmod(cells, n_bins)
    a = (s + 0.5) * (2 * math.pi / settings.sectors) - math.pi
    r = (b + 0.5) * settings.bin_m
    ox, oy = mount.origin_xy_m
    return np.stack([ox + r * np.cos(a), oy + r * np.sin(a)], axis=1)


def drop_isolated(flags: np.ndarray, xyz: np.ndarray, h: int, w: int) -> np.ndarray:
    """`flags` (H*W, nonzero = obstacle return) without the returns that have no flagged neighbour within
    SPECK_GAP_M (columns wrap: azimuth is a circle; rows do not)."""
    idx = np.flatnonzero(flags)
    flat = xyz.reshape(3, -1)
    keep = np.zeros(idx.size, bool)
    rows, cols = np.divmod(idx, w)
    for dr, dc in _NEIGHBOURS:
        rr, cc = rows + dr, (cols + dc) % w
        inside = (rr >= 0) & (rr < h)
        nb = np.where(inside, rr * w + cc, idx)
        gap = flat[:, nb] - flat[:, idx]
        keep |= inside & (flags[nb] != 0) & (np.einsum("ij,ij->j", gap, gap) < SPECK_GAP_M**2)
    out = np.zeros_like(flags)
    out[idx[keep]] = flags[idx[keep]]
    return out


def scan(
    xyz: np.ndarray, valid: np.ndarray, mount: GuardMount, settings: GuardSettings, max_height_m: float
) -> GuardScan:
    """One Frame: xyz float32 3 x H x W (vehicle frame), valid uint8 H x W (0 = no return)."""
    h, w = valid.shape
    if xyz.shape != (3, h, w):
        raise ValueError(f"xyz {xyz.shape} does not match valid {valid.shape}")
    n_sec = settings.sectors
    n_bins = max(1, int(math.ceil(settings.range_m / settings.bin_m)))
    masks = np.array(mount.self_mask, np.float64).reshape(-1, 6)
    cell = np.empty(h * w, np.int64)
    minz = np.full(n_sec * n_bins, np.inf)
    count = np.zeros(n_sec * n_bins, np.int32)
    ox, oy = mount.origin_xy_m
    xyz32 = np.ascontiguousarray(xyz, np.float32)
    used = _bin(
        xyz32,
        np.ascontiguousarray(valid, np.uint8),
        ox,
        oy,
        masks,
        n_sec,
        settings.bin_m,
        n_bins,
        cell,
        minz,
        count,
    )
    ground = np.zeros(n_sec * n_bins)
    state = np.zeros(n_sec * n_bins, np.uint8)
    found = _ground(
        minz,
        count,
        n_sec,
        n_bins,
        settings.bin_m,
        settings.ground_tolerance_m,
        settings.obstacle_height_m,
        settings.max_slope,
        ground,
        state,
    )
    flags = np.empty(h * w, np.uint8)
    _obstacles(xyz32, cell, ground, settings.obstacle_height_m, max_height_m, flags)
    flags = drop_isolated(flags, xyz32, h, w)
    hit = np.flatnonzero(flags)
    flat = xyz32.reshape(3, -1)
    obstacle_xy = np.stack([flat[0, hit], flat[1, hit]], axis=1).astype(np.float64)
    sectors, b0, b1 = _band(mount, settings, n_bins)
    hazards = _hazards(state, sectors, b0, b1, settings)
    return GuardScan(
        obstacle_xy,
        _cell_centres(hazards, mount, settings, n_bins),
        _blind(count, sectors, b1, settings),
        int(used),
        int(found),
    )


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels now, not on the first scan."""
    mount = GuardMount(origin_xy_m=(0.0, 0.0))
    scan(np.zeros((3, 2, 4), np.float32), np.zeros((2, 4), np.uint8), mount, GuardSettings(), 2.5)
