"""Sensor simulation: one ARTA laser round (1727 beams) by distance-field marching vs fixed steps.

The peer is the naive marcher many simulators use (sample every half cell, first sample in an
obstacle), vectorised the same way so the comparison is of the algorithm, not of numpy use.
"""

from __future__ import annotations

import numpy as np

from tandem.chair_runtime.localisation.combiner import LaserCombiner
from tandem.chair_runtime.sim.lasers import ARTA_RIG
from tandem.map_tools.raycast import march_rays, march_rays_fixed_step
from tandem.console.benchmarks import BenchResult, time_per_call
from tandem.map_tools.grid import OccupancyGrid


def _lab(resolution: float = 0.05) -> OccupancyGrid:
    """A 20 m × 15 m lab with walls, pillars and a partition (rooms the size ARTA drives in)."""
    rows, cols = round(15 / resolution), round(20 / resolution)
    cells = np.zeros((rows, cols), np.int8)
    cells[[0, -1], :] = 100
    cells[:, [0, -1]] = 100
    rng = np.random.default_rng(0)
    for _ in range(30):
        r, c = rng.integers(0, rows - 10), rng.integers(0, cols - 10)
        cells[r : r + rng.integers(2, 10), c : c + rng.integers(2, 10)] = 100
    cells[rows // 2, cols // 4 : 3 * cols // 4] = 100
    cells[rows // 2 - 40 : rows // 2 - 20, cols // 2 - 20 : cols // 2 + 20] = 0
    return OccupancyGrid(cells, resolution)


def run(*, quick: bool) -> list[BenchResult]:
    grid = _lab()
    grid.distance_field  # built once per map; not part of a scan's cost
    origin = np.array([10.0, 6.5])
    angles = np.concatenate([laser.spec.angles + laser.mount.pose[2] for laser in ARTA_RIG.lasers])
    max_range = 8.18
    step = 0.5 * grid.resolution
    min_time = 0.05 if quick else 0.5
    ours = time_per_call(lambda: march_rays(grid, origin, angles, max_range), min_time_s=min_time)
    peer = time_per_call(
        lambda: march_rays_fixed_step(grid, origin, angles, max_range, step=step), min_time_s=min_time
    )
    exact = march_rays(grid, origin, angles, max_range)
    naive = march_rays_fixed_step(grid, origin, angles, max_range, step=step)
    both = np.isfinite(exact) & np.isfinite(naive)
    err = float(np.abs(naive[both] - exact[both]).mean()) if both.any() else float("nan")

    pose = np.array([10.0, 6.5, 0.3])
    scans = [laser.scan(grid, pose, 0.0, None) for laser in ARTA_RIG.lasers]
    combiner = LaserCombiner(ARTA_RIG.poses_by_frame(), range_noise=ARTA_RIG.range_noise)
    poses = [pose] * len(scans)
    compensated = time_per_call(
        lambda: combiner.combine(scans, scan_poses=poses, target_pose=pose, stamp=0.0), min_time_s=min_time
    )
    plain = time_per_call(lambda: combiner.combine(scans, stamp=0.0), min_time_s=min_time)
    return [
        BenchResult(
            "1727-beam scan (ARTA rig, 20×15 m lab, 5 cm)",
            ours * 1e3,
            peer * 1e3,
            "ms",
            peer_name=f"fixed-step marcher ({step * 100:.1f} cm steps)",
            note=f"ours exact to the cell boundary; peer mean error {err * 100:.2f} cm",
        ),
        BenchResult(
            "combine 3 scans to 720 bins, motion-compensated",
            compensated * 1e3,
            plain * 1e3,
            "ms",
            peer_name="same merge without compensation (ROS merger behaviour)",
        ),
    ]
