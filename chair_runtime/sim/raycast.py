"""Ray casting on an occupancy grid: sphere tracing on the distance field, exact near walls.

Every ray is marched at once (numpy, no Python loop over rays). Each pass a ray takes the larger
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

import numpy as np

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
    # A ray parallel to an axis is inside that slab for all t (or never): ±inf, not NaN.
    inside_u = (u0 >= 0) & (u0 <= w)
    inside_v = (v0 >= 0) & (v0 <= h)
    par_u, par_v = du == 0, dv == 0
    tu_lo = np.where(par_u, np.where(inside_u, -np.inf, np.inf), np.minimum(tu1, tu2))
    tu_hi = np.where(par_u, np.where(inside_u, np.inf, -np.inf), np.maximum(tu1, tu2))
    tv_lo = np.where(par_v, np.where(inside_v, -np.inf, np.inf), np.minimum(tv1, tv2))
    tv_hi = np.where(par_v, np.where(inside_v, np.inf, -np.inf), np.maximum(tv1, tv2))
    return np.maximum(tu_lo, tv_lo), np.minimum(tu_hi, tv_hi)


def march_rays(grid: OccupancyGrid, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """Distance (m) along each ray to the first occupied cell's boundary.

    ``origins`` (2,) or (n, 2) and ``angles`` (n,) are in the map frame. Returns (n,): ``+inf``
    when no obstacle lies within ``max_range``, ``0`` when the origin is inside an obstacle.
    """
    u0, v0, du, dv, t_max = _prepare(grid, origins, angles, max_range)
    n = u0.shape[0]
    out = np.full(n, np.inf)
    if n == 0:
        return out
    h, w = grid.cells.shape
    # One lookup answers both questions: D is 0 exactly on obstacle cells (the distance to the
    # nearest obstacle centre), so "hit" is D == 0 and the safe step is D − √2; inf on an empty map.
    dist_cells = grid.distance_field / grid.resolution

    t_in, t_out = _slab(u0, v0, du, dv, w, h)  # a start inside the map has t_in ≤ 0
    t = np.maximum(t_in, 0.0)  # rays from off the map start where they enter it
    ahead_u, ahead_v = (du >= 0).astype(float), (dv >= 0).astype(float)  # next boundary: col + 1 or col
    with np.errstate(divide="ignore"):
        inv_du = np.where(du != 0, 1.0 / np.abs(du), np.inf)  # t between column boundaries
        inv_dv = np.where(dv != 0, 1.0 / np.abs(dv), np.inf)

    idx = np.flatnonzero(t_in <= t_out)  # the others miss the map altogether
    if idx.size == 0:
        return out
    t = t[idx]
    nudge_u, nudge_v = _EPS * (2.0 * ahead_u - 1.0), _EPS * (2.0 * ahead_v - 1.0)
    rays = np.stack([u0, v0, du, dv, nudge_u, nudge_v, ahead_u, ahead_v, inv_du, inv_dv])[:, idx]
    t_max = t_max * (1.0 + 1e-12) + _EPS  # a wall exactly at max_range still counts
    t_dead = min(t_max, float(t_out[idx].max())) + 1.0  # finite: parks finished rays off range
    # Invariant: the ray is free up to t. Each pass looks at the cell the ray is in just past t
    # (nudged along each axis's direction of travel, so a point on a boundary belongs to the
    # cell being entered); if it is occupied the ray hit that cell's boundary at t.
    while True:
        u = rays[0] + t * rays[2]
        v = rays[1] + t * rays[3]
        col = np.floor(u + rays[4]).astype(np.int64)
        row = np.floor(v + rays[5]).astype(np.int64)
        # Leaving the map (the cell just past t is off it) or passing max_range ends a ray; seen
        # as unsigned, a negative index is huge, so one comparison per axis tests both sides.
        alive = (t <= t_max) & (col.view(np.uint64) < w) & (row.view(np.uint64) < h)
        if not alive.all():
            idx, t, u, v, col, row = (a[alive] for a in (idx, t, u, v, col, row))
            rays = rays[:, alive]
            if idx.size == 0:
                return out
        d = dist_cells[row, col]
        hit = d == 0.0
        out[idx[hit]] = t[hit] * grid.resolution
        # Advance by the larger safe step: to the nearer next column / row boundary (the current
        # cell is free), or the distance field's bound.
        to_boundary = np.minimum(np.abs(col + rays[6] - u) * rays[8], np.abs(row + rays[7] - v) * rays[9])
        safe = d - _SQRT2
        t = np.minimum(t + np.maximum(safe, to_boundary), t_dead)
        t[hit] = t_dead  # finished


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
