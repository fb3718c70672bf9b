"""Ray casting on an occupancy grid: sphere tracing on the distance field, exact near walls.

Rays are marched one after the other in compiled code (numba; measured in ``tandem bench``
against the numpy marcher it replaced). Each step a ray takes the larger
of two steps that cannot enter an obstacle: the one the Euclidean distance field proves safe, and
the one to the next cell boundary (exact grid traversal, Amanatides & Woo), which is what moves it
within a cell or two of an obstacle, where the safe step vanishes. The range
returned is therefore the exact distance to the boundary of the first occupied cell the ray
enters, up to float rounding, and no thin wall or clipped corner is ever skipped.

Safe step. The distance field D holds, per cell, the distance between that cell's centre and the
nearest obstacle cell's centre. A point p in a cell with centre c is at most √2/2 cells from c,
and every point of an obstacle cell is at most √2/2 cells from its centre o, so the distance from
p to any obstacle cell is at least |c − o| − √2 = D − √2 (in cells). Stepping that far cannot enter
an obstacle.

Everything is computed in the grid's own frame in cell units (u along columns, v along rows);
origins may lie off the map (rays are clipped to the map rectangle first). Off the map nothing is
an obstacle and unknown cells are not obstacles (as ``OccupancyGrid.occupied``).
"""

from __future__ import annotations

import math

import numpy as np

from tandem.common.compiled import F64, I64, VEC, VEC_READONLY, VOID, compiled
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid

_SQRT2 = float(np.sqrt(2.0))
_EPS = 1e-9  # cells: nudge onto the entered side of a boundary before floor()


def _prepare(
    grid: OccupancyGrid, origins: np.ndarray, angles: np.ndarray, max_range: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Validate and convert to grid-frame cell units: (u0, v0, du, dv, max_range_cells)."""
    angles = np.asarray(angles, dtype=float)
    if angles.ndim != 1:
        raise InputError(f"march_rays: angles must be 1-D, got shape {angles.shape}")
    origins = np.asarray(origins, dtype=float)
    if origins.shape == (2,):
        origins = np.broadcast_to(origins, (angles.shape[0], 2))
    if origins.shape != (angles.shape[0], 2):
        raise InputError(f"march_rays: origins must be (2,) or ({angles.shape[0]}, 2), got {origins.shape}")
    if not (np.isfinite(origins).all() and np.isfinite(angles).all()):
        raise InputError("march_rays: origins and angles must be finite")
    if not max_range > 0:  # also rejects NaN
        raise InputError(f"march_rays: max_range must be > 0, got {max_range}")
    x0, y0, yaw0 = grid.origin
    c, s = np.cos(yaw0), np.sin(yaw0)
    dx = origins[:, 0] - x0
    dy = origins[:, 1] - y0
    res = grid.resolution
    u0 = (c * dx + s * dy) / res
    v0 = (-s * dx + c * dy) / res
    local = angles - yaw0
    return u0, v0, np.cos(local), np.sin(local), float(max_range) / res


def _slab(u0: np.ndarray, v0: np.ndarray, du: np.ndarray, dv: np.ndarray, w: int, h: int):
    """Ray parameters (cells) where each ray enters and leaves the map rectangle [0,w]×[0,h]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tu1, tu2 = (0.0 - u0) / du, (w - u0) / du
        tv1, tv2 = (0.0 - v0) / dv, (h - v0) / dv
    tu_lo, tu_hi = np.minimum(tu1, tu2), np.maximum(tu1, tu2)
    tv_lo, tv_hi = np.minimum(tv1, tv2), np.maximum(tv1, tv2)
    # A ray parallel to an axis is inside that slab for all t (or never): ±inf, not NaN.
    for lo, hi, start, d, size in ((tu_lo, tu_hi, u0, du, w), (tv_lo, tv_hi, v0, dv, h)):
        parallel = np.flatnonzero(d == 0)
        if parallel.size:
            inside = (start[parallel] >= 0) & (start[parallel] <= size)
            lo[parallel] = np.where(inside, -np.inf, np.inf)
            hi[parallel] = np.where(inside, np.inf, -np.inf)
    return np.maximum(tu_lo, tv_lo), np.minimum(tu_hi, tv_hi)


_PAD = 3  # cells of border around the lookup table (a ray is never parked more than two cells off the map)
_OFF_MAP = -np.inf  # the border's safe step: below every cell's, so one test (< −1) finds hits and exits
_HIT = 0.0 - _SQRT2  # an obstacle cell's safe step (D = 0); every free cell's is D − √2 ≥ 1 − √2 > −1


def _lookup(grid: OccupancyGrid) -> tuple[np.ndarray, int]:
    """The safe step D − √2 per cell (cells), with a border of ``_OFF_MAP``, flat, and its row stride.

    One lookup answers every question a pass asks of the cell just past t: an obstacle (the
    value ``_HIT``)? off the map (the border)? how far is safe? — without bounds tests. Map cell
    (col, row) is at ``row · stride + col``; border columns close each row and border rows close
    the table, so the cells just off the map on any side land in the border (negative col or
    row too: numpy and Python count negative indices from the end). Cached with the grid.
    """
    cached = grid._cache.get("raycast_lookup")
    if cached is None:
        h, w = grid.cells.shape
        padded = np.full((h + 2 * _PAD, w + 2 * _PAD), _OFF_MAP)
        padded[:h, :w] = grid.distance_field / grid.resolution - _SQRT2
        table = padded.ravel()
        table.setflags(write=False)
        cached = grid._cache["raycast_lookup"] = (table, w + 2 * _PAD)
    return cached


def march_rays(grid: OccupancyGrid, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """Distance (m) along each ray to the first occupied cell's boundary.

    ``origins`` (2,) or (n, 2) and ``angles`` (n,) are in the map frame. Returns (n,): ``+inf``
    when no obstacle lies within ``max_range``, ``0`` when the origin is inside an obstacle.
    """
    u0, v0, du, dv, t_max = _prepare(grid, origins, angles, max_range)
    out = np.full(u0.shape[0], np.inf)
    if u0.shape[0] == 0:
        return out
    h, w = grid.cells.shape
    table, stride = _lookup(grid)
    t_in, t_out = _slab(u0, v0, du, dv, w, h)  # a start inside the map has t_in ≤ 0
    t_max = t_max * (1.0 + 1e-12) + _EPS  # a wall exactly at max_range still counts
    _march(u0, v0, du, dv, t_in, t_out, t_max, table, stride, grid.resolution, out)
    return out


@compiled(VOID(VEC, VEC, VEC, VEC, VEC, VEC, F64, VEC_READONLY, I64, F64, VEC), error_model="numpy")
def _march(u0: np.ndarray, v0: np.ndarray, du: np.ndarray, dv: np.ndarray, t_in: np.ndarray, t_out: np.ndarray,
           t_max: float, table: np.ndarray, stride: int, resolution: float, out: np.ndarray) -> None:
    """Every ray of ``march_rays``, one after the other, into ``out`` (m; left inf on a miss).

    Compiled without fast-math, so every float operation is the one written here, in this order:
    the ranges are bitwise those of the straightforward marcher tests/test_raycast.py keeps as the
    reference. Invariant: the ray is free up to t. Each step looks at the cell just past t (nudged
    along each axis's direction of travel, so a point on a boundary belongs to the cell being
    entered): an obstacle (``_HIT``) means the ray hit that cell's boundary at t; the border (off
    the map) or t past max_range, no return; otherwise it advances by the larger safe step, to the
    nearer next column / row boundary or the distance field's bound.
    """
    for r in range(u0.shape[0]):
        if not (t_in[r] <= t_out[r] and t_out[r] >= 0.0 and t_in[r] <= t_max):
            continue  # misses the map, or the map lies behind the ray or beyond max_range
        ahead_u = 1.0 if du[r] >= 0 else 0.0  # the next boundary: col + 1 or col
        ahead_v = 1.0 if dv[r] >= 0 else 0.0
        nudge_u, nudge_v = _EPS * (2.0 * ahead_u - 1.0), _EPS * (2.0 * ahead_v - 1.0)
        # t per cell of travel along each axis, signed as the axis' direction (so that
        # (boundary − position) · it is the distance with no abs)
        inv_du = (1.0 / abs(du[r]) if du[r] != 0 else np.inf) * (2.0 * ahead_u - 1.0)
        inv_dv = (1.0 / abs(dv[r]) if dv[r] != 0 else np.inf) * (2.0 * ahead_v - 1.0)
        park = min(t_out[r], t_max) + 1.0  # past max_range or just off the map: finished
        t = max(t_in[r], 0.0)  # rays from off the map start where they enter it
        while True:
            u, v = u0[r] + t * du[r], v0[r] + t * dv[r]
            col, row = math.floor(u + nudge_u), math.floor(v + nudge_v)
            safe = table[row * stride + col]
            if safe < -1.0 or t > t_max:
                if safe == _HIT and t <= t_max:
                    out[r] = t * resolution
                break
            t = min(t + max(safe, min((col + ahead_u - u) * inv_du, (row + ahead_v - v) * inv_dv)), park)


def march_rays_fixed_step(
    grid: OccupancyGrid, origins: np.ndarray, angles: np.ndarray, max_range: float, *, step: float
) -> np.ndarray:
    """Reference marcher: sample every ``step`` metres, report the first sample in an obstacle.

    The naive method (what many simulators do): cost grows with range / step, and the result is
    only good to one ``step`` (it overshoots the boundary and can skip clipped corners). Used as
    the brute-force reference in tests and the peer in benchmarks.
    """
    if not step > 0:
        raise InputError(f"march_rays_fixed_step: step must be > 0, got {step}")
    u0, v0, du, dv, t_max = _prepare(grid, origins, angles, max_range)
    res = grid.resolution
    h, w = grid.occupied.shape
    t = np.arange(0.0, t_max + step / res, step / res)  # (m,) cells
    col = np.floor(u0[:, None] + t * du[:, None]).astype(np.int64)
    row = np.floor(v0[:, None] + t * dv[:, None]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    hit = np.zeros(col.shape, dtype=bool)
    hit[inside] = grid.occupied[row[inside], col[inside]]
    hit &= t * res <= max_range
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), t[first] * res, np.inf)
