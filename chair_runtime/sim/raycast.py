"""Ray casting on an occupancy grid: sphere tracing on the distance field, exact near walls.

Rays are marched together (numpy, one pass for all of them; the last few, for which numpy's
per-call cost outweighs their arithmetic, finish in plain Python with the same float operations,
so the result does not depend on how a ray was marched). Each pass a ray takes the larger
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
_SCALAR_TAIL = 24  # rays left in a pass below which a plain Python loop is cheaper than numpy's calls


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
    n = u0.shape[0]
    out = np.full(n, np.inf)
    if n == 0:
        return out
    h, w = grid.cells.shape
    table, stride = _lookup(grid)
    to_flat = np.array([1.0, stride])  # (col, row) → index in the table

    t_in, t_out = _slab(u0, v0, du, dv, w, h)  # a start inside the map has t_in ≤ 0
    t_max = t_max * (1.0 + 1e-12) + _EPS  # a wall exactly at max_range still counts
    # The others miss the map, or it lies behind them or beyond max_range.
    idx = np.flatnonzero((t_in <= t_out) & (t_out >= 0.0) & (t_in <= t_max))
    if idx.size == 0:
        return out
    # Per ray, rows of one array (dropping finished rays is one copy): origin and direction
    # (u, v); the nudge onto the entered side of a boundary; which boundary is next (col + 1 or
    # col, per axis); t per cell of travel along each axis, signed as the axis' direction (so
    # that (boundary − position) · it is the distance with no abs); where a finished ray is
    # parked (past max_range or just off the map, where the table's border keeps it finished);
    # its index.
    ahead_u, ahead_v = (du >= 0).astype(float), (dv >= 0).astype(float)
    with np.errstate(divide="ignore"):
        inv_du = np.where(du != 0, 1.0 / np.abs(du), np.inf) * (2.0 * ahead_u - 1.0)
        inv_dv = np.where(dv != 0, 1.0 / np.abs(dv), np.inf) * (2.0 * ahead_v - 1.0)
    rays = np.stack([u0, v0, du, dv, _EPS * (2.0 * ahead_u - 1.0), _EPS * (2.0 * ahead_v - 1.0), ahead_u, ahead_v,
                     inv_du, inv_dv, np.minimum(t_out, t_max) + 1.0, np.arange(n, dtype=float)])
    t = np.maximum(t_in, 0.0)  # rays from off the map start where they enter it
    if idx.size < n:  # (from a chair on the map, every ray is on it)
        rays, t = rays[:, idx], t[idx]
    # Work arrays, written in place every pass (fresh arrays each pass cost more than the
    # arithmetic: they are new memory for the cache); views of their first m rays once rays drop out.
    m = t.size
    uv_buf, cell_buf = np.empty((2, m)), np.empty((2, m))
    flat_buf, index_buf, safe_buf, step_buf = np.empty(m), np.empty(m, np.intp), np.empty(m), np.empty(m)
    done_buf, over_buf = np.empty(m, bool), np.empty(m, bool)
    parked = 0
    # Invariant: the ray is free up to t. Each pass looks at the cell the ray is in just past t
    # (nudged along each axis's direction of travel, so a point on a boundary belongs to the
    # cell being entered); if it is occupied the ray hit that cell's boundary at t. Every ray
    # sees the float operations of the straightforward per-ray loop, in its order, so the
    # ranges are bitwise that loop's (tests/test_raycast.py keeps it as the reference).
    while True:
        origin, direction, nudge, ahead, inv, park = rays[0:2], rays[2:4], rays[4:6], rays[6:8], rays[8:10], rays[10]
        uv, cell, flat, index = uv_buf[:, :m], cell_buf[:, :m], flat_buf[:m], index_buf[:m]
        safe, step, done, over = safe_buf[:m], step_buf[:m], done_buf[:m], over_buf[:m]
        np.multiply(t, direction, out=uv)
        uv += origin  # (u, v) at t
        np.add(uv, nudge, out=cell)
        np.floor(cell, out=cell)  # (col, row) just past t
        np.dot(to_flat, cell, out=flat)
        np.copyto(index, flat, casting="unsafe")  # exact: whole numbers
        table.take(index, out=safe)
        np.less(safe, -1.0, out=done)  # an obstacle or off the map …
        done |= np.greater(t, t_max, out=over)  # … or past max_range
        finished = int(np.count_nonzero(done))
        drop = False
        if finished > parked:  # some rays finished in this pass
            hit = (safe == _HIT) & ~over  # (a parked ray is never a hit)
            out[rays[11][hit].astype(np.intp)] = t[hit] * grid.resolution
            left = m - finished
            if left == 0:
                return out
            if left <= _SCALAR_TAIL:
                for ray in np.flatnonzero(~done):
                    out[int(rays[11, ray])] = _march_one(*rays[:11, ray].tolist(), float(t[ray]), t_max, table,
                                                         stride) * grid.resolution
                return out
            np.copyto(t, park, where=done)  # parked: they stay finished and are never taken for hits again
            parked = finished
            drop = 4 * finished >= m  # drop finished rays once they are a quarter of them
        # Advance by the larger safe step: to the nearer next column / row boundary (the current
        # cell is free), or the distance field's bound; a parked ray stays where it is.
        cell += ahead
        cell -= uv
        cell *= inv
        np.minimum(cell[0], cell[1], out=step)
        np.maximum(safe, step, out=step)
        t += step
        np.minimum(t, park, out=t)
        if drop:
            keep = ~done
            rays, t, m, parked = rays.compress(keep, axis=1), t[keep], m - finished, 0


def _march_one(u0: float, v0: float, du: float, dv: float, nudge_u: float, nudge_v: float, ahead_u: float,
               ahead_v: float, inv_du: float, inv_dv: float, park: float, t: float, t_max: float,
               table: np.ndarray, stride: int) -> float:
    """One ray of ``march_rays``' loop in plain Python floats (the same operations): its t, inf if none."""
    while True:
        u, v = u0 + t * du, v0 + t * dv
        col, row = math.floor(u + nudge_u), math.floor(v + nudge_v)
        safe = table.item(row * stride + col)
        if safe < -1.0 or t > t_max:
            return t if safe == _HIT and t <= t_max else math.inf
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
