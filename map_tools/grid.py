"""Occupancy grid: the map every other part stands on.

Cells follow ROS ``nav_msgs/OccupancyGrid``: int8, −1 unknown, 0 free … 100 occupied, row 0 at
the map's bottom edge (the lower-left pixel sits at ``origin``). World coordinates are metres in
the map frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from tandem.common.errors import InputError

UNKNOWN = -1
FREE = 0
OCCUPIED = 100
#: cells below this value are known free (map_server's default free_thresh 0.196 → 19.6)
FREE_BELOW = 20
#: the largest patch of unknown amid free space taken for unobserved floor (``floor_holes``):
#: more than any SLAM speckle in the shared maps (0.9 m² at most), less than a room
FLOOR_HOLE_MAX_M2 = 1.0


@dataclass(eq=False)
class OccupancyGrid:
    """A 2-D occupancy grid with a cached Euclidean distance field.

    ``cells[row, col]``; ``origin`` is ``(x, y, yaw)`` of the lower-left corner of cell (0, 0).
    A cell is an obstacle when its value is at least ``occupied_threshold``.
    """

    cells: np.ndarray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    occupied_threshold: int = 65
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or cells.size == 0:
            raise InputError(f"occupancy grid: cells must be a non-empty 2-D array, got shape {cells.shape}")
        if not np.isfinite(self.resolution) or self.resolution <= 0:
            raise InputError(f"occupancy grid: resolution must be > 0, got {self.resolution}")
        if cells.dtype != np.int8:
            if cells.min() < -1 or cells.max() > 100:
                raise InputError("occupancy grid: cell values must lie in −1 … 100")
            cells = cells.astype(np.int8)
        self.cells = cells
        self.resolution = float(self.resolution)
        self.origin = tuple(float(v) for v in self.origin)  # type: ignore[assignment]

    # -- shape -----------------------------------------------------------------------------
    @property
    def height(self) -> int:
        return int(self.cells.shape[0])

    @property
    def width(self) -> int:
        return int(self.cells.shape[1])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the map in the map frame (origin yaw ignored)."""
        x0, y0, _ = self.origin
        return (x0, x0 + self.width * self.resolution, y0, y0 + self.height * self.resolution)

    # -- conversions -----------------------------------------------------------------------
    def _rotation(self) -> tuple[float, float]:
        yaw = self.origin[2]
        return float(np.cos(yaw)), float(np.sin(yaw))

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Map-frame points (…, 2) → integer (col, row) indices (…, 2); may lie outside the grid."""
        xy = np.asarray(xy, dtype=float)
        c, s = self._rotation()
        dx = xy[..., 0] - self.origin[0]
        dy = xy[..., 1] - self.origin[1]
        u = (c * dx + s * dy) / self.resolution
        v = (-s * dx + c * dy) / self.resolution
        return np.stack([np.floor(u), np.floor(v)], axis=-1).astype(np.int64)

    def cell_to_world(self, colrow: np.ndarray) -> np.ndarray:
        """Integer (col, row) indices (…, 2) → map-frame cell centres (…, 2)."""
        colrow = np.asarray(colrow, dtype=float)
        c, s = self._rotation()
        u = (colrow[..., 0] + 0.5) * self.resolution
        v = (colrow[..., 1] + 0.5) * self.resolution
        return np.stack([self.origin[0] + c * u - s * v, self.origin[1] + s * u + c * v], axis=-1)

    def in_bounds(self, colrow: np.ndarray) -> np.ndarray:
        colrow = np.asarray(colrow)
        return (
            (colrow[..., 0] >= 0)
            & (colrow[..., 0] < self.width)
            & (colrow[..., 1] >= 0)
            & (colrow[..., 1] < self.height)
        )

    # -- derived layers --------------------------------------------------------------------
    @property
    def occupied(self) -> np.ndarray:
        """Boolean obstacle mask (unknown cells are not obstacles)."""
        if "occupied" not in self._cache:
            self._cache["occupied"] = self.cells >= self.occupied_threshold
        return self._cache["occupied"]

    @property
    def free(self) -> np.ndarray:
        """Boolean mask of known-free cells (value below FREE_BELOW, i.e. ROS's 0.196)."""
        return (self.cells >= 0) & (self.cells < FREE_BELOW)

    @property
    def floor_holes(self) -> np.ndarray:
        """Boolean mask of unknown cells that are unobserved floor: each 4-connected patch of
        unknown that touches free space, does not reach the map's edge, and covers at most
        FLOOR_HOLE_MAX_M2. SLAM maps are speckled with them (the shared turtlebot3 maps' patches
        0.03–0.04 m², the nav2 warehouse's up to 0.9 m²); an unknown exterior reaches the edge,
        and a shelf's unmapped inside touches no free cell."""
        if "floor_holes" not in self._cache:
            unknown = self.cells < 0
            labels, n = ndimage.label(unknown)
            holes = np.zeros(unknown.shape, bool)
            if n:
                index = np.arange(1, n + 1)
                area = ndimage.sum(unknown, labels, index) * self.resolution ** 2
                touches_free = ndimage.maximum(ndimage.binary_dilation(self.free), labels, index) > 0
                edge = np.unique(np.r_[labels[0], labels[-1], labels[:, 0], labels[:, -1]])
                keep = (area <= FLOOR_HOLE_MAX_M2) & touches_free & ~np.isin(index, edge)
                holes = np.r_[False, keep][labels]
            holes.setflags(write=False)
            self._cache["floor_holes"] = holes
        return self._cache["floor_holes"]

    @property
    def distance_field(self) -> np.ndarray:
        """Metres from each cell centre to the nearest obstacle cell centre (inf if none)."""
        if "distance" not in self._cache:
            occupied = self.occupied
            if not occupied.any():
                dist = np.full(self.cells.shape, np.inf)
            else:
                dist = ndimage.distance_transform_edt(~occupied) * self.resolution
            dist.setflags(write=False)
            self._cache["distance"] = dist
        return self._cache["distance"]

    def distance_at(self, xy: np.ndarray, outside: float = 0.0) -> np.ndarray:
        """Distance field looked up at map-frame points (nearest cell); ``outside`` off the map."""
        cr = self.world_to_cell(xy)
        inside = self.in_bounds(cr)
        out = np.full(cr.shape[:-1], outside, dtype=float)
        out[inside] = self.distance_field[cr[..., 1][inside], cr[..., 0][inside]]
        return out

    def distance_at_xy(self, x: float, y: float, outside: float = 0.0) -> float:
        """``distance_at`` for one point, in Python floats (the same operations, no arrays)."""
        c, s = self._rotation()
        dx, dy = x - self.origin[0], y - self.origin[1]
        col = math.floor((c * dx + s * dy) / self.resolution)
        row = math.floor((-s * dx + c * dy) / self.resolution)
        h, w = self.cells.shape
        if not (0 <= col < w and 0 <= row < h):
            return float(outside)
        return float(self.distance_field[row, col])

    @property
    def has_obstacles(self) -> bool:
        """Whether any cell is an obstacle (cached)."""
        if "has_obstacles" not in self._cache:
            self._cache["has_obstacles"] = bool(self.occupied.any())
        return self._cache["has_obstacles"]

    def counts(self) -> dict[str, int]:
        """Cell counts by how the chair reads each value, every cell in exactly one: free (0 …
        FREE_BELOW − 1, where it may stand), in_between (… the occupied threshold − 1: neither free
        nor an obstacle, as a ``scale`` mode map's greys), occupied (≥ the threshold) and unknown (−1).
        A trinary map has only 0, 100 and −1, and in_between is 0."""
        cells = self.cells
        return {
            "free": int(np.count_nonzero(self.free)),
            "in_between": int(np.count_nonzero((cells >= FREE_BELOW) & (cells < self.occupied_threshold))),
            "occupied": int(np.count_nonzero(self.occupied)),
            "unknown": int(np.count_nonzero(cells == UNKNOWN)),
        }
