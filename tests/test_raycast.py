"""Ray marching against exact geometry and a brute-force fine-step marcher."""

from __future__ import annotations

import numpy as np
import pytest

from tandem.map_tools import raycast
from tandem.map_tools.raycast import march_rays, march_rays_fixed_step
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid

RES = 0.05


def box_room(width: float = 4.0, depth: float = 3.0, *, yaw: float = 0.0) -> OccupancyGrid:
    """A room whose free interior is [0, width] × [0, depth] in its own frame, one-cell walls."""
    cols, rows = round(width / RES) + 2, round(depth / RES) + 2
    cells = np.zeros((rows, cols), np.int8)
    cells[[0, -1], :] = 100
    cells[:, [0, -1]] = 100
    c, s = np.cos(yaw), np.sin(yaw)
    # The lower-left corner sits one cell outside the interior, along the rotated axes.
    return OccupancyGrid(cells, RES, (-RES * c + RES * s, -RES * s - RES * c, yaw))


def box_ranges(origin: np.ndarray, angles: np.ndarray, width: float = 4.0, depth: float = 3.0) -> np.ndarray:
    """Exact distance from a point inside [0, w] × [0, d] to its walls (slab method)."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (width - origin[0]) / c, np.where(c < 0, -origin[0] / c, np.inf))
        ty = np.where(s > 0, (depth - origin[1]) / s, np.where(s < 0, -origin[1] / s, np.inf))
    return np.minimum(tx, ty)


def random_blocks(rng: np.random.Generator, shape: tuple[int, int], n: int, largest: int) -> np.ndarray:
    """Cells with ``n`` random obstacle blocks of 1 … ``largest`` cells a side."""
    rows, cols = shape
    cells = np.zeros(shape, np.int8)
    for _ in range(n):
        r, c = rng.integers(0, rows), rng.integers(0, cols)
        h, w = rng.integers(1, largest + 1, size=2)
        cells[r : r + h, c : c + w] = 100
    return cells


def test_box_room_matches_exact_geometry() -> None:
    grid = box_room()
    origin = np.array([1.03, 1.21])
    angles = np.linspace(-np.pi, np.pi, 1727, endpoint=False)
    ranges = march_rays(grid, origin, angles, 10.0)
    np.testing.assert_allclose(ranges, box_ranges(origin, angles), atol=1e-9)
    # Hand-worked: straight ahead the east wall is 4 − 1.03 away, straight up 3 − 1.21.
    axis = march_rays(grid, origin, np.array([0.0, np.pi / 2, np.pi, -np.pi / 2]), 10.0)
    np.testing.assert_allclose(axis, [2.97, 1.79, 1.03, 1.21], atol=1e-9)


def test_rotated_map_frame() -> None:
    """A map whose origin has a yaw gives the same ranges once rays are rotated with it."""
    yaw = 0.4
    grid = box_room(yaw=yaw)
    local = np.array([2.5, 0.7])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    ranges = march_rays(grid, rot @ local, angles + yaw, 10.0)
    np.testing.assert_allclose(ranges, box_ranges(local, angles), atol=1e-9)


def test_max_range_inside_obstacle_and_empty_map() -> None:
    grid = box_room()
    origin = np.array([1.0, 1.5])
    # East wall 3 m away: beyond a 2.5 m max range → +inf; exactly at max range → returned.
    assert march_rays(grid, origin, np.array([0.0]), 2.5)[0] == np.inf
    assert march_rays(grid, origin, np.array([0.0]), 3.0)[0] == pytest.approx(3.0)
    # Origin in the west wall cell: range 0 in every direction.
    assert np.all(march_rays(grid, np.array([-0.02, 1.5]), np.linspace(0, 6, 7), 5.0) == 0.0)
    empty = OccupancyGrid(np.zeros((20, 20), np.int8), RES)
    assert np.all(np.isposinf(march_rays(empty, np.array([0.5, 0.5]), np.linspace(0, 6, 7), 5.0)))


def test_origin_off_the_map_enters_it() -> None:
    grid = box_room()
    # From 1 m west of the map's west edge (x = −0.05), looking east: the west wall is hit at
    # its outer face, 0.95 m away; looking west nothing is there.
    r = march_rays(grid, np.array([-1.05, 1.5]), np.array([0.0, np.pi]), 10.0)
    assert r[0] == pytest.approx(1.0)
    assert r[1] == np.inf


def test_per_ray_origins() -> None:
    grid = box_room()
    origins = np.array([[1.0, 1.0], [3.0, 2.0], [0.5, 2.5]])
    angles = np.array([0.3, 2.0, -1.2])
    expected = [box_ranges(o, np.array([a]))[0] for o, a in zip(origins, angles)]
    np.testing.assert_allclose(march_rays(grid, origins, angles, 10.0), expected, atol=1e-9)


def test_cluttered_world_against_fine_step_reference() -> None:
    """Random blocks and one-cell posts: never later than brute force, and within its step."""
    rng = np.random.default_rng(7)
    cells = random_blocks(rng, (120, 160), 90, 5)
    cells[60:62, 70:72] = 0
    grid = OccupancyGrid(cells, RES, (-1.0, 2.0, 0.0))
    origin = grid.cell_to_world(np.array([70, 60])) + 0.013
    angles = rng.uniform(-np.pi, np.pi, 800)
    step = 1e-3
    ours = march_rays(grid, origin, angles, 6.0)
    ref = march_rays_fixed_step(grid, origin, angles, 6.0, step=step)
    finite = np.isfinite(ref)
    assert finite.mean() > 0.5
    # The reference samples points inside the cells the ray crosses, so it can only be later.
    assert np.all(ours[finite] <= ref[finite] + 1e-9)
    # It skips only corner clips shorter than its step: almost every ray agrees within a step.
    assert np.all(np.isfinite(ours[finite]))
    close = np.abs(ref[finite] - ours[finite]) <= step + 1e-9
    assert close.mean() > 0.99


def test_grazing_ray_never_skips_a_diagonal_wall() -> None:
    """A one-cell staircase wall that a ray barely clips at each corner must still stop it."""
    n = 100
    cells = np.zeros((n, n), np.int8)
    idx = np.arange(n)
    cells[idx, idx] = 100  # diagonal wall of cells touching only at corners
    grid = OccupancyGrid(cells, RES)
    # Just below the diagonal, heading nearly parallel to it: it must hit a corner cell.
    origin = np.array([0.5 * n * RES, 0.5 * n * RES - 0.2 * RES])
    r = march_rays(grid, origin, np.array([np.pi / 4 + 0.01]), 10.0)[0]
    assert np.isfinite(r) and r < 0.5 * n * RES * np.sqrt(2)


def test_bitwise_equal_to_the_straightforward_loop() -> None:
    """The compiled marcher (lookup table, parking) changes no bit of any range: rays
    from inside and outside the map, on a cluttered map, a rotated one and an empty one."""
    rng = np.random.default_rng(3)
    cells = random_blocks(rng, (90, 130), 60, 4)
    grids = [OccupancyGrid(cells, RES, (-1.0, 2.0, 0.0)), OccupancyGrid(cells, RES, (0.3, -0.2, 0.7)), box_room(),
             OccupancyGrid(np.zeros((30, 40), np.int8), RES)]
    for grid in grids:
        x0, x1, y0, y1 = grid.extent
        for max_range in (0.7, 4.0, 12.0):
            origins = np.stack([rng.uniform(x0 - 3.0, x1 + 3.0, 3000), rng.uniform(y0 - 3.0, y1 + 3.0, 3000)], -1)
            angles = rng.uniform(-np.pi, np.pi, 3000)
            angles[:8] = [0.0, np.pi / 2, np.pi, -np.pi / 2, np.pi / 4, 0.0, np.pi, -3 * np.pi / 4]  # axis-parallel too
            ours = march_rays(grid, origins, angles, max_range)
            ref = march_rays_reference(grid, origins, angles, max_range)
            assert np.array_equal(ours, ref)
            one = march_rays(grid, origins[0], angles, max_range)  # one origin, as the lasers cast
            assert np.array_equal(one, march_rays_reference(grid, origins[0], angles, max_range))


def test_bad_input_raises() -> None:
    grid = box_room()
    with pytest.raises(InputError, match="origins"):
        march_rays(grid, np.zeros((3, 2)), np.zeros(4), 5.0)
    with pytest.raises(InputError, match="max_range"):
        march_rays(grid, np.zeros(2), np.zeros(4), 0.0)
    with pytest.raises(InputError, match="finite"):
        march_rays(grid, np.array([np.nan, 0.0]), np.zeros(4), 5.0)


def march_rays_reference(grid: OccupancyGrid, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """The straightforward marcher ``march_rays`` restructures: every ray, every pass, no lookup table.

    Its loop, kept as it was written first; ``march_rays`` must return exactly (bitwise) its ranges.

    ``origins`` (2,) or (n, 2) and ``angles`` (n,) are in the map frame. Returns (n,): ``+inf``
    when no obstacle lies within ``max_range``, ``0`` when the origin is inside an obstacle.
    """
    u0, v0, du, dv, t_max = raycast._prepare(grid, origins, angles, max_range)
    n = u0.shape[0]
    out = np.full(n, np.inf)
    if n == 0:
        return out
    h, w = grid.cells.shape
    # One lookup answers both questions: D is 0 exactly on obstacle cells (the distance to the
    # nearest obstacle centre), so "hit" is D == 0 and the safe step is D − √2; inf on an empty map.
    dist_cells = grid.distance_field / grid.resolution

    t_in, t_out = raycast._slab(u0, v0, du, dv, w, h)  # a start inside the map has t_in ≤ 0
    t = np.maximum(t_in, 0.0)  # rays from off the map start where they enter it
    ahead_u, ahead_v = (du >= 0).astype(float), (dv >= 0).astype(float)  # next boundary: col + 1 or col
    with np.errstate(divide="ignore"):
        inv_du = np.where(du != 0, 1.0 / np.abs(du), np.inf)  # t between column boundaries
        inv_dv = np.where(dv != 0, 1.0 / np.abs(dv), np.inf)

    idx = np.flatnonzero(t_in <= t_out)  # the others miss the map altogether
    if idx.size == 0:
        return out
    t = t[idx]
    nudge_u, nudge_v = raycast._EPS * (2.0 * ahead_u - 1.0), raycast._EPS * (2.0 * ahead_v - 1.0)
    rays = np.stack([u0, v0, du, dv, nudge_u, nudge_v, ahead_u, ahead_v, inv_du, inv_dv])[:, idx]
    t_max = t_max * (1.0 + 1e-12) + raycast._EPS  # a wall exactly at max_range still counts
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
        safe = d - raycast._SQRT2
        t = np.minimum(t + np.maximum(safe, to_boundary), t_dead)
        t[hit] = t_dead  # finished
