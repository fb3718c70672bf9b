"""Scan matcher: PL-ICP recovers known rigid transforms; the odometry follows a driven path."""

from __future__ import annotations

import numpy as np
import pytest

from tandem.chair_runtime.localisation.scan_matcher import (
    Reference,
    ScanMatcher,
    ScanMatcherParams,
    between,
    compose,
    register,
)
from tandem.chair_runtime.scan import LaserScan
from tandem.map_tools.raycast import march_rays
from tandem.common.errors import InputError
from tandem.common.se2 import wrap_angle
from tandem.map_tools.grid import OccupancyGrid

N_BEAMS = 1727
RANGE_MAX = 8.0


def room() -> OccupancyGrid:
    """8 m × 6 m at 2 cm with a box and a partition, so every direction is constrained."""
    cells = np.zeros((300, 400), dtype=np.int8)
    cells[:5, :] = cells[-5:, :] = cells[:, :5] = cells[:, -5:] = 100
    cells[100:140, 150:180] = 100
    cells[200:300, 300:310] = 100
    return OccupancyGrid(cells, 0.02)


def simulate(grid: OccupancyGrid, pose: np.ndarray, rng: np.random.Generator | None = None) -> LaserScan:
    angles = -np.pi + np.arange(N_BEAMS) * (2 * np.pi / N_BEAMS)
    ranges = march_rays(grid, pose[:2], angles + pose[2], RANGE_MAX)
    if rng is not None:
        ranges = ranges + rng.normal(0.0, 0.01, N_BEAMS)
    return LaserScan(ranges, -np.pi, 2 * np.pi / N_BEAMS, 0.05, RANGE_MAX)


def test_se2_compose_and_between_are_inverse() -> None:
    a, b = np.array([1.0, -2.0, 2.5]), np.array([0.3, 0.4, 1.0])
    assert between(a, compose(a, b)) == pytest.approx(b)
    assert compose(np.array([0.0, 0.0, np.pi / 2]), np.array([1.0, 0.0, 0.0])) == pytest.approx([0.0, 1.0, np.pi / 2])


def test_normals_are_perpendicular_to_walls() -> None:
    # Points on the line y = 2 and on x = 3: normals ±y and ±x.
    xs = np.linspace(0.0, 2.0, 100)
    points = np.concatenate([np.column_stack([xs, np.full(100, 2.0)]), np.column_stack([np.full(100, 3.0), xs - 1.0])])
    ref = Reference.from_points(points, ScanMatcherParams())
    assert ref.usable[5:95].all()
    assert np.abs(ref.normals[5:95, 1]) == pytest.approx(1.0)
    assert np.abs(ref.normals[105:195, 0]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "step",
    [np.array([0.15, -0.08, 0.05]), np.array([-0.2, 0.1, -0.12]), np.array([0.0, 0.0, 0.2])],
)
def test_icp_recovers_a_known_rigid_transform(step: np.ndarray) -> None:
    grid, rng = room(), np.random.default_rng(0)
    a = np.array([1.5, 4.0, 0.2])
    b = compose(a, step)
    params = ScanMatcherParams()
    ref = Reference.from_points(simulate(grid, a, rng).points(), params)
    reg = register(ref, simulate(grid, b, rng).points(), np.zeros(3), params)  # prior: no motion
    assert np.hypot(*(reg.pose[:2] - step[:2])) < 0.01
    assert abs(wrap_angle(reg.pose[2] - step[2])) < np.deg2rad(0.2)
    # The covariance is an honest few-millimetre figure: positive definite, of the error's size.
    sd = np.sqrt(np.diag(reg.covariance))
    assert np.linalg.eigvalsh(reg.covariance).min() > 0 and (sd < 0.01).all() and reg.n_pairs > 500


def test_corridor_covariance_grows_along_the_unconstrained_axis() -> None:
    cells = np.zeros((60, 1000), dtype=np.int8)
    cells[:3, :] = cells[-3:, :] = 100  # two long walls along x, 1.1 m apart, ends out of range
    grid = OccupancyGrid(cells, 0.02)
    params = ScanMatcherParams()
    pose = np.array([10.0, 0.6, 0.0])
    ref = Reference.from_points(simulate(grid, pose).points(), params)
    reg = register(ref, simulate(grid, compose(pose, np.array([0.05, 0.0, 0.0]))).points(), np.zeros(3), params)
    sd = np.sqrt(np.diag(reg.covariance))
    # Along the corridor only the prior constrains x: its σ stays at the prior's 0.2 m.
    assert sd[0] == pytest.approx(params.prior_sigma_xy, rel=0.05) and sd[1] < 0.01
    assert abs(reg.pose[1]) < 0.01


def test_odometry_follows_a_driven_arc_with_imu_prior() -> None:
    grid, rng = room(), np.random.default_rng(1)
    matcher = ScanMatcher()
    start = np.array([1.5, 4.0, 0.2])
    v, w, dt = 0.5, 0.3, 0.1  # m/s, rad/s, s
    pose = start.copy()
    first_pose, first_cov = matcher.update(simulate(grid, pose, rng), dt=dt, imu_yaw_rate=w)
    assert np.array_equal(first_pose, np.zeros(3)) and np.array_equal(first_cov, np.zeros((3, 3)))
    for _ in range(40):
        pose = compose(pose, np.array([v * dt, 0.0, w * dt]))
        odom, cov = matcher.update(simulate(grid, pose, rng), dt=dt, imu_yaw_rate=w)
    truth = between(start, pose)  # odom is the first scan's base frame
    assert np.hypot(*(odom[:2] - truth[:2])) < 0.03  # 2 m driven
    assert abs(wrap_angle(odom[2] - truth[2])) < np.deg2rad(0.5)
    assert cov.shape == (3, 3) and np.allclose(cov, cov.T)


def test_standing_still_does_not_drift_and_missing_scans_dead_reckon() -> None:
    grid, rng = room(), np.random.default_rng(2)
    matcher = ScanMatcher()
    pose = np.array([1.5, 4.0, 0.2])
    for _ in range(30):
        odom, _ = matcher.update(simulate(grid, pose, rng), dt=0.1, imu_yaw_rate=0.0)
    assert np.abs(odom[:2]).max() < 0.003 and abs(odom[2]) < 1e-3  # always matched to one keyframe
    empty = LaserScan(np.full(N_BEAMS, np.inf), -np.pi, 2 * np.pi / N_BEAMS, 0.05, RANGE_MAX)
    odom, cov = matcher.update(empty, dt=0.1, imu_yaw_rate=1.0)  # IMU says turn 0.1 rad
    assert odom[2] == pytest.approx(0.1, abs=2e-3)
    p = ScanMatcherParams()
    assert np.sqrt(np.diag(cov)) == pytest.approx([p.prior_sigma_xy, p.prior_sigma_xy, p.prior_sigma_yaw])


def test_bad_inputs_raise_input_error() -> None:
    scan = simulate(room(), np.array([1.5, 4.0, 0.0]))
    with pytest.raises(InputError, match="dt"):
        ScanMatcher().update(scan, dt=0.0)
    with pytest.raises(InputError, match="imu_yaw_rate"):
        ScanMatcher().update(scan, dt=0.1, imu_yaw_rate=float("nan"))
    with pytest.raises(InputError, match="max_iterations"):
        ScanMatcherParams(max_iterations=0)
