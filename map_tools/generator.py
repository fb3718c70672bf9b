"""Procedural test worlds: ROS maps nobody tuned anything for, each with a closed drivable path.

A world is drawn on a grid as the union of free rectangles (rooms, arms, corridors) cut out of
an exterior that is either **solid** (occupied, as CAD drawings and filled-in SLAM maps are) or
**unknown** with walls of a drawn thickness around the free space (as a raw SLAM map is); then
obstacles go in — pillars, clutter, a centre block — kept clear of the path's corridor. The
path is the outer boundary of the free space eroded by ``PATH_CLEARANCE_M`` (the chair's half
diagonal and a margin): a closed loop every point of which is that far from any obstacle, so the
chair can drive it. Kinds:

- ``room``: one rectangular room; ``pillars``: the same with square pillars; ``clutter``: with
  many small boxes along the walls;
- ``corridor``: a long rectangular ring corridor around a solid core;
- ``l_hall`` / ``u_hall``: L- and U-shaped halls (one solid block or two inside the bounding box);
- ``symmetric``: a room symmetric under a half turn (the localiser cannot tell its twin from it:
  a global start must say so, not pick one); every other kind has a shallow alcove in one wall,
  off its middle, so that no rigid motion maps it onto itself;
- ``thin_walls``: unknown exterior with one-cell walls; ``thick_walls``: 0.5 m walls.

Everything derives from ``(kind, seed)`` through one generator: the same pair gives the same
world. Written by :func:`write_world` as map_server YAML + PGM and a path CSV, and read back
through the normal map code (``map_tools.ros_map.load_map``, ``Track.from_csv``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tandem.common.errors import InputError

if TYPE_CHECKING:
    from tandem.map_tools.grid import OccupancyGrid

# OpenCV, scipy (through map_tools.grid) and the map writer are imported where they are used:
# `tandem map` lists KINDS when any `tandem` command builds its parser, which must stay quick.

KINDS: tuple[str, ...] = ("room", "pillars", "clutter", "corridor", "l_hall", "u_hall", "symmetric",
                          "thin_walls", "thick_walls")
SYMMETRIC_KINDS = frozenset({"symmetric"})
RESOLUTION_M = 0.05
PATH_CLEARANCE_M = 0.95  # the path's distance from any obstacle: the chair's half diagonal (0.64 m) + 0.3 m
MARGIN_M = 1.0  # exterior drawn around the free space
SIMPLIFY_M = 0.1  # how far a path's straight segments may stray from the eroded boundary


@dataclass(frozen=True, eq=False)
class GeneratedWorld:
    """A procedural world: its grid, its closed path (start first), what it is made of."""

    name: str
    kind: str
    seed: int
    grid: OccupancyGrid
    path: np.ndarray  # (n, 2) metres, map frame, closed (the last point joins the first)
    symmetric: bool


class _Canvas:
    """Cells in metres: a solid or unknown exterior with free rectangles cut out."""

    def __init__(self, width_m: float, height_m: float, *, exterior: int) -> None:
        self.shape = (int(round((height_m + 2 * MARGIN_M) / RESOLUTION_M)), int(round((width_m + 2 * MARGIN_M) / RESOLUTION_M)))
        self.cells = np.full(self.shape, exterior, dtype=np.int8)

    def _slice(self, x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
        c0, c1 = (int(round((v + MARGIN_M) / RESOLUTION_M)) for v in (x0, x1))
        r0, r1 = (int(round((v + MARGIN_M) / RESOLUTION_M)) for v in (y0, y1))
        return slice(max(r0, 0), max(r1, 0)), slice(max(c0, 0), max(c1, 0))

    def fill(self, x0: float, y0: float, x1: float, y1: float, value: int) -> None:
        self.cells[self._slice(x0, y0, x1, y1)] = value

    def walls(self, thickness_m: float) -> None:
        """Occupied walls of ``thickness_m`` around the free space, wherever it meets the exterior."""
        import cv2

        from tandem.map_tools.grid import FREE, OCCUPIED, UNKNOWN

        free = self.cells == FREE
        k = max(1, int(round(thickness_m / RESOLUTION_M)))
        grown = cv2.dilate(free.astype(np.uint8), np.ones((2 * k + 1, 2 * k + 1), np.uint8)) > 0
        self.cells[grown & ~free & (self.cells == UNKNOWN)] = OCCUPIED

    def grid(self) -> OccupancyGrid:
        from tandem.map_tools.grid import OccupancyGrid

        return OccupancyGrid(self.cells.copy(), RESOLUTION_M, origin=(-MARGIN_M, -MARGIN_M, 0.0))


def _outline(rng: np.random.Generator, kind: str) -> tuple[float, float, list[tuple[float, float, float, float]],
                                                             list[tuple[float, float, float, float]]]:
    """(width, height, free rectangles, solid blocks inside them) of a kind, sizes drawn from ``rng``."""
    w, h = rng.uniform(9.0, 16.0), rng.uniform(6.0, 11.0)
    if kind == "corridor":
        w, h = rng.uniform(16.0, 26.0), rng.uniform(6.0, 9.0)
        width = rng.uniform(2.4, 3.0)
        return w, h, [(0.0, 0.0, w, h)], [(width, width, w - width, h - width)]
    if kind == "l_hall":
        h = max(h, 7.0)  # both arms at least 3 m wide
        arm_x, arm_y = rng.uniform(3.0, 0.45 * w), rng.uniform(3.0, 0.45 * h)
        return w, h, [(0.0, 0.0, w, h)], [(arm_x, arm_y, w, h)]
    if kind == "u_hall":
        gap = rng.uniform(0.3, 0.45) * w
        depth = rng.uniform(0.45, 0.65) * h
        left = (w - gap) / 2
        return w, h, [(0.0, 0.0, w, h)], [(left, h - depth, left + gap, h)]
    if kind == "symmetric":  # a half turn about the centre maps it onto itself, pillars included
        d = rng.uniform(1.0, max(1.1, 0.3 * w - 0.9))
        side = rng.uniform(0.4, 0.7)
        blocks = [(w / 2 - d - side / 2, h / 2 - side / 2, w / 2 - d + side / 2, h / 2 + side / 2),
                  (w / 2 + d - side / 2, h / 2 - side / 2, w / 2 + d + side / 2, h / 2 + side / 2)]
        return w, h, [(0.0, 0.0, w, h)], blocks
    return w, h, [(0.0, 0.0, w, h)], []


def _alcove(rng: np.random.Generator, w: float, h: float) -> tuple[float, float, float, float]:
    """A shallow recess in one wall, off its middle: without it a plain rectangle (room,
    corridor ring) maps onto itself under a half turn, and no localiser could tell which way round
    it stands. Shallower than the path's clearance, so the path does not bend into it."""
    width, depth = rng.uniform(1.0, 1.8), rng.uniform(0.5, 0.8)
    wall = int(rng.integers(4))
    length = w if wall < 2 else h
    at = rng.uniform(0.12, 0.35) * length
    if wall == 0:
        return (at, -depth, at + width, 0.0)
    if wall == 1:
        return (w - at - width, h, w - at, h + depth)
    if wall == 2:
        return (-depth, at, 0.0, at + width)
    return (w, h - at - width, w + depth, h - at)


def _interior(rng: np.random.Generator, free: np.ndarray, n: int, size: tuple[float, float],
              keep_clear: np.ndarray, resolution: float) -> list[tuple[int, int, int]]:
    """Up to ``n`` square obstacles (row, col, half side in cells) on free cells outside ``keep_clear``."""
    out = []
    candidates = np.argwhere(free & ~keep_clear)
    for _ in range(n * 20):
        if len(out) == n or candidates.size == 0:
            break
        r, c = candidates[rng.integers(len(candidates))]
        half = int(round(rng.uniform(*size) / 2 / resolution))
        patch = (slice(r - half, r + half + 1), slice(c - half, c + half + 1))
        if keep_clear[patch].any() or not free[patch].all():
            continue
        out.append((int(r), int(c), half))
        keep_clear = keep_clear.copy()
        keep_clear[r - 3 * half:r + 3 * half + 1, c - 3 * half:c + 3 * half + 1] = True  # spread them out
    return out


def off_path_boxes(grid: OccupancyGrid, path: np.ndarray, n: int, rng: np.random.Generator, *,
                   size: tuple[float, float] = (0.2, 0.5), clearance_m: float = PATH_CLEARANCE_M) -> OccupancyGrid:
    """``grid`` with up to ``n`` square boxes (sides drawn from ``size``, metres) on its free
    cells, each 1.2 × ``clearance_m`` or more from the closed ``path`` (map frame, (k, 2)) and
    spread apart: clutter a chair driving the path passes without touching. The generator's
    pillars and clutter, and a simulated world that has changed since its map was made
    (``tandem sim --unmapped``)."""
    import cv2

    from tandem.map_tools.grid import OCCUPIED, OccupancyGrid

    corridor = np.zeros(grid.cells.shape, np.uint8)
    cells = np.round(grid.world_to_cell(np.asarray(path, dtype=float))).astype(np.int32)
    cv2.polylines(corridor, [cells.reshape(-1, 1, 2)], True, 1,
                  thickness=2 * int(np.ceil(1.2 * clearance_m / grid.resolution)) + 1)
    out = grid.cells.copy()
    for r, c, half in _interior(rng, grid.free, n, size, corridor.astype(bool), grid.resolution):
        out[r - half:r + half + 1, c - half:c + half + 1] = OCCUPIED
    return OccupancyGrid(out, grid.resolution, origin=grid.origin, occupied_threshold=grid.occupied_threshold)


def drivable_loop(grid: OccupancyGrid, clearance_m: float = PATH_CLEARANCE_M) -> np.ndarray:
    """The outer boundary of the map's largest free region eroded by ``clearance_m``, as a
    simplified closed polygon (counter-clockwise, metres): a loop every point of which is that far
    from any obstacle, less up to SIMPLIFY_M where the polygon cuts a bend of the boundary. Works
    on any map, generated or not. The map's edge counts as an obstacle: beyond it nothing is
    known, and a map whose free space runs off the image would otherwise get a loop along it."""
    import cv2

    rows, cols = np.indices(grid.cells.shape)
    to_edge = (np.minimum(np.minimum(rows, grid.height - 1 - rows), np.minimum(cols, grid.width - 1 - cols))
               + 0.5) * grid.resolution  # from a cell's centre to the image's border
    free = grid.free & (grid.distance_field >= clearance_m) & (to_edge >= clearance_m)
    contours, _ = cv2.findContours(free.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise InputError(f"no loop {clearance_m:.2f} m from every obstacle fits in this map (its free space is "
                         f"at most {float(grid.distance_field[grid.free].max(initial=0.0)):.2f} m from one)")
    contour = max(contours, key=cv2.contourArea)
    poly = cv2.approxPolyDP(contour, epsilon=SIMPLIFY_M / grid.resolution, closed=True)[:, 0, :].astype(float)  # (col, row)
    if len(poly) < 3:
        raise InputError("the loop collapsed to fewer than 3 corners")
    xy = grid.cell_to_world(poly)
    area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    return xy if area > 0 else xy[::-1]  # counter-clockwise


def generate_world(kind: str, seed: int) -> GeneratedWorld:
    """The world of ``kind`` drawn from ``seed`` (see the module docstring)."""
    if kind not in KINDS:
        raise InputError(f"world generator: kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"world generator: seed must be an integer >= 0, got {seed!r}")
    from tandem.map_tools.grid import FREE, OCCUPIED, UNKNOWN

    rng = np.random.default_rng([int(seed), KINDS.index(kind)])
    w, h, rooms, blocks = _outline(rng, kind)
    unknown = kind in ("thin_walls", "thick_walls") or (kind in ("room", "pillars", "clutter") and rng.random() < 0.5)
    canvas = _Canvas(w, h, exterior=UNKNOWN if unknown else OCCUPIED)
    if kind not in SYMMETRIC_KINDS:
        rooms = [*rooms, _alcove(rng, w, h)]
    for r in rooms:
        canvas.fill(*r, FREE)
    for b in blocks:
        canvas.fill(*b, OCCUPIED)
    if kind in SYMMETRIC_KINDS:  # exactly, cell for cell (rounding to cells would break it by one)
        canvas.cells = np.maximum(canvas.cells, canvas.cells[::-1, ::-1])
    if unknown:
        canvas.walls(RESOLUTION_M if kind == "thin_walls" else 0.5 if kind == "thick_walls" else rng.uniform(0.1, 0.3))
    grid = canvas.grid()
    path = drivable_loop(grid)
    n = {"pillars": int(rng.integers(2, 5)), "clutter": int(rng.integers(6, 12))}.get(kind, 0)
    if n:  # obstacles off the path's corridor (1.2 × the clearance either side)
        grid = off_path_boxes(grid, path, n, rng, size=(0.3, 0.8) if kind == "pillars" else (0.2, 0.5))
        path = drivable_loop(grid)
    return GeneratedWorld(name=f"{kind}_{seed}", kind=kind, seed=int(seed), grid=grid, path=path,
                          symmetric=kind in SYMMETRIC_KINDS)


def write_world(world: GeneratedWorld, out_dir: str | Path) -> tuple[Path, Path]:
    """``DIR/NAME.yaml`` + ``NAME.pgm`` (map_server's trinary form) and ``DIR/NAME.csv`` (x,y)."""
    from tandem.map_tools.ros_map import save_map

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    yaml_path, csv_path = out / f"{world.name}.yaml", out / f"{world.name}.csv"
    save_map(world.grid, yaml_path)
    write_path(world.path, csv_path)
    return yaml_path, csv_path


def write_path(path: np.ndarray, csv_path: str | Path) -> None:
    """A closed path as the CSV ``Track.from_csv`` reads: header ``x,y``, metres, mm precision."""
    Path(csv_path).write_text("x,y\n" + "".join(f"{x:.3f},{y:.3f}\n" for x, y in path))


def world_set(n: int, *, first_seed: int = 0) -> list[tuple[str, int]]:
    """``n`` (kind, seed) pairs cycling through every kind: a sweep's worlds."""
    if n < 1:
        raise InputError(f"worlds: must be at least 1, got {n}")
    return [(KINDS[i % len(KINDS)], first_seed + i // len(KINDS)) for i in range(n)]
