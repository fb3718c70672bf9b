"""Localisation costs: the AMCL sensor update (ours vs a per-particle loop) and the scan matcher.

The world is a 20 m × 20 m map at 5 cm with walls and boxes; scans are 1727-beam 360° casts
(the combined scan's size). Particles are spread 0.5 m / 0.3 rad about the true pose.
"""

from __future__ import annotations

import numpy as np

from tandem.chair_runtime.localisation.amcl import Amcl, AmclParams
from tandem.chair_runtime.localisation.localiser import LocaliserParams
from tandem.chair_runtime.localisation.scan_matcher import Reference, ScanMatcherParams, register
from tandem.chair_runtime.localisation.sensor_model import surface_distance
from tandem.chair_runtime.scan import LaserScan
from tandem.map_tools.raycast import march_rays
from tandem.console.benchmarks import BenchResult, time_per_call
from tandem.map_tools.grid import OccupancyGrid

N_BEAMS = 1727
RANGE_MAX = 8.0
SCAN_PERIOD_S = 0.1  # the lasers' 10 Hz


def per_particle_likelihoods(
    grid: OccupancyGrid, particles: np.ndarray, endpoints: np.ndarray, range_max: float, params: AmclParams
) -> tuple[np.ndarray, np.ndarray]:
    """The straightforward likelihood field: a Python loop over particles, numpy over beams, giving
    amcl's 1 + Σ pz³ and nav2's log Π pz (``likelihood_field_prob``); 0 and −inf for a particle
    that does not stand in a free cell."""
    score, log_product = np.zeros(particles.shape[0]), np.full(particles.shape[0], -np.inf)
    cells = grid.world_to_cell(particles[:, :2])
    inside = grid.in_bounds(cells)
    surface = surface_distance(grid)
    for i, (x, y, yaw) in enumerate(particles):
        if not (inside[i] and grid.free[cells[i, 1], cells[i, 0]]):
            continue
        c, s = np.cos(yaw), np.sin(yaw)
        ex, ey = endpoints[:, 0], endpoints[:, 1]
        hits = np.column_stack([x + c * ex - s * ey, y + s * ex + c * ey])
        cap = params.laser_likelihood_max_dist
        cr = grid.world_to_cell(hits)
        on_map = grid.in_bounds(cr)
        to_face = np.full(hits.shape[0], np.inf)  # off the map: the cap
        in_front = grid.free[cr[on_map, 1], cr[on_map, 0]]  # a free cell's centre is before the face
        to_face[on_map] = surface[cr[on_map, 1], cr[on_map, 0]] + np.where(in_front, -0.5, 0.5) * grid.resolution
        d = np.minimum(to_face, cap)
        pz = params.z_hit * np.exp(-(d**2) / (2 * params.sigma_hit**2)) + params.z_rand / range_max
        score[i], log_product[i] = 1.0 + np.sum(pz**3), np.sum(np.log(pz))
    return score, log_product


def _world() -> OccupancyGrid:
    cells = np.zeros((400, 400), dtype=np.int8)
    cells[:2, :] = cells[-2:, :] = cells[:, :2] = cells[:, -2:] = 100
    for r, c, h, w in [(50, 60, 40, 30), (200, 250, 20, 90), (300, 80, 60, 10), (120, 300, 80, 8), (250, 150, 6, 60)]:
        cells[r : r + h, c : c + w] = 100
    return OccupancyGrid(cells, 0.05)


def _scan(grid: OccupancyGrid, pose: np.ndarray, rng: np.random.Generator) -> LaserScan:
    angles = -np.pi + np.arange(N_BEAMS) * (2 * np.pi / N_BEAMS)
    ranges = march_rays(grid, pose[:2], angles + pose[2], RANGE_MAX) + rng.normal(0.0, 0.01, N_BEAMS)
    return LaserScan(ranges, -np.pi, 2 * np.pi / N_BEAMS, 0.02, RANGE_MAX)


def run(*, quick: bool) -> list[BenchResult]:
    rng = np.random.default_rng(0)
    grid = _world()
    params = LocaliserParams().amcl  # the chair's
    truth = np.array([7.0, 6.0, 0.4])
    scan = _scan(grid, truth, rng)
    amcl = Amcl(grid, params, rng=np.random.default_rng(1))  # its laser model, as the chair weighs particles with it
    endpoints = amcl.field.endpoints(scan, max_beams=params.max_beams)

    min_time = 0.05 if quick else 0.2
    results = []
    for n in (500, 2000, 5000):
        particles = truth + rng.normal(0.0, [0.5, 0.5, 0.3], (n, 3))
        ours = time_per_call(lambda: amcl.log_likelihood(particles, endpoints, RANGE_MAX), min_time_s=min_time)
        n_naive = min(n, 100) if quick else n
        naive_set = particles[:n_naive]
        peer = time_per_call(
            lambda: per_particle_likelihoods(grid, naive_set, endpoints, RANGE_MAX, params),
            min_time_s=min_time,
            repeats=3,
        ) * (n / n_naive)
        note = f"{params.laser_model_type}, {endpoints.shape[0]} beams, 20 m map at 5 cm"
        if n_naive < n:
            note += f"; peer timed on {n_naive} particles and scaled linearly to {n}"
        results.append(
            BenchResult(
                name=f"amcl sensor update, {n} particles",
                ours=ours * 1e3,
                peer=peer * 1e3,
                unit="ms",
                peer_name="per-particle loop (numpy per particle)",
                note=note,
            )
        )

    sm_params = ScanMatcherParams()
    moved = truth + np.array([0.12, -0.05, 0.06])
    reference = Reference.from_points(_scan(grid, truth, rng).points(), sm_params)
    c, s = np.cos(truth[2]), np.sin(truth[2])
    dx, dy = moved[:2] - truth[:2]
    relative = np.array([c * dx + s * dy, -s * dx + c * dy, moved[2] - truth[2]])
    current = _scan(grid, moved, rng).points()

    def one_scan() -> None:
        """Worst case per scan: register against the keyframe, then make this scan the keyframe."""
        register(reference, current, np.zeros(3), sm_params)
        Reference.from_points(current, sm_params)

    t_match = time_per_call(one_scan, min_time_s=min_time)
    error = register(reference, current, np.zeros(3), sm_params).pose - relative
    ref_points = _scan(grid, truth, rng).points()
    peer_pose = point_to_point_icp(ref_points, current)
    t_peer = time_per_call(lambda: point_to_point_icp(ref_points, current), min_time_s=min_time)
    peer_error = peer_pose - relative
    results.append(
        BenchResult(
            name="scan matcher, one scan (keyframe build + PL-ICP)",
            ours=t_match * 1e3,
            peer=t_peer * 1e3,
            unit="ms",
            peer_name="textbook point-to-point ICP (SVD, k-d tree, 30 iterations)",
            note=(
                f"{current.shape[0]} points, prior 13 cm / 3.4° off; error ours {np.hypot(*error[:2]) * 1e3:.2f} mm, "
                f"{np.degrees(abs(error[2])):.3f}°; peer {np.hypot(*peer_error[:2]) * 1e3:.2f} mm, "
                f"{np.degrees(abs(peer_error[2])):.3f}°; budget {SCAN_PERIOD_S * 1e3:.0f} ms per scan"
            ),
        )
    )
    return results


def point_to_point_icp(reference: np.ndarray, points: np.ndarray, iterations: int = 30) -> np.ndarray:
    """The textbook peer (Besl & McKay): nearest-neighbour pairs, closed-form SVD alignment.

    Returns the pose (x, y, yaw) of ``points``' frame in ``reference``'s frame.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(reference)
    rot, trans = np.eye(2), np.zeros(2)
    for _ in range(iterations):
        moved = points @ rot.T + trans
        _, idx = tree.query(moved)
        target = reference[idx]
        mp, mt = moved.mean(axis=0), target.mean(axis=0)
        u, _, vt = np.linalg.svd((moved - mp).T @ (target - mt))
        step = vt.T @ u.T
        if np.linalg.det(step) < 0:
            vt[-1] *= -1
            step = vt.T @ u.T
        rot, trans = step @ rot, step @ (trans - mp) + mt
    return np.array([trans[0], trans[1], np.arctan2(rot[1, 0], rot[0, 0])])
