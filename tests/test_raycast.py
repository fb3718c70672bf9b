"""Ray marching against exact geometry and a brute-force fine-step marcher."""

from __future__ import annotations

import numpy as np
import pytest

from tandem.chair_runtime.sim.raycast import march_rays, march_rays_fixed_step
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
    cells = np.zeros((120, 160), np.int8)
    for _ in range(90):
        r, c = rng.integers(0, 120), rng.integers(0, 160)
        h, w = rng.integers(1, 6, size=2)
        cells[r : r + h, c : c + w] = 100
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


def test_bad_input_raises() -> None:
    grid = box_room()
    with pytest.raises(InputError, match="origins"):
        march_rays(grid, np.zeros((3, 2)), np.zeros(4), 5.0)
    with pytest.raises(InputError, match="max_range"):
        march_rays(grid, np.zeros(2), np.zeros(4), 0.0)
    with pytest.raises(InputError, match="finite"):
        march_rays(grid, np.array([np.nan, 0.0]), np.zeros(4), 5.0)
