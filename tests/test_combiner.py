"""Laser combiner: binning by hand, and motion compensation against a fresh 360° ray cast."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tandem.chair_runtime.localisation.combiner import ARTA_RANGE_NOISE, SAME_SURFACE_SIGMAS, LaserCombiner, pose_at
from tandem.chair_runtime.scan import LaserScan
from tandem.chair_runtime.sim.chair import integrate_arc
from tandem.chair_runtime.sim.lasers import ARTA_RIG
from tandem.map_tools.raycast import march_rays
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid

RES = 0.05


def one_beam(frame: str, r: float, angle: float = 0.0) -> LaserScan:
    return LaserScan(np.array([r]), angle, 0.01, 0.02, 5.6, frame=frame)


def test_nearest_surface_per_bin_by_hand() -> None:
    combiner = LaserCombiner({"a": (0.5, 0.0, 0.0), "b": (0.0, 0.0, 0.0), "c": (0.0, 0.0, math.pi / 2)}, n_bins=720)
    out = combiner.combine(
        [one_beam("a", 2.0), one_beam("b", 1.0), one_beam("c", 3.0), one_beam("a", math.inf)], stamp=4.0
    )
    # a: (2.5, 0), b: (1, 0) — both bearing 0 (bin 360), nearer wins; c: bearing π/2 (bin 540).
    assert out.ranges[360] == 1.0 and out.ranges[540] == 3.0
    assert np.isposinf(np.delete(out.ranges, [360, 540])).all()
    assert out.frame == "base_link" and out.stamp == 4.0 and out.n_beams == 720
    assert out.angles[360] == pytest.approx(0.0) and out.angles[540] == pytest.approx(math.pi / 2)


def test_one_surface_keeps_the_return_nearest_the_bin_centre_another_surface_the_nearest() -> None:
    """σ at 2 m is 6 cm (3 %), so returns within 4σ = 24 cm of the nearest are the same wall."""
    combiner = LaserCombiner({"a": (0.0, 0.0, 0.0)}, n_bins=720, range_noise=(0.03, 0.03))
    step = 2 * math.pi / 720
    same = combiner.combine([one_beam("a", 2.0, 0.3 * step), one_beam("a", 2.1, 0.1 * step)], stamp=0.0)
    assert same.ranges[360] == pytest.approx(2.1)  # 10 cm further, but 0.1 bin off centre against 0.3
    behind = combiner.combine([one_beam("a", 2.0, 0.3 * step), one_beam("a", 2.3, 0.1 * step)], stamp=0.0)
    assert behind.ranges[360] == pytest.approx(2.0)  # 30 cm > 4σ: a surface behind, the nearest stays


def test_overlapping_noisy_fans_merge_without_bias() -> None:
    """Four lasers of one wall per bin: the nearest of them would be about 1σ short."""
    rng = np.random.default_rng(0)
    sigma, n = 0.03, 2000
    combiner = LaserCombiner({f"l{k}": (0.0, 0.0, 0.0) for k in range(4)}, n_bins=720, range_noise=(sigma, 0.0))
    angles = np.linspace(-0.5, 0.5, 100)
    merged = []
    for _ in range(n // 100):
        scans = [LaserScan(1.5 + rng.normal(0, sigma, angles.size), -0.5, 1.0 / 99, 0.02, 5.6, frame=f"l{k}")
                 for k in range(4)]
        merged.append(combiner.combine(scans, stamp=0.0).ranges)
    ranges = np.concatenate(merged)
    ranges = ranges[np.isfinite(ranges)]
    assert abs(ranges.mean() - 1.5) < 0.1 * sigma
    assert ranges.std() == pytest.approx(sigma, rel=0.15)
    nearest = np.minimum.reduce([1.5 + rng.normal(0, sigma, 10_000) for _ in range(4)])
    assert nearest.mean() - 1.5 < -0.9 * sigma  # what keeping the nearest return does (E = −1.03σ)


def test_the_arta_rig_hands_the_combiner_its_noisiest_laser() -> None:
    assert ARTA_RIG.range_noise == ARTA_RANGE_NOISE
    assert SAME_SURFACE_SIGMAS > math.sqrt(2) * 2  # beyond 2σ of the difference of two returns of one surface


def test_bad_input() -> None:
    with pytest.raises(InputError, match="range_noise"):
        LaserCombiner({"a": (0.0, 0.0, 0.0)}, range_noise=(0.03, -1.0))
    combiner = LaserCombiner({"a": (0.0, 0.0, 0.0)})
    with pytest.raises(InputError, match="'z'"):
        combiner.combine([one_beam("z", 1.0)], stamp=0.0)
    with pytest.raises(ValueError, match="target_pose"):
        combiner.combine([one_beam("a", 1.0)], scan_poses=[(0, 0, 0)], stamp=0.0)
    with pytest.raises(ValueError, match="scan_poses"):
        combiner.combine([one_beam("a", 1.0)], scan_poses=[], target_pose=(0, 0, 0), stamp=0.0)


def test_pose_at_interpolates_yaw_the_short_way() -> None:
    pose = pose_at(np.array([0.0, 1.0]), np.array([[0.0, 0.0, 3.0], [2.0, 4.0, -3.0]]), 0.5)
    assert pose[:2] == pytest.approx([1.0, 2.0])
    assert math.remainder(pose[2] - math.pi, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def lab() -> OccupancyGrid:
    """8 m × 6 m room with two pillars and a partition."""
    cells = np.zeros((round(6 / RES) + 2, round(8 / RES) + 2), np.int8)
    cells[[0, -1], :] = 100
    cells[:, [0, -1]] = 100
    cells[40:50, 40:48] = 100
    cells[70:78, 110:116] = 100
    cells[20:22, 100:140] = 100
    return OccupancyGrid(cells, RES, (-RES, -RES, 0.0))


def test_motion_compensation_matches_a_fresh_cast_and_matters() -> None:
    """Driving at 1 m/s, 0.6 rad/s; scans 100, 50 and 20 ms before the target time."""
    grid = lab()
    start = np.array([3.0, 3.0, 0.2])
    v, w = 1.0, 0.6
    target_t = 0.1
    stamps = [0.0, 0.05, 0.08]
    poses = [integrate_arc(start, v, w, t) for t in stamps]
    target = integrate_arc(start, v, w, target_t)
    scans = [laser.scan(grid, pose, t, None) for laser, pose, t in zip(ARTA_RIG.lasers, poses, stamps)]
    combiner = LaserCombiner(ARTA_RIG.poses_by_frame(), n_bins=720, range_max=10.0)

    compensated = combiner.combine(scans, scan_poses=poses, target_pose=target, stamp=target_t)
    naive = combiner.combine(scans, stamp=target_t)
    truth = march_rays(grid, target[:2], compensated.angles + target[2], 10.0)

    def errors(scan: LaserScan) -> np.ndarray:
        both = np.isfinite(scan.ranges) & np.isfinite(truth)
        return np.abs(scan.ranges[both] - truth[both])

    good, bad = errors(compensated), errors(naive)
    assert good.size > 600  # almost every bin has a return
    # Compensated: bearing quantisation (±0.25°) and parallax between lasers only.
    assert np.median(good) < 0.01
    assert np.percentile(good, 75) < 0.02
    # Not compensated: the chair moved 10 cm and turned 3.4° since the oldest scan.
    assert np.median(bad) > 0.03
    assert np.median(bad) > 5 * np.median(good)


def test_stationary_chair_needs_no_compensation() -> None:
    grid = lab()
    pose = np.array([2.0, 4.5, -1.0])
    scans = [laser.scan(grid, pose, 0.0, None) for laser in ARTA_RIG.lasers]
    combiner = LaserCombiner(ARTA_RIG.poses_by_frame())
    a = combiner.combine(scans, stamp=0.0)
    b = combiner.combine(scans, scan_poses=[pose] * 3, target_pose=pose, stamp=0.0)
    np.testing.assert_allclose(a.ranges, b.ranges, atol=1e-12)
