"""Likelihood-field laser model (nav2_amcl ``LikelihoodFieldModel``), vectorised over particles × beams.

For a beam end point at distance d from the nearest obstacle (d capped at
``laser_likelihood_max_dist``; off the map d is that cap),

    pz = z_hit · exp(−d² / 2σ_hit²) + z_rand / range_max

and a particle's weight is multiplied by 1 + Σ_beams pz³ (amcl's ad-hoc combination: robust to
a few wrong beams, unlike the product). nav2's ``likelihood_field_prob`` model multiplies the
beams' pz instead (its optional beam skipping aside): ``log_product`` gives log Π pz, and
``amcl`` says how the chair uses it. Beams at or beyond range max and NaN are skipped.

**No impossible poses.** A particle whose position is not in a known-free cell (occupied,
unknown, or off the map) gets the factor 0. The chair cannot stand inside a wall, and a pose
there is exactly the one the likelihood field rewards most where a map is solid: from inside a
filled region every beam end point lands on an obstacle cell (d = 0, pz at its peak), so such a
pose outscores the truth. nav2's ``LikelihoodFieldModel`` has no such rule — it draws its random
poses from free cells only (as :class:`~chair_runtime.localisation.amcl.Amcl` does) but weighs a
particle that has drifted into a wall like any other; on maps whose exteriors and walls are
filled in (CAD drawings, cleaned-up SLAM maps) that lets the cloud settle in the solid.

The obstacle is the occupied cell's *surface* (an occupied cell beside one that is not: see
:func:`surface_distance`; on thin walls every occupied cell), and its face, not its centre point.
With D the distance between a cell's centre and the nearest surface cell's centre (nav2 uses D
to any occupied cell), a cell's d is D − resolution/2 where the cell is free (its centre lies in
front of the face) and D + resolution/2 where it is not (behind the face), so the field is
symmetric about the face. With D itself a beam that ends on an obstacle's face scores best half
a cell further on, inside the obstacle, and the pose is pulled half a cell (2.5 cm at 5 cm
cells) towards whatever the scan sees on one side only; clamping D − resolution/2 at 0 (this
module's previous rule) leaves the peak inside the obstacle all the same. Measured on a
generated room (15 × 9 m, loop 1 m from the walls, known start, 150 s): position RMSE 3.1 cm
with the clamped rule, 0.6 cm with the symmetric one (the combiner's unbiased merge in both).

Speed. pz depends only on the cell, so pz³ is tabulated once per (map, range_max) on a copy of
the distance field padded by one cell of the cap; then an update is: transform the beam end
points for all particles (in cell units, in the grid's own frame), truncate to integers, clip
into the padded table (anything off the map lands on the border) and gather.
"""

from __future__ import annotations

import numpy as np

from tandem.chair_runtime.scan import LaserScan
from tandem.map_tools.grid import OccupancyGrid


#: particles per block in ``LikelihoodField.likelihood``
BLOCK = 1024


def surface_distance(grid: OccupancyGrid) -> np.ndarray:
    """Metres from each cell centre to the nearest *surface* cell centre: an occupied cell with a
    side on a free cell (what a beam from free space can meet first); inf with none.

    On a map of one-cell walls between free rooms every occupied cell is surface and this is
    the grid's distance field (nav2's). Inside a filled region it is not 0 but the depth: an end
    point 0.2 m inside a solid wall is as wrong as one 0.2 m short of it. A wall's far face, on
    the unknown outside of a SLAM map, is no surface either: a beam cannot have ended there, and
    counted as one (nav2) a pose shifted by the wall's thickness towards it scores as well as
    the truth (measured: flat within 1 % over 0.3 m towards a 0.2 m wall). With the plain
    distance to any occupied cell (nav2), every end point inside the solid scores a perfect hit,
    so the field cannot hold a pose that drifts towards a wall — measured on a generated L-shaped
    hall with a solid exterior: the error grew to 0.25 m in a minute of tracking and the estimate
    then jumped 13.8 m."""
    from scipy import ndimage

    occupied, free = grid.occupied, grid.free
    beside_free = np.zeros_like(occupied)
    beside_free[1:, :] |= free[:-1, :]
    beside_free[:-1, :] |= free[1:, :]
    beside_free[:, 1:] |= free[:, :-1]
    beside_free[:, :-1] |= free[:, 1:]
    surface = occupied & beside_free
    if not surface.any():
        return np.full(occupied.shape, np.inf)
    return ndimage.distance_transform_edt(~surface) * grid.resolution


class LikelihoodField:
    """The map's capped distance field turned into a per-cell pz³ table."""

    def __init__(
        self, grid: OccupancyGrid, *, max_dist: float, z_hit: float, z_rand: float, sigma_hit: float
    ) -> None:
        self.grid = grid
        self.max_dist = float(max_dist)
        self.z_hit = float(z_hit)
        self.z_rand = float(z_rand)
        self.sigma_hit = float(sigma_hit)
        padded = np.full((grid.height + 2, grid.width + 2), self.max_dist)
        to_face = surface_distance(grid) + np.where(grid.free, -0.5, 0.5) * grid.resolution  # module doc
        padded[1:-1, 1:-1] = np.minimum(to_face, self.max_dist)
        self.distance = padded  # metres, capped; row/col offset by one (the border)
        allowed = np.zeros((grid.height + 2, grid.width + 2))  # off the map (the border): not allowed
        allowed[1:-1, 1:-1] = grid.free
        self._allowed = allowed.ravel()  # 1 where the chair can stand, 0 elsewhere
        possible = allowed.copy()
        possible[1:-1, 1:-1] += grid.floor_holes
        self._possible = possible.ravel()  # and where an estimate (a cloud's mean) may stand
        self._tables: dict[str, np.ndarray] = {}
        self._tables_range: float | None = None  # the range_max the tables are for

    def pz(self, d: np.ndarray, range_max: float) -> np.ndarray:
        """Per-beam probability for end points at obstacle distance ``d`` (m)."""
        d = np.minimum(d, self.max_dist)
        return self.z_hit * np.exp(-(d**2) / (2.0 * self.sigma_hit**2)) + self.z_rand / range_max

    def _table(self, range_max: float, kind: str) -> np.ndarray:
        """The per-cell ``pz3`` (pz³) or ``log_pz`` table, made at first use for this range_max."""
        if self._tables_range != range_max:  # one range_max at a time is the normal case
            self._tables, self._tables_range = {}, range_max
        table = self._tables.get(kind)
        if table is None:
            pz = self.pz(self.distance, range_max)
            table = self._tables[kind] = (pz**3 if kind == "pz3" else np.log(pz)).ravel()
        return table

    def endpoints(
        self,
        scan: LaserScan,
        *,
        max_beams: int,
        laser_pose: np.ndarray = np.zeros(3),
        range_min: float | None = None,
        range_max: float | None = None,
    ) -> np.ndarray:
        """(m, 2) end points in the base frame of at most ``max_beams`` valid beams, evenly spread.

        Subsampling is over the valid beams (nav2 strides over all beams and then drops the
        invalid ones, so a 360° scan with many no-returns uses far fewer than ``max_beams``).
        """
        r_min = scan.range_min if range_min is None else range_min
        r_max = scan.range_max if range_max is None else range_max
        r = np.asarray(scan.ranges, dtype=float)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(r) & (r >= r_min) & (r < r_max)
        idx = np.flatnonzero(valid)
        if idx.size > max_beams:
            idx = idx[np.round(np.linspace(0, idx.size - 1, max_beams)).astype(np.intp)]
        angles = scan.angles[idx]
        lx, ly = r[idx] * np.cos(angles), r[idx] * np.sin(angles)  # laser frame
        c, s = np.cos(laser_pose[2]), np.sin(laser_pose[2])
        return np.stack([laser_pose[0] + c * lx - s * ly, laser_pose[1] + s * lx + c * ly], axis=-1)

    def likelihood(self, particles: np.ndarray, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        """(n,) factor 1 + Σ pz³ for (n, 3) map-frame particles and (m, 2) base-frame end points,
        0 for a particle whose position is not in a free cell (module doc).

        Evaluated in blocks of BLOCK particles: the (block, m) temporaries then stay in cache
        (measured: 5000 particles 2× faster, 50 000 particles 2–3× faster than in one piece).
        """
        return self._in_blocks(self._likelihood, particles, endpoints, float(range_max))

    def log_product(self, particles: np.ndarray, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        """(n,) log Π pz (nav2's ``likelihood_field_prob``; module doc) for (n, 3) map-frame particles
        and (m, 2) base-frame end points, −inf for a particle not in a free cell; in blocks of BLOCK
        particles, as ``likelihood``."""
        return self._in_blocks(self._log_product, particles, endpoints, float(range_max))

    @staticmethod
    def _in_blocks(per_block, particles: np.ndarray, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        """``per_block(particles, endpoints, range_max)`` over BLOCK particles at a time, joined."""
        if particles.shape[0] <= BLOCK:
            return per_block(particles, endpoints, range_max)
        return np.concatenate([per_block(particles[i : i + BLOCK], endpoints, range_max)
                               for i in range(0, particles.shape[0], BLOCK)])

    def _likelihood(self, particles: np.ndarray, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        ends, at = self._cells(particles, endpoints)
        return (1.0 + self._table(range_max, "pz3")[ends].sum(axis=1)) * self._allowed[at]

    def _log_product(self, particles: np.ndarray, endpoints: np.ndarray, range_max: float) -> np.ndarray:
        ends, at = self._cells(particles, endpoints)
        return np.where(self._allowed[at] > 0.0, self._table(range_max, "log_pz")[ends].sum(axis=1), -np.inf)

    def end_point_distances(self, pose: np.ndarray, endpoints: np.ndarray) -> np.ndarray:
        """(m,) metres from each base-frame end point, seen from the map-frame ``pose``, to the
        nearest mapped obstacle's edge (capped at ``max_dist``; the cap off the map)."""
        ends, _ = self._cells(np.asarray(pose, dtype=float)[None], endpoints)
        return self.distance.ravel()[ends[0]]

    def pose_allowed(self, particles: np.ndarray) -> np.ndarray:
        """(n,) whether each map-frame pose stands in a known-free cell of the map."""
        u, v, _ = self._grid_frame(particles)
        return self._allowed[self._flat(u, v)] > 0.0

    def pose_possible(self, poses: np.ndarray) -> np.ndarray:
        """(n,) whether each map-frame pose stands where the chair can be: a free cell, or a
        speckle of unobserved floor in one (``OccupancyGrid.floor_holes``). A particle stands on
        free cells only (``pose_allowed``), but the mean of a cloud around a speckle lands in it:
        on a SLAM-like map that read as lost for 1.6 s while 5 cm from the truth."""
        u, v, _ = self._grid_frame(poses)
        return self._possible[self._flat(u, v)] > 0.0

    def _grid_frame(self, particles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, 3) map-frame poses in the padded tables' frame: (u, v) in cells (+1: the border) and
        the yaw relative to the grid (folds the map origin and resolution in once)."""
        grid, res = self.grid, self.grid.resolution
        x0, y0, yaw0 = grid.origin
        c0, s0 = np.cos(yaw0), np.sin(yaw0)
        dx, dy = particles[:, 0] - x0, particles[:, 1] - y0
        return (c0 * dx + s0 * dy) / res + 1.0, (-s0 * dx + c0 * dy) / res + 1.0, particles[:, 2] - yaw0

    def _flat(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Flat indices into the padded tables of cell coordinates (u, v). Truncation equals floor
        for u ≥ 0; anything below lands on border column 0 either way, as anything past the far
        side on the far border."""
        w, h = self.grid.width + 2, self.grid.height + 2
        return np.clip(v.astype(np.intp), 0, h - 1) * w + np.clip(u.astype(np.intp), 0, w - 1)

    def _cells(self, particles: np.ndarray, endpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((n, m) cells of the base-frame ``endpoints`` seen from each particle, (n,) the
        particles' own cells), as flat indices into the padded tables."""
        u, v, yaw = self._grid_frame(particles)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        res = self.grid.resolution
        bx, by = endpoints[:, 0] / res, endpoints[:, 1] / res
        ends = self._flat(u[:, None] + c * bx - s * by, v[:, None] + s * bx + c * by)
        return ends, self._flat(u, v)
