"""Simulated lasers: datasheet geometry, REP-117 limits, ranges in a box world, noise model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tandem.chair_runtime.sim.lasers import (
    ARTA_RIG,
    LDS_01,
    TURTLEBOT3_RIG,
    LMS200_1DEG,
    LMS200_HALF_DEG,
    URG_04LX,
    LaserMount,
    LaserSpec,
    SimulatedLaser,
)
from tandem.common.errors import InputError
from tests.test_raycast import box_ranges, box_room


def test_urg_beam_geometry() -> None:
    a = URG_04LX.angles
    assert a.shape == (683,)
    assert a[0] == pytest.approx(-2.086) and a[-1] == pytest.approx(2.092)
    # (max − min)/(n − 1), within 0.2 % of the datasheet's 2π/1024 step; 240° field of view.
    assert URG_04LX.angle_increment == pytest.approx(4.178 / 682)
    assert URG_04LX.angle_increment == pytest.approx(2 * math.pi / 1024, rel=2e-3)
    assert math.degrees(a[-1] - a[0]) == pytest.approx(240, abs=1.0)  # nominal 240°


def test_lms_beam_geometry_and_rig() -> None:
    assert LMS200_1DEG.n_beams == 181 and LMS200_1DEG.angle_increment == pytest.approx(math.radians(1))
    assert LMS200_HALF_DEG.n_beams == 361 and LMS200_HALF_DEG.angle_increment == pytest.approx(math.radians(0.5))
    assert LMS200_1DEG.range_max == 8.18
    assert ARTA_RIG.n_beams == 1727
    assert set(ARTA_RIG.poses_by_frame()) == {"laser_front_left", "laser_front_right", "laser_back"}
    assert ARTA_RIG.scan_period == 0.1  # the URGs' 10 Hz, the slowest on the chair


def test_the_turtlebot3_rig_is_one_lds01_all_round_at_5_hz() -> None:
    assert LDS_01.n_beams == 360 and LDS_01.angle_increment == pytest.approx(math.radians(1.0))
    assert (LDS_01.range_min, LDS_01.range_max) == (0.12, 3.5)
    np.testing.assert_allclose(LDS_01.sigma(np.array([0.2, 1.0, 3.0])), [0.015, 0.05, 0.15])
    assert TURTLEBOT3_RIG.n_beams == 360 and TURTLEBOT3_RIG.scan_period == pytest.approx(0.2)


def test_noise_sigma_follows_datasheet() -> None:
    np.testing.assert_allclose(URG_04LX.sigma(np.array([0.3, 1.0, 2.0, 4.0])), [0.03, 0.03, 0.06, 0.12])
    np.testing.assert_allclose(LMS200_1DEG.sigma(np.array([0.5, 8.0])), [0.01, 0.01])


def test_scans_in_box_room_match_geometry() -> None:
    grid = box_room()  # free interior [0, 4] × [0, 3]
    chair = np.array([2.0, 1.5, 0.3])
    c, s = math.cos(chair[2]), math.sin(chair[2])
    for laser in ARTA_RIG.lasers:
        scan = laser.scan(grid, chair, 1.25, None)
        mx, my, myaw = laser.mount.pose
        origin = chair[:2] + [c * mx - s * my, s * mx + c * my]
        expected = box_ranges(origin, scan.angles + chair[2] + myaw)
        expected[expected >= laser.spec.range_max] = np.inf
        np.testing.assert_allclose(scan.ranges, expected, atol=1e-9)
        assert scan.frame == laser.mount.frame and scan.stamp == 1.25
        assert scan.angle_increment == laser.spec.angle_increment


def test_back_laser_hand_worked() -> None:
    """Chair at (2, 1.5) facing +x: the LMS at x = 1.5 faces −x; west wall 1.5 m, side walls 1.5 m."""
    back = ARTA_RIG.lasers[2]
    scan = back.scan(box_room(), np.array([2.0, 1.5, 0.0]), 0.0, None)
    np.testing.assert_allclose(scan.ranges[[0, 180, 360]], [1.5, 1.5, 1.5], atol=1e-9)
    # 45° to the right of backward (toward the north-west corner): 1.5 √2.
    assert scan.ranges[270] == pytest.approx(1.5 * math.sqrt(2))


def test_rep117_out_of_range_values() -> None:
    grid = box_room()
    # From 5 mm off the west wall, looking along the 4 m room: a URG sees the east wall 3.995 m
    # away; one limited to 3 m reads +inf there. The outermost beams (±120°) meet the wall
    # behind at 5 mm / cos 60° = 1 cm, under the 2 cm range_min: −inf.
    near = LaserSpec("short", -2.086, 2.092, 683, 0.02, 3.0, 10.0, 0.0)
    pose = np.array([0.005, 1.5, 0.0])
    scan = SimulatedLaser(near, LaserMount("l", (0.0, 0.0, 0.0))).scan(grid, pose, 0.0, None)
    ahead = np.argmin(np.abs(scan.angles))
    assert scan.ranges[ahead] == np.inf
    assert scan.ranges[0] == -np.inf and scan.ranges[-1] == -np.inf
    urg = SimulatedLaser(URG_04LX, LaserMount("l", (0.0, 0.0, 0.0)))
    # The beam nearest straight ahead is 3 mrad off axis (the fan is not symmetric).
    assert urg.scan(grid, pose, 0.0, None).ranges[ahead] == pytest.approx(3.995 / math.cos(scan.angles[ahead]))


def test_noise_is_gaussian_with_spec_sigma() -> None:
    grid = box_room()
    laser = ARTA_RIG.lasers[0]
    pose = np.array([1.0, 1.0, 0.5])
    clean = laser.scan(grid, pose, 0.0, None).ranges
    rng = np.random.default_rng(5)
    noisy = np.stack([laser.scan(grid, pose, 0.0, rng).ranges for _ in range(20)])
    ok = np.isfinite(clean) & np.isfinite(noisy).all(axis=0)
    z = (noisy[:, ok] - clean[ok]) / URG_04LX.sigma(clean[ok])
    assert abs(z.mean()) < 0.05
    assert z.std() == pytest.approx(1.0, abs=0.05)


def test_bad_spec() -> None:
    with pytest.raises(InputError, match="range_min"):
        LaserSpec("bad", -1.0, 1.0, 10, 5.0, 1.0, 10.0, 0.0)
