"""AMCL: motion-model statistics, the likelihood field by hand, resampling, KLD, clustering and
end-to-end localisation (tracking, global, kidnapped) on a small asymmetric simulated room."""

from __future__ import annotations

import numpy as np
import pytest

from tandem.chair_runtime.modes import LocalisationHealth
from tandem.chair_runtime.localisation.amcl import (
    RIVAL_RATIO,
    Amcl,
    AmclParams,
    climb,
    cluster_labels,
    kld_sample_limit,
    low_variance_resample,
    twin_evidence,
)
from tandem.chair_runtime.localisation.motion_model import odometry_deltas, sample_diff_drive
from tandem.chair_runtime.localisation.sensor_model import LikelihoodField
from tandem.chair_runtime.scan import LaserScan
from tandem.map_tools.raycast import march_rays
from tandem.common.errors import InputError
from tandem.common.se2 import between, compose, invert, wrap_angle
from tandem.console.benchmarks.localisation import per_particle_likelihoods
from tandem.map_tools.grid import OccupancyGrid

RES = 0.05
N_BEAMS = 360
RANGE_MAX = 8.0


def room() -> OccupancyGrid:
    """6 m × 4 m room, walls one cell thick, with an L-shaped block and a pillar placed so that no
    rotation or reflection maps the room onto itself."""
    cells = np.zeros((80, 120), dtype=np.int8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 100
    cells[10:20, 85:110] = 100  # L block, bottom right
    cells[10:40, 100:110] = 100
    cells[65:72, 60:67] = 100  # pillar, near the top wall right of centre
    return OccupancyGrid(cells, RES, origin=(-1.0, 0.5, 0.0))


def simulate(grid: OccupancyGrid, pose: np.ndarray, *, rng: np.random.Generator | None = None) -> LaserScan:
    """A 360° scan from ``pose`` (map frame), with 1 cm range noise when ``rng`` is given."""
    angles = -np.pi + np.arange(N_BEAMS) * (2 * np.pi / N_BEAMS)
    ranges = march_rays(grid, pose[:2], angles + pose[2], RANGE_MAX)
    if rng is not None:
        ranges = ranges + rng.normal(0.0, 0.01, ranges.shape)
    return LaserScan(ranges, -np.pi, 2 * np.pi / N_BEAMS, 0.05, RANGE_MAX)


def loop(n: int, *, start: float = 0.0) -> list[np.ndarray]:
    """Poses 0.3 m apart on a 1 m circle in the free middle of the room, facing along it."""
    centre = np.array([1.6, 2.3])
    out = []
    for t in start + 0.3 * np.arange(n):
        out.append(np.array([*(centre + [np.cos(t), np.sin(t)]), float(wrap_angle(t + np.pi / 2))]))
    return out


def run_filter(amcl: Amcl, grid: OccupancyGrid, poses: list[np.ndarray], rng: np.random.Generator):
    """Feed exact odometry (odom starts at the first pose) and noisy scans; return the estimates."""
    estimates = []
    for pose in poses:
        estimates.append(amcl.update(between(poses[0], pose), simulate(grid, pose, rng=rng)))
    return estimates


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.hypot(*(estimate[:2] - truth[:2]))), abs(float(wrap_angle(estimate[2] - truth[2])))


# -- motion model ---------------------------------------------------------------------------------
def test_motion_model_noise_matches_nav2_sqrt_formula() -> None:
    rng = np.random.default_rng(0)
    a1, a2, a3, a4 = 0.1, 0.05, 0.04, 0.02  # small enough that trans never flips sign
    start = np.array([2.0, -1.0, 0.4])
    step = np.array([0.8, 0.1, 0.3])  # in the start frame
    prev, now = np.array([10.0, 3.0, -1.0]), compose(np.array([10.0, 3.0, -1.0]), step)
    moved = sample_diff_drive(np.tile(start, (200_000, 1)), prev, now, alphas=(a1, a2, a3, a4), rng=rng)
    # Recover each sample's (rot1, trans, rot2) relative to the start pose.
    d = moved[:, :2] - start[:2]
    trans = np.hypot(d[:, 0], d[:, 1])
    rot1 = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - start[2])
    rot2 = wrap_angle(moved[:, 2] - start[2] - rot1)
    # Hand-worked: rot1 = atan2(0.1, 0.8), trans = √0.65, rot2 = 0.3 − rot1.
    r1, t, r2 = np.arctan2(0.1, 0.8), np.sqrt(0.65), 0.3 - np.arctan2(0.1, 0.8)
    assert odometry_deltas(prev, now) == pytest.approx((r1, t, r2))
    expected_std = [
        np.sqrt(a1 * r1**2 + a2 * t**2),
        np.sqrt(a3 * t**2 + a4 * r1**2 + a4 * r2**2),
        np.sqrt(a1 * r2**2 + a2 * t**2),
    ]
    for sample, mean, std in zip((rot1, trans, rot2), (r1, t, r2), expected_std):
        assert sample.mean() == pytest.approx(mean, abs=4 * std / np.sqrt(sample.size) + 1e-3)
        assert sample.std() == pytest.approx(std, rel=0.02)
    # The three noises are drawn independently.
    assert abs(np.corrcoef(rot1, trans)[0, 1]) < 0.02 and abs(np.corrcoef(rot1, rot2)[0, 1]) < 0.02
    # ROS 1's "diff" model would use the bracket itself as σ: far narrower for this step.
    assert trans.std() > 3 * (a3 * t**2 + a4 * r1**2 + a4 * r2**2)


def test_motion_model_treats_reverse_like_forward() -> None:
    rng = np.random.default_rng(1)
    alphas = (0.2, 0.2, 0.2, 0.2)
    base = np.zeros((100_000, 3))
    fwd = sample_diff_drive(base, np.zeros(3), np.array([0.4, 0.0, 0.0]), alphas=alphas, rng=rng)
    back = sample_diff_drive(base, np.zeros(3), np.array([-0.4, 0.0, 0.0]), alphas=alphas, rng=rng)
    assert fwd[:, 2].std() == pytest.approx(back[:, 2].std(), rel=0.03)
    assert np.hypot(fwd[:, 0], fwd[:, 1]).std() == pytest.approx(np.hypot(back[:, 0], back[:, 1]).std(), rel=0.03)
    # In-place rotation: no bearing, and rot1 = 0 so only the final turn carries the 0.5 rad.
    spun = sample_diff_drive(base[:1000], np.zeros(3), np.array([0.0, 0.0, 0.5]), alphas=(0, 0, 0, 0), rng=rng)
    assert np.allclose(spun, [0.0, 0.0, 0.5])


# -- sensor model ---------------------------------------------------------------------------------
def test_likelihood_field_by_hand() -> None:
    cells = np.zeros((10, 10), dtype=np.int8)
    cells[5, 7] = 100  # cell centre at (0.75, 0.55) with 0.1 m cells
    grid = OccupancyGrid(cells, 0.1)
    field = LikelihoodField(grid, max_dist=0.5, z_hit=0.5, z_rand=0.5, sigma_hit=0.2)

    def pz(d: float) -> float:
        return 0.5 * np.exp(-(d**2) / 0.08) + 0.5 / 4.0

    # d is measured to the obstacle cell's edge: centre-to-centre distance − half a cell (0.05 m).
    # From (0.05, 0.05, 0) a beam ending at base (0.3, 0.2) lands in cell (3, 2), centre (0.35, 0.25):
    # 0.4 m and 0.3 m from the obstacle centre → 0.5 m between centres → d = 0.45 m.
    particle = np.array([[0.05, 0.05, 0.0]])
    assert field.likelihood(particle, np.array([[0.3, 0.2]]), 4.0) == pytest.approx([1 + pz(0.45) ** 3])
    # Ending in cell (7, 4) (one cell below the obstacle): d = 0.1 − 0.05 m. In the obstacle cell its
    # centre is half a cell behind the face, d = 0 + 0.05 m: the field is symmetric about the face.
    assert field.likelihood(particle, np.array([[0.7, 0.4]]), 4.0) == pytest.approx([1 + pz(0.05) ** 3])
    assert field.likelihood(particle, np.array([[0.72, 0.52]]), 4.0) == pytest.approx([1 + pz(0.05) ** 3])
    # Two beams add; an end point off the map counts as the cap (0.5 m), as does one far inside free space.
    beams = np.array([[0.7, 0.4], [-3.0, 0.0], [0.0, 0.9]])
    assert field.likelihood(particle, beams, 4.0) == pytest.approx([1 + pz(0.05) ** 3 + 2 * pz(0.5) ** 3])
    # Rotating the particle by 90° turns base (0.4, −0.6) into map offset (0.6, 0.4) → cell (6, 4).
    turned = np.array([[0.05, 0.05, np.pi / 2]])
    d = np.hypot(0.1, 0.1) - 0.05
    assert field.likelihood(turned, np.array([[0.4, -0.6]]), 4.0) == pytest.approx([1 + pz(d) ** 3])
    # likelihood_field_prob multiplies the beams' pz (as its log); a particle in the obstacle cell
    # weighs 0 in both models: log 0.
    log_product = field.log_product(np.vstack([particle, [[0.75, 0.55, 0.0]]]), beams, 4.0)
    assert log_product[0] == pytest.approx(np.log(pz(0.05)) + 2 * np.log(pz(0.5))) and log_product[1] == -np.inf


def test_true_pose_scores_highest_and_matches_per_particle_reference() -> None:
    grid = room()
    truth = np.array([1.2, 2.0, 0.7])
    scan = simulate(grid, truth)
    params = AmclParams()
    field = LikelihoodField(
        grid, max_dist=params.laser_likelihood_max_dist, z_hit=0.5, z_rand=0.5, sigma_hit=0.2
    )
    endpoints = field.endpoints(scan, max_beams=60)
    assert endpoints.shape == (60, 2)
    shifts = np.array([[0, 0, 0], [0.2, 0, 0], [0, -0.2, 0], [0.15, 0.15, 0], [0, 0, 0.1], [0, 0, -0.1]])
    scores = field.likelihood(truth + shifts, endpoints, RANGE_MAX)
    # (d is to the obstacle cell's edge, so 0.2 m off costs a little less than to its centre: 0.80)
    assert np.argmax(scores) == 0 and (scores[1:] < 0.85 * scores[0]).all()
    rng = np.random.default_rng(2)
    cloud = truth + rng.normal(0, [1.0, 1.0, 0.5], (300, 3))
    cloud[:5, :2] += 40.0  # wholly off the map
    ref_score, ref_log_product = per_particle_likelihoods(grid, cloud, endpoints, RANGE_MAX, params)
    assert field.likelihood(cloud, endpoints, RANGE_MAX) == pytest.approx(ref_score, rel=1e-12)
    assert field.log_product(cloud, endpoints, RANGE_MAX) == pytest.approx(ref_log_product, rel=1e-12)


def solid_room() -> OccupancyGrid:
    """The room inside a solid exterior 6 m thick (as CAD maps and filled-in SLAM maps are drawn:
    the region beside an L-shaped hall's arm is such a block)."""
    inner = room().cells
    cells = np.full((inner.shape[0] + 240, inner.shape[1] + 240), 100, dtype=np.int8)
    cells[120:-120, 120:-120] = inner
    return OccupancyGrid(cells, RES, origin=(-7.0, -5.5, 0.0))


def test_a_pose_inside_the_solid_outscores_the_truth_unless_it_is_weighted_out() -> None:
    """From inside a filled region every beam ends on an obstacle: nav2's field (distance to any
    occupied cell) scores it above the truth. Here a pose not in a free cell (occupied, unknown,
    off the map) weighs 0, and, rule aside, an end point inside the solid is scored by its depth
    below the surface, so the same pose scores below the truth even without the rule."""
    grid = solid_room()
    truth = np.array([1.2, 2.0, 0.7])
    field = LikelihoodField(grid, max_dist=2.0, z_hit=0.5, z_rand=0.5, sigma_hit=0.2)
    endpoints = field.endpoints(simulate(grid, truth), max_beams=60)
    in_solid = np.array([[-4.0, -2.5, 0.0], [-4.0, 6.0, 1.0]])  # deep in the exterior
    unknown = grid.cells.copy()
    unknown[grid.world_to_cell(truth[None, :2])[0, 1], grid.world_to_cell(truth[None, :2])[0, 0]] = -1
    def nav2(pose: np.ndarray) -> float:  # 1 + Σ pz³ with d to the nearest occupied cell's edge
        c, s_ = np.cos(pose[2]), np.sin(pose[2])
        hits = pose[:2] + endpoints @ np.array([[c, s_], [-s_, c]])
        d = np.clip(grid.distance_at(hits, outside=np.inf) - RES / 2, 0.0, 2.0)
        return 1.0 + float(np.sum((0.5 * np.exp(-d**2 / 0.08) + 0.5 / 8.0) ** 3))

    assert all(nav2(p) > nav2(truth) for p in in_solid)  # the flaw: inside the wall beats the truth
    unruled = LikelihoodField(grid, max_dist=2.0, z_hit=0.5, z_rand=0.5, sigma_hit=0.2)
    unruled._allowed = np.ones_like(unruled._allowed)  # the pose rule off: the surface field alone
    assert (unruled.likelihood(in_solid, endpoints, 8.0) < unruled.likelihood(truth[None], endpoints, 8.0)).all()
    scores = field.likelihood(np.vstack([truth, in_solid]), endpoints, 8.0)
    assert scores[0] > 1.0 and (scores[1:] == 0.0).all()
    assert field.pose_allowed(np.vstack([truth, in_solid, [[100.0, 100.0, 0.0]]])).tolist() == [True, False, False, False]
    field_u = LikelihoodField(OccupancyGrid(unknown, RES, origin=grid.origin), max_dist=2.0, z_hit=0.5, z_rand=0.5,
                              sigma_hit=0.2)
    assert field_u.likelihood(truth[None], endpoints, 8.0)[0] == 0.0  # an unknown cell is not free either


def test_a_cloud_wholly_inside_the_solid_is_replaced_by_free_space_poses() -> None:
    grid = solid_room()
    truth = np.array([1.2, 2.0, 0.7])
    amcl = Amcl(grid, AmclParams(max_particles=500, min_particles=100, recovery_alpha_slow=0.001,
                                 recovery_alpha_fast=0.1), rng=np.random.default_rng(4))
    amcl.set_initial_pose(np.array([-4.0, 6.0, 0.0]), np.diag([0.05, 0.05, 0.01]))  # wrongly, in the wall
    rng = np.random.default_rng(5)
    odom = np.zeros(3)
    for k in range(6):
        odom = odom + np.array([0.06, 0.0, 0.0])  # past the update gate each time
        amcl.update(odom, simulate(grid, truth, rng=rng))
    field = LikelihoodField(grid, max_dist=2.0, z_hit=0.5, z_rand=0.5, sigma_hit=0.2)
    assert field.pose_allowed(amcl.particles).mean() > 0.9  # the impossible cloud is gone
    assert field.pose_allowed(amcl.estimate().pose[None])[0]


def test_a_speckle_of_unobserved_floor_is_no_impossible_place_for_the_estimate() -> None:
    """SLAM maps are speckled with unknown cells amid the floor. Particles stand on free cells
    only, but the cloud's mean can land on a speckle: that is no wall. Unknown that reaches the
    map's edge (the outside), a shelf's unmapped inside (no free cell beside it) and a patch
    bigger than FLOOR_HOLE_MAX_M2 stay impossible."""
    from dataclasses import replace

    from tandem.chair_runtime.modes import LocalisationHealth as H
    from tandem.map_tools.grid import FLOOR_HOLE_MAX_M2

    cells = np.full((100, 140), -1, dtype=np.int8)  # unknown outside, 7 m × 5 m at 5 cm
    cells[10:90, 10:130] = 100
    cells[11:89, 11:129] = 0  # the room, walls one cell thick
    cells[40:42, 30:32] = -1  # a speckle of 2 × 2 cells amid the floor
    cells[20:30, 100:110] = 100
    cells[23:27, 103:107] = -1  # inside a solid block: no free cell beside it
    cells[60:85, 60:85] = -1  # 1.56 m² of unknown amid the floor: more than a speckle
    grid = OccupancyGrid(cells, RES, origin=(0.0, 0.0, 0.0))
    assert 25 * 25 * RES**2 > FLOOR_HOLE_MAX_M2
    holes = grid.floor_holes
    assert holes.sum() == 4 and holes[40:42, 30:32].all()
    field = LikelihoodField(grid, max_dist=2.0, z_hit=0.5, z_rand=0.5, sigma_hit=0.2)
    at = lambda row, col: [(col + 0.5) * RES, (row + 0.5) * RES, 0.0]  # noqa: E731 — a cell's centre
    poses = np.array([at(50, 50), at(40, 30), at(25, 105), at(72, 72), at(5, 5), at(10, 50)])
    assert field.pose_possible(poses).tolist() == [True, True, False, False, False, False]
    assert field.pose_allowed(poses).tolist() == [True, False, False, False, False, False]  # particles: free only
    amcl = Amcl(grid, AmclParams(max_particles=500, min_particles=100), rng=np.random.default_rng(1))
    amcl.set_initial_pose(np.array(at(40, 30)), np.diag([0.01, 0.01, 0.001]))
    estimate = amcl.update(np.zeros(3), simulate(grid, np.array(at(40, 30)), rng=np.random.default_rng(2)))
    assert estimate.pose_free and estimate.health is H.CONVERGED
    assert replace(estimate, pose_free=False).health is H.LOST


def test_health_is_lost_converged_or_uncertain_by_the_scan_and_the_clusters() -> None:
    from tandem.chair_runtime.localisation.amcl import localisation_health
    from tandem.chair_runtime.modes import LocalisationHealth as H

    grid = room()
    truth = np.array([1.2, 2.0, 0.7])
    amcl = Amcl(grid, AmclParams(max_particles=500, min_particles=100), rng=np.random.default_rng(1))
    amcl.set_initial_pose(truth, np.diag([0.01, 0.01, 0.001]))
    good = amcl.update(np.zeros(3), simulate(grid, truth, rng=np.random.default_rng(2)))
    assert good.health is H.CONVERGED and good.explained > 0.8 and good.pose_free
    # the same cloud, 1.5 m and 90° away from where the scan was taken: the map disagrees
    amcl.set_initial_pose(truth + [0.0, 1.5, np.pi / 2], np.diag([0.01, 0.01, 0.001]))
    wrong = amcl.update(np.zeros(3), simulate(grid, truth, rng=np.random.default_rng(2)))
    assert wrong.explained < 1 / 3 and wrong.health is H.LOST
    assert localisation_health(None) is H.LOST
    from dataclasses import replace
    assert replace(good, cluster_weight=0.6).health is H.UNCERTAIN  # a second hypothesis alive
    assert replace(good, pose_free=False).health is H.LOST
    # one cluster, but smeared: σ along its widest axis beyond 0.25 m is not one pose yet
    assert good.spread_m == pytest.approx(0.1, rel=0.2)  # the initial σ √0.01
    smeared = Amcl(grid, AmclParams(max_particles=500, min_particles=100), rng=np.random.default_rng(1))
    smeared.set_initial_pose(truth, np.diag([0.4**2, 0.05**2, 0.001]))
    wide = smeared.estimate()
    assert wide.n_clusters == 1 and wide.spread_m == pytest.approx(0.4, rel=0.15)
    assert replace(wide, explained=good.explained).health is H.UNCERTAIN
    assert replace(good, spread_m=0.2).health is H.CONVERGED


def test_endpoints_skip_invalid_beams_and_subsample_evenly() -> None:
    grid = room()
    ranges = np.full(100, 2.0)
    ranges[::2] = np.inf
    ranges[1] = np.nan
    ranges[3] = RANGE_MAX  # at range max: skipped
    scan = LaserScan(ranges, 0.0, 0.01, 0.05, RANGE_MAX)
    field = LikelihoodField(grid, max_dist=2.0, z_hit=0.5, z_rand=0.5, sigma_hit=0.2)
    points = field.endpoints(scan, max_beams=1000)
    assert points.shape == (48, 2)
    assert np.allclose(np.hypot(points[:, 0], points[:, 1]), 2.0)
    sub = field.endpoints(scan, max_beams=10)
    angles = np.arctan2(sub[:, 1], sub[:, 0])
    assert sub.shape == (10, 2) and angles[0] == pytest.approx(0.05) and angles[-1] == pytest.approx(0.99)
    # A laser mounted 0.5 m ahead and turned 90° left: beam 5 (0.05 rad) ends at base (0.5, 0) + R·(…)
    mounted = field.endpoints(scan, max_beams=1000, laser_pose=np.array([0.5, 0.0, np.pi / 2]))
    assert mounted[0] == pytest.approx([0.5 - 2.0 * np.sin(0.05), 2.0 * np.cos(0.05)])


# -- resampling, KLD, clusters --------------------------------------------------------------------
def test_low_variance_resampling_copies_in_proportion_to_weight() -> None:
    rng = np.random.default_rng(3)
    w = rng.random(50) ** 3
    w /= w.sum()
    n = 1000
    mean_copies = np.zeros(w.size)
    for _ in range(400):
        copies = np.bincount(low_variance_resample(w, n, rng), minlength=w.size)
        # Systematic resampling: every particle gets ⌊n·w⌋ or ⌈n·w⌉ copies.
        assert ((copies >= np.floor(n * w)) & (copies <= np.ceil(n * w))).all()
        mean_copies += copies / 400
    assert mean_copies == pytest.approx(n * w, abs=0.1)
    with pytest.raises(InputError):
        low_variance_resample(np.zeros(4), 4, rng)


def test_kld_limit_by_hand_and_growing_with_spread() -> None:
    # k = 10: b = 2/81, x = 1 − b + √b·0.99, n = ⌈9 / 0.1 · x³⌉ = 131.
    b = 2 / 81
    assert int(np.ceil(90 * (1 - b + np.sqrt(b) * 0.99) ** 3)) == 131
    assert kld_sample_limit(10, pf_err=0.05, pf_z=0.99, min_particles=1, max_particles=5000) == 131
    assert kld_sample_limit(1, pf_err=0.05, pf_z=0.99, min_particles=500, max_particles=2000) == 2000
    k = np.arange(2, 400)
    limits = kld_sample_limit(k, pf_err=0.05, pf_z=0.99, min_particles=1, max_particles=10**9)
    assert (np.diff(limits) > 0).all()

    grid = room()
    counts = []
    for sigma in (0.02, 0.5, 1.5):
        amcl = Amcl(grid, AmclParams(max_particles=5000, min_particles=100), rng=np.random.default_rng(4))
        amcl.set_initial_pose(np.array([1.6, 2.3, 0.0]), np.diag([sigma**2, sigma**2, (sigma / 2) ** 2]))
        amcl.update(np.zeros(3), simulate(grid, np.array([1.6, 2.3, 0.0])))
        counts.append(amcl.particles.shape[0])
    assert counts[0] == 101  # one bin's worth: amcl stops at the first draw beyond min_particles
    assert counts[0] < counts[1] < counts[2] <= 5000


def test_clusters_join_neighbouring_bins_and_wrap_yaw() -> None:
    rng = np.random.default_rng(5)
    blob_a = np.column_stack([rng.normal(1.0, 0.2, 300), rng.normal(1.0, 0.2, 300), rng.normal(np.pi, 0.05, 300)])
    blob_a[:, 2] = wrap_angle(blob_a[:, 2])  # straddles ±π
    blob_b = np.column_stack([rng.normal(6.0, 0.2, 100), rng.normal(1.0, 0.2, 100), rng.normal(0.0, 0.05, 100)])
    labels, n = cluster_labels(np.concatenate([blob_a, blob_b]))
    assert n == 2
    assert len(set(labels[:300])) == 1 and len(set(labels[300:])) == 1 and labels[0] != labels[-1]


def test_scan_consistent_random_poses_explain_the_scan() -> None:
    """random_pose_candidates = 1 is nav2's uniform draw; 100 keeps the best 1 % of uniform poses
    by the current scan, which finds the neighbourhood of the truth among 50 draws."""
    grid = room()
    truth = np.array([1.2, 2.0, 0.7])
    scan = simulate(grid, truth, rng=np.random.default_rng(1))
    scores = {}
    for k in (1, 100):
        amcl = Amcl(grid, AmclParams(random_pose_candidates=k), rng=np.random.default_rng(3))
        endpoints = amcl.field.endpoints(scan, max_beams=60)
        poses = amcl._scan_consistent_poses(50, endpoints, RANGE_MAX)
        assert poses.shape == (50, 3) and grid.free[tuple(grid.world_to_cell(poses[:, :2])[:, ::-1].T)].all()
        scores[k] = amcl.field.likelihood(poses, endpoints, RANGE_MAX)
        errors = np.array([pose_error(p, truth) for p in poses])
        near = (errors[:, 0] < 0.3) & (errors[:, 1] < np.radians(10))
        assert near.any() == (k == 100)
    assert np.median(scores[100]) > 2.0 * np.median(scores[1])


def test_estimate_is_heaviest_cluster_mean_with_covariance_of_all() -> None:
    grid = room()
    amcl = Amcl(grid, rng=np.random.default_rng(6))
    amcl.set_initial_pose(np.array([0.5, 1.5, 0.2]), np.diag([1e-4, 1e-4, 1e-4]))
    est = amcl.estimate()
    assert est is not None and est.n_clusters == 1 and est.converged
    assert est.pose == pytest.approx([0.5, 1.5, 0.2], abs=2e-3)
    assert np.sqrt(np.diag(est.covariance)) == pytest.approx([0.01, 0.01, 0.01], rel=0.1)


# -- end to end -----------------------------------------------------------------------------------
LOW_NOISE = dict(alpha1=0.05, alpha2=0.05, alpha3=0.05, alpha4=0.05)


def test_tracks_from_a_noisy_initial_pose() -> None:
    grid, rng = room(), np.random.default_rng(7)
    poses = loop(30)
    amcl = Amcl(grid, AmclParams(**LOW_NOISE), rng=rng)
    amcl.set_initial_pose(poses[0] + [0.25, -0.2, 0.15], np.diag([0.3**2, 0.3**2, 0.2**2]))
    estimates = run_filter(amcl, grid, poses, rng)
    assert all(e is not None for e in estimates)  # each step moves 0.3 m > update_min_d
    errors = [pose_error(e.pose, p) for e, p in zip(estimates[-10:], poses[-10:])]
    assert max(d for d, _ in errors) < 0.15 and max(a for _, a in errors) < 0.1


def test_global_localisation_converges() -> None:
    grid, rng = room(), np.random.default_rng(8)
    poses = loop(40)
    amcl = Amcl(grid, AmclParams(**LOW_NOISE, max_particles=5000), rng=rng)
    amcl.global_localisation()
    free_xy = grid.cell_to_world(np.argwhere(grid.free)[:, ::-1])
    assert amcl.particles[:, 0].min() >= free_xy[:, 0].min() - RES and amcl.particles.shape == (5000, 3)
    estimates = run_filter(amcl, grid, poses, rng)
    dist, ang = pose_error(estimates[-1].pose, poses[-1])
    assert dist < 0.15 and ang < 0.1


def test_global_localisation_places_particles_at_the_first_scan_and_restarts_averages() -> None:
    """The first scan replaces the uniform spread by scan-consistent poses (weights uniform, no
    resample); once the filter converges w_slow / w_fast restart, so that w_slow is the tracking
    likelihood and not the uniform cloud's."""
    grid, rng = room(), np.random.default_rng(8)
    poses = [loop(1, start=0.1 * i)[0] for i in range(80)]  # 0.1 m steps: nav2's converged test
    # (every particle within 0.5 m of the mean) is not met with the room tests' 0.3 m ones
    amcl = Amcl(grid, AmclParams(**LOW_NOISE, max_particles=3000, random_pose_candidates=20,
                                 update_min_d=0.05, update_min_a=0.05,
                                 recovery_alpha_slow=0.001, recovery_alpha_fast=0.1), rng=rng)
    amcl.global_localisation()
    uniform = amcl.particles.copy()
    scan = simulate(grid, poses[0], rng=rng)
    endpoints = amcl.field.endpoints(scan, max_beams=60)
    amcl.update(np.zeros(3), scan)
    assert amcl.particles.shape == (3000, 3) and np.all(amcl.weights == 1.0 / 3000)
    before, after = (np.median(amcl.field.likelihood(p, endpoints, RANGE_MAX)) for p in (uniform, amcl.particles))
    assert after > 1.5 * before
    assert amcl._w_slow == 0.0  # that scan placed the particles; it did not weigh them
    w_slow_at_start = None
    for i, pose in enumerate(poses[1:-1], start=1):
        estimate = amcl.update(between(poses[0], pose), simulate(grid, pose, rng=rng))
        w_slow_at_start = amcl._w_slow if w_slow_at_start is None else w_slow_at_start
        if estimate.converged:
            break
    assert estimate.converged and pose_error(estimate.pose, pose)[0] < 0.15
    assert amcl._w_slow == amcl._w_fast == 0.0
    amcl.update(between(poses[0], poses[i + 1]), simulate(grid, poses[i + 1], rng=rng))
    assert amcl._w_slow == amcl._w_fast > 1.5 * w_slow_at_start  # restarted at the tracking level


def test_kidnapped_robot_recovers_only_with_random_injection() -> None:
    """Injection with probability max(0, 1 − w_fast/w_slow): a kidnap drops the likelihood, w_fast
    falls below w_slow, random free-space poses are drawn and one near the truth takes over.
    With the alphas at 0 (nav2's default) nothing is drawn and the filter stays lost."""
    grid = room()
    final_error, injected = {}, {}
    for recovery in (False, True):
        rng = np.random.default_rng(9)
        params = AmclParams(
            **LOW_NOISE,
            recovery_alpha_slow=0.001 if recovery else 0.0,
            recovery_alpha_fast=0.1 if recovery else 0.0,
        )
        amcl = Amcl(grid, params, rng=rng)
        poses = loop(15)
        amcl.set_initial_pose(poses[0], np.diag([0.05**2, 0.05**2, 0.03**2]))
        run_filter(amcl, grid, poses, rng)
        assert pose_error(amcl.estimate().pose, poses[-1])[0] < 0.15
        # Kidnap: carried half way round the loop while odometry carries on as if nothing happened.
        odom_at_kidnap = between(poses[0], poses[-1])
        carried = loop(60, start=0.3 * 15 + np.pi)
        injected[recovery] = 0
        for pose in carried:
            amcl.update(compose(odom_at_kidnap, between(carried[0], pose)), simulate(grid, pose, rng=rng))
            injected[recovery] += int(np.count_nonzero(amcl.injected))
        final_error[recovery] = pose_error(amcl.estimate().pose, carried[-1])[0]
    assert injected[False] == 0 < injected[True]
    assert final_error[True] < 0.2 and final_error[False] > 0.5


def test_selective_resampling_waits_for_uneven_weights_and_meanwhile_multiplies_the_evidence() -> None:
    """resample_threshold 0.5: while the effective sample size 1 / Σ wᵢ² stays at least half the
    particles nothing is resampled and the weights are the normalised product of the scans'
    likelihoods; once it falls below, or once recovery wants random poses, the filter resamples
    (KLD shrinks the cloud), as it does at every update with the threshold at 0 (nav2)."""
    grid = room()
    still = dict(alpha1=0.0, alpha2=0.0, alpha3=0.0, alpha4=0.0)
    truth, cov = np.array([1.6, 2.3, 0.0]), np.diag([0.02**2, 0.02**2, 0.01**2])
    odom = [np.zeros(3), np.array([0.3, 0.0, 0.0]), np.array([0.6, 0.0, 0.0])]
    scans = [simulate(grid, truth + o) for o in odom]
    counts = {}
    for threshold in (0.0, 0.5):
        amcl = Amcl(grid, AmclParams(**still, resample_threshold=threshold), rng=np.random.default_rng(4))
        amcl.set_initial_pose(truth, cov)
        expected = np.ones(amcl.particles.shape[0])
        for o, scan in zip(odom, scans):
            amcl.update(o, scan)
            if threshold:  # the same particles, moved: each weight the product of its likelihoods
                ends = amcl.field.endpoints(scan, max_beams=amcl.params.max_beams)
                expected = expected * amcl.field.likelihood(amcl.particles, ends, RANGE_MAX)
        counts[threshold] = amcl.particles.shape[0]
        if threshold:
            ess = 1.0 / np.sum(amcl.weights**2)
            assert ess >= 0.5 * counts[threshold]
            assert amcl.weights == pytest.approx(expected / expected.sum(), rel=1e-9)
    assert counts[0.5] == AmclParams().max_particles > counts[0.0]  # nav2's way resampled (and KLD shrank it)

    # likelihood_field_prob: each weight the product over the scans of (Π pz)^power; the first
    # update sets both recovery averages to that factor's mean under the (uniform) prior.
    amcl = Amcl(grid, AmclParams(**still, resample_threshold=0.5, laser_model_type="likelihood_field_prob",
                                 likelihood_power=0.3), rng=np.random.default_rng(4))
    amcl.set_initial_pose(truth, cov)
    log_expected = np.zeros(amcl.particles.shape[0])
    for k, (o, scan) in enumerate(zip(odom, scans)):
        ends = amcl.field.endpoints(scan, max_beams=amcl.params.max_beams)
        amcl.update(o, scan)
        log_factor = 0.3 * amcl.field.log_product(amcl.particles, ends, RANGE_MAX)
        log_expected += log_factor
        if k == 0:
            assert amcl._w_slow == amcl._w_fast == pytest.approx(np.exp(log_factor).mean(), rel=1e-9)
    expected = np.exp(log_expected - log_expected.max())
    assert amcl.weights == pytest.approx(expected / expected.sum(), rel=1e-9)

    # A wide cloud: the scans weigh it unevenly, and once the weights are uneven enough it resamples.
    amcl = Amcl(grid, AmclParams(**still, resample_threshold=0.5), rng=np.random.default_rng(5))
    amcl.set_initial_pose(truth, np.diag([0.5**2, 0.5**2, 0.3**2]))
    resampled = []
    for o, scan in zip(odom, scans):
        amcl.update(o, scan)
        n = amcl.weights.size
        resampled.append(bool(np.allclose(amcl.weights, 1.0 / n)))
        if not resampled[-1]:  # kept: still at least half effective
            assert 1.0 / np.sum(amcl.weights**2) >= 0.5 * n
    assert any(resampled)

    # Recovery wants random poses (w_fast far below w_slow): resampled however even the weights.
    amcl = Amcl(grid, AmclParams(**still, resample_threshold=0.5, recovery_alpha_slow=0.001, recovery_alpha_fast=0.1),
                rng=np.random.default_rng(6))
    amcl.set_initial_pose(truth, cov)
    amcl.update(odom[0], scans[0])
    assert not amcl.injected.any()
    amcl._w_slow *= 100.0
    amcl.update(odom[1], scans[1])
    assert amcl.injected.mean() > 0.5


# -- gating and bad input -------------------------------------------------------------------------
def test_update_gating_and_estimate_before_first_update() -> None:
    grid = room()
    amcl = Amcl(grid, rng=np.random.default_rng(10))
    assert amcl.estimate() is None
    assert amcl.update(np.zeros(3), simulate(grid, np.array([1.6, 2.3, 0.0]))) is None  # uninitialised
    amcl.set_initial_pose(np.array([1.6, 2.3, 0.0]), np.diag([0.01, 0.01, 0.01]))
    assert amcl.estimate() is not None
    scan = simulate(grid, np.array([1.6, 2.3, 0.0]))
    assert amcl.update(np.zeros(3), scan) is not None  # the first scan is always used
    assert amcl.update(np.array([0.2, 0.2, 0.15]), scan) is None  # under 0.25 m and 0.2 rad
    assert amcl.update(np.array([0.26, 0.0, 0.0]), scan) is not None
    assert amcl.update(np.array([0.26, 0.0, 0.21]), scan) is not None


def test_scans_without_valid_beams_leave_weights_alone() -> None:
    grid = room()
    amcl = Amcl(grid, AmclParams(alpha1=0, alpha2=0, alpha3=0, alpha4=0), rng=np.random.default_rng(11))
    amcl.set_initial_pose(np.array([1.6, 2.3, 0.0]), np.diag([0.04, 0.04, 0.01]))
    amcl.update(np.zeros(3), simulate(grid, np.array([1.6, 2.3, 0.0])))
    # Uneven weights, so that "unchanged" is not trivially "uniform".
    amcl._weights = weights = np.random.default_rng(0).dirichlet(np.ones(amcl.particles.shape[0]))
    before = amcl.particles.copy()
    odom = np.zeros(3)
    for ranges in (np.full(N_BEAMS, np.nan), np.full(N_BEAMS, np.inf), np.full(N_BEAMS, RANGE_MAX)):
        odom = odom + [0.3, 0.0, 0.0]
        est = amcl.update(odom, LaserScan(ranges, -np.pi, 2 * np.pi / N_BEAMS, 0.05, RANGE_MAX))
        assert est is not None
        assert np.array_equal(amcl.weights, weights)
    # Noise-free motion model: the particles just drove 0.9 m along their headings.
    heading = np.column_stack([np.cos(before[:, 2]), np.sin(before[:, 2]), np.zeros(len(before))])
    assert amcl.particles == pytest.approx(before + 0.9 * heading)


def test_bad_inputs_raise_input_error() -> None:
    with pytest.raises(InputError):
        OccupancyGrid(np.zeros((0, 0), dtype=np.int8), 0.05)
    with pytest.raises(InputError, match="no free cells"):
        Amcl(OccupancyGrid(np.full((10, 10), 100, dtype=np.int8), 0.05), rng=np.random.default_rng())
    with pytest.raises(InputError, match="no free cells"):
        Amcl(OccupancyGrid(np.full((10, 10), -1, dtype=np.int8), 0.05), rng=np.random.default_rng())
    amcl = Amcl(room(), rng=np.random.default_rng(12))
    with pytest.raises(InputError, match="covariance"):
        amcl.set_initial_pose(np.zeros(3), np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(InputError, match="initial pose"):
        amcl.set_initial_pose(np.array([0.0, np.nan, 0.0]), np.eye(3))
    amcl.set_initial_pose(np.array([1.6, 2.3, 0.0]), np.eye(3) * 0.01)
    with pytest.raises(InputError, match="odom pose"):
        amcl.update(np.zeros(2), simulate(room(), np.array([1.6, 2.3, 0.0])))
    with pytest.raises(InputError, match="min_particles"):
        AmclParams(min_particles=600, max_particles=500)
    with pytest.raises(InputError, match="sigma_hit"):
        AmclParams(sigma_hit=0.0)
    with pytest.raises(InputError, match="laser_model_type must be one of likelihood_field, likelihood_field_prob, got 'beam'"):
        AmclParams(laser_model_type="beam")
    with pytest.raises(InputError, match="likelihood_power"):
        AmclParams(likelihood_power=0.0)


# -- rivals: a symmetric room's twin ---------------------------------------------------------------
def symmetric_room() -> OccupancyGrid:
    """room() made point-symmetric about its centre: every pose has a twin turned by 180°."""
    cells = room().cells.copy()
    cells = np.maximum(cells, cells[::-1, ::-1])
    return OccupancyGrid(cells, RES, origin=(-1.0, 0.5, 0.0))


def twin_of(grid: OccupancyGrid, pose: np.ndarray) -> np.ndarray:
    x0, x1, y0, y1 = grid.extent
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return np.array([2 * cx - pose[0], 2 * cy - pose[1], float(wrap_angle(pose[2] + np.pi))])


@pytest.mark.parametrize(("symmetric", "seed"), [(True, 3), (True, 4), (False, 3)])
def test_a_global_start_in_a_symmetric_room_says_uncertain_and_an_asymmetric_one_converges(
        symmetric: bool, seed: int) -> None:
    """Seed 4: the estimate flips between the twins' equal clusters, and each flip must carry the
    twin on by the transform (where it is now), not by where it stood a step ago."""
    grid = symmetric_room() if symmetric else room()
    rng = np.random.default_rng(seed)
    amcl = Amcl(grid, AmclParams(**LOW_NOISE, max_particles=5000, random_pose_candidates=20, rival_check_every=5),
                rng=rng)
    amcl.global_localisation()
    poses = loop(150 if symmetric else 40)  # 45 m round and round: the twins' evidence must not wander to 9 : 1
    estimates = run_filter(amcl, grid, poses, rng)
    last = estimates[-1]
    truth = poses[-1]
    if symmetric:  # it may sit on either twin, but it must never say it is sure
        on = min(pose_error(last.pose, truth)[0], pose_error(last.pose, twin_of(grid, truth))[0])
        assert on < 0.15
        assert last.twins >= 1 and last.health is LocalisationHealth.UNCERTAIN
        assert not any(e is not None and e.health is LocalisationHealth.CONVERGED for e in estimates)
    else:
        assert pose_error(last.pose, truth)[0] < 0.15
        assert last.rival < RIVAL_RATIO and last.twins == 0 and last.health is LocalisationHealth.CONVERGED


def test_a_live_far_cluster_is_a_rival_even_when_the_random_candidates_miss_it() -> None:
    """With one random candidate a search, only the filter's own clusters can put the twin up."""
    grid = symmetric_room()
    for seed in (5, 6):
        rng = np.random.default_rng(seed)
        amcl = Amcl(grid, AmclParams(**LOW_NOISE, max_particles=5000, random_pose_candidates=20, rival_check_every=1,
                                     rival_candidates=1), rng=rng)
        amcl.global_localisation()
        poses, alive = loop(12), 0
        for pose in poses:
            estimate = amcl.update(between(poses[0], pose), simulate(grid, pose, rng=rng))
            twin = twin_of(grid, estimate.pose)
            if amcl.weights[np.hypot(*(amcl.particles[:, :2] - twin[:2]).T) < 0.3].sum() >= 0.2:
                alive += 1  # the other twin holds a fifth of the cloud: it must be the rival
                assert estimate.rival >= RIVAL_RATIO and estimate.health is LocalisationHealth.UNCERTAIN
        assert alive >= 2


def test_a_cluster_without_weight_is_no_rival_candidate() -> None:
    """Particles weighed 0 (in a wall) linger until a resample: their cluster has no mean."""
    grid = room()
    amcl = Amcl(grid, AmclParams(rival_check_every=1), rng=np.random.default_rng(3))
    amcl.set_initial_pose(np.array([1.6, 2.3, 0.0]), np.diag([0.02**2, 0.02**2, 0.01**2]))
    far = amcl.particles.copy()
    far[:, 0] += 3.0
    amcl._particles = np.vstack([amcl.particles, far])
    amcl._weights = np.concatenate([np.full(far.shape[0], 1.0 / far.shape[0]), np.zeros(far.shape[0])])
    with np.errstate(all="raise"):
        means = amcl._cluster_means()
    assert means.shape == (1, 3) and np.hypot(*(means[0, :2] - [1.6, 2.3])) < 0.05


def test_rivals_are_not_searched_from_a_given_pose_and_the_search_leaves_the_filter_stream_alone() -> None:
    grid = symmetric_room()
    poses = loop(20)
    runs = []
    for every in (0, 5):
        rng = np.random.default_rng(4)
        amcl = Amcl(grid, AmclParams(**LOW_NOISE, rival_check_every=every), rng=rng)
        amcl.set_initial_pose(poses[0], np.diag([0.01, 0.01, 0.01]))
        runs.append(run_filter(amcl, grid, poses, rng))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a.pose, b.pose)
        assert a.rival == b.rival == 0.0  # the operator's pose, carried by tracking, rules the twin out


def test_climb_finds_the_peak_of_a_smooth_score() -> None:
    peak = np.array([1.0, -2.0, 0.3])
    score = lambda p: -np.sum((p - peak) ** 2, axis=1)  # noqa: E731
    found, scores = climb(np.array([[0.7, -1.8, 0.2], [1.3, -2.1, 0.45]]), score)
    np.testing.assert_allclose(found, np.tile(peak, (2, 1)), atol=0.01)
    np.testing.assert_allclose(scores, score(found), atol=1e-12)  # the scores of the poses reached


# -- twins: a rival followed scan by scan ----------------------------------------------------------
def test_twin_evidence_is_the_refined_log_likelihood_difference_and_carries_the_map() -> None:
    a, b = np.array([1.0, 2.0, 0.1]), np.array([-3.0, 0.5, 2.0])  # the two peaks, heights 5 and 3

    def score(q: np.ndarray) -> np.ndarray:
        peaks = [h - 10.0 * np.sum((q - c) ** 2, axis=1) for c, h in ((a, 5.0), (b, 3.0))]
        return np.where(q[:, 0] > 4.0, -np.inf, np.maximum(*peaks))  # x > 4 m: where the chair cannot stand

    pose = a + [0.04, -0.03, 0.01]  # both a little off their peaks: each is refined onto its own
    twin_map = compose(b + [0.05, 0.02, -0.02], invert(pose))
    evidence, twin, carried = twin_evidence(pose, twin_map, score)
    assert evidence == pytest.approx(5.0 - 3.0, abs=1e-3)
    np.testing.assert_allclose(twin, b, atol=0.01)
    np.testing.assert_allclose(compose(carried, pose), twin, atol=1e-12)  # the refined twin ⊕ pose⁻¹
    wall = compose(np.array([6.0, 0.0, 0.0]), invert(pose))
    assert twin_evidence(pose, wall, score)[0] == np.inf  # a twin in a wall is ruled out at once
    assert twin_evidence(np.array([5.0, 0.0, 0.0]), compose(b, invert(np.array([5.0, 0.0, 0.0]))), score)[0] == -np.inf
    assert twin_evidence(np.array([5.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), score)[0] == 0.0  # both in walls


def _filter_at(pose: np.ndarray, *, seed: int, **params: object) -> tuple[Amcl, np.random.Generator]:
    rng = np.random.default_rng(seed)
    amcl = Amcl(room(), AmclParams(**LOW_NOISE, **params), rng=rng)
    amcl.set_initial_pose(pose, np.diag([0.03**2, 0.03**2, 0.02**2]))
    return amcl, rng


def test_a_twin_the_scans_favour_takes_the_cloud_and_an_estimate_they_favour_forgets_it() -> None:
    """Scans from the truth while the whole cloud sits 1.5 m away: followed as a twin, the truth
    wins within a few scans and the cloud moves there; unfollowed, nothing brings it back (no
    recovery). With the cloud at the truth instead, the other place is forgotten."""
    grid, truths = room(), loop(12)
    wrong = compose(np.array([-1.5, 0.0, 0.0]), truths[0])  # left of the loop's start, in the room
    assert Amcl(grid, rng=np.random.default_rng(0)).field.pose_allowed(wrong[None])[0]
    ends = []
    for follow in (True, False):
        amcl, rng = _filter_at(wrong, seed=8)
        if follow:
            amcl._follow_twin(wrong, truths[0])
        moved_at = None
        for k, truth in enumerate(truths):
            estimate = amcl.update(between(truths[0], truth), simulate(grid, truth, rng=rng))
            if moved_at is None and pose_error(estimate.pose, truth)[0] < 0.1:
                moved_at = k
            if follow and moved_at is None:
                assert estimate.twins == 1 and estimate.health is not LocalisationHealth.CONVERGED
        ends.append(pose_error(estimate.pose, truths[-1])[0])
        if follow:
            assert moved_at is not None and moved_at <= 3 and estimate.twins == 0
    assert ends[0] < 0.1 and ends[1] > 1.0

    amcl, rng = _filter_at(truths[0], seed=9)
    amcl._follow_twin(truths[0], wrong)
    followed = [amcl.update(between(truths[0], truth), simulate(grid, truth, rng=rng)).twins for truth in truths[:4]]
    assert followed[0] == 1 and followed[-1] == 0  # amcl's sum: log(1 + Σ pz³) moves by under log 9 a scan
    here = amcl.estimate().pose
    (ruled_out,) = amcl._ruled_out
    amcl._follow_twin(here, compose(ruled_out, here))  # a later search finds it again: not followed again
    amcl._follow_twin(here, compose(np.array([0.0, -1.2, np.pi]), here))  # another place is
    assert [pose_error(t.pose, compose(np.array([0.0, -1.2, np.pi]), here))[0] for t in amcl._twins] == [0.0]


def test_reanchoring_re_expresses_every_twin_against_the_new_estimate() -> None:
    """The estimate moved onto twin k: twin i's odds become ℓ(new) − ℓ(i) = L_i − L_k, the old
    estimate is a twin with odds −L_k, and every map takes the new estimate to its twin — by
    the transforms, so that a twin's place is where it is now, not where it was a scan ago."""
    amcl, _ = _filter_at(loop(1)[0], seed=11)
    old, k_map, i_map = np.array([1.0, 2.0, 0.3]), np.array([2.0, -1.0, 2.5]), np.array([-1.0, 1.5, 0.7])
    amcl._follow_twin(old, compose(k_map, old))
    amcl._follow_twin(old, compose(i_map, old))
    amcl._twins[0].log_odds, amcl._twins[1].log_odds = -1.5, 0.25
    step = np.array([0.05, 0.01, 0.02])  # the chair moved on since
    moved_old, new = compose(old, step), compose(k_map, compose(old, step))
    amcl._reanchor(amcl._twins[0], new)
    (was, i) = amcl._twins
    for twin, pose, odds in ((was, moved_old, 1.5), (i, compose(i_map, moved_old), 1.75)):
        np.testing.assert_allclose(twin.pose, pose, atol=1e-12)
        np.testing.assert_allclose(compose(twin.map, new), pose, atol=1e-12)
        assert twin.log_odds == pytest.approx(odds)


def test_following_a_twin_survives_the_estimate_jumping_onto_it() -> None:
    """Two clusters, the reported one (a wrong place) about to lose its weight to the truth's:
    the twin followed becomes the estimate, and the old estimate, ruled out by the scan, is
    forgotten: its particles weigh exactly 0."""
    grid, truth = room(), loop(1)[0]
    wrong = compose(np.array([-1.5, 0.0, 0.0]), truth)
    amcl, rng = _filter_at(wrong, seed=10, resample_interval=100)  # the same particles throughout
    amcl._follow_twin(wrong, truth)
    near = np.random.default_rng(1).normal(truth, [0.03, 0.03, 0.02], size=(500, 3))
    was_wrong = np.r_[np.ones(amcl.particles.shape[0], dtype=bool), np.zeros(500, dtype=bool)]
    amcl._particles = np.vstack([amcl.particles, near])
    n_wrong = int(was_wrong.sum())
    amcl._weights = np.r_[np.full(n_wrong, 0.6 / n_wrong), np.full(500, 0.4 / 500)]
    amcl._estimate = None
    assert pose_error(amcl.estimate().pose, wrong)[0] < 0.05
    estimate = amcl.update(np.zeros(3), simulate(grid, truth, rng=rng))
    assert pose_error(estimate.pose, truth)[0] < 0.05 and estimate.twins == 1
    (old,) = amcl._twins
    assert pose_error(old.pose, wrong)[0] < 0.5 and 0.0 < old.log_odds < np.log(9.0)  # refined; one scan of the sum is not enough
    truths = loop(6)
    for pose in truths[1:]:
        estimate = amcl.update(between(truths[0], pose), simulate(grid, pose, rng=rng))
        if estimate.twins == 0:
            break
    assert estimate.twins == 0 and pose_error(estimate.pose, pose)[0] < 0.05
    assert (amcl.weights[was_wrong] == 0.0).all()


def test_beams_stopped_short_by_something_unmapped_are_left_out_while_tracking_a_given_pose() -> None:
    """``short_beam_skip``: tracking from a given pose, a beam that ends that far short of the first
    mapped obstacle along it (seen from the last converged estimate), in free space, met something
    the map lacks (a box, a person). Left out, it neither drags the weights nor reads as a kidnap
    to the recovery averages. Every beam weighs before convergence, while rivals are open (a
    global start, a recovery: only the scans can tell the places apart then), and when most
    beams would go (then the estimate is what is wrong)."""
    grid = room()
    world = grid.cells.copy()
    world[30:50, 50:62] = 100  # a 0.6 × 1 m box the map does not have, 1–2 m ahead of the chair
    world = OccupancyGrid(world, RES, origin=grid.origin)
    truth = np.array([0.6, 2.0, 0.0])
    params = AmclParams(max_particles=500, min_particles=100, short_beam_skip=0.5)
    amcl = Amcl(grid, params, rng=np.random.default_rng(1))
    amcl.set_initial_pose(truth, np.diag([0.01, 0.01, 0.001]))
    assert amcl._tracked is None  # not converged yet: every beam weighs
    amcl.update(np.zeros(3), simulate(grid, truth))
    assert amcl._tracked is not None and amcl._tracked.health is LocalisationHealth.CONVERGED
    scan = simulate(world, truth)
    ends = amcl.field.endpoints(scan, max_beams=params.max_beams)
    # by hand: the beams that the box stops 0.5 m or more short of the room's walls
    angles = np.arctan2(ends[:, 1], ends[:, 0])
    blocked = march_rays(world, truth[:2], angles, RANGE_MAX) < march_rays(grid, truth[:2], angles, RANGE_MAX) - 0.5
    assert 3 <= blocked.sum() < ends.shape[0] / 3
    np.testing.assert_array_equal(amcl._without_short_beams(ends, np.zeros(3), RANGE_MAX), ends[~blocked])
    # in the filter step (past the odometry gate): the scan weighs less the box's beams
    amcl.update(np.array([0.3, 0.0, 0.0]), simulate(world, truth + [0.3, 0.0, 0.0]))
    assert amcl.last_weighed[0].shape[0] < ends.shape[0] - 2
    amcl._open_rivals()  # as a recovery does: every beam weighs again
    amcl.update(np.array([0.6, 0.0, 0.0]), simulate(world, truth + [0.6, 0.0, 0.0]))
    assert amcl.last_weighed[0].shape[0] == ends.shape[0]
    # once lost, the given pose no longer holds: a kidnap whose new place fits the kept beams
    # would otherwise be tracked as if nothing had happened (the lab, seed 1: 41 s 5 m off)
    again = Amcl(grid, params, rng=np.random.default_rng(1))
    again.set_initial_pose(truth, np.diag([0.01, 0.01, 0.001]))
    again.update(np.zeros(3), simulate(grid, truth))
    lost = again.update(np.array([0.3, 0.0, 0.0]), simulate(grid, np.array([3.5, 3.5, 2.5])))
    assert lost.health is LocalisationHealth.LOST and not again._pose_held
    again.set_initial_pose(truth, np.diag([0.01, 0.01, 0.001]))  # the operator's word again
    assert again._pose_held
    # hemmed in by something unmapped on every side: not a box in the way, the estimate is in doubt
    boxed_in = world.cells.copy()
    c, r = np.round(grid.world_to_cell(truth[None, :2])[0]).astype(int)
    boxed_in[r - 10:r + 11, c - 10:c + 11] = 100
    boxed_in[r - 9:r + 10, c - 9:c + 10] = 0
    hemmed = amcl.field.endpoints(simulate(OccupancyGrid(boxed_in, RES, origin=grid.origin), truth),
                                  max_beams=params.max_beams)
    np.testing.assert_array_equal(amcl._without_short_beams(hemmed, np.zeros(3), RANGE_MAX), hemmed)
    with pytest.raises(InputError, match="short_beam_skip"):
        AmclParams(short_beam_skip=-0.1)
