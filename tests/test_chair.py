"""The simulated chair: kinematics, acceleration limits, collisions, odometry, IMU, clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tandem.chair_runtime.footprint import ChairParams, footprint_clearance
from tandem.chair_runtime.sim.chair import SimulatedChair, integrate_arc
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid

RES = 0.05
QUIET = dict(wheel_noise=0.0, imu_noise=0.0, imu_bias=0.0)


def room(width: float = 10.0, depth: float = 6.0, *, wall_x: float | None = None) -> OccupancyGrid:
    """Free interior [0, width] × [0, depth] with one-cell walls; optional one-cell wall at wall_x."""
    cols, rows = round(width / RES) + 2, round(depth / RES) + 2
    cells = np.zeros((rows, cols), np.int8)
    cells[[0, -1], :] = 100
    cells[:, [0, -1]] = 100
    if wall_x is not None:
        cells[:, round(wall_x / RES) + 1] = 100  # occupies [wall_x, wall_x + RES)
    return OccupancyGrid(cells, RES, (-RES, -RES, 0.0))


def chair(grid: OccupancyGrid, pose, **params) -> SimulatedChair:
    params = ChairParams(**{**QUIET, **params})
    return SimulatedChair(grid, params, pose=np.asarray(pose, float), rng=np.random.default_rng(3))


def test_integrate_arc_matches_circle_geometry() -> None:
    # Quarter circle of radius 2 from the origin heading +x turning left: ends at (2, 2, π/2).
    # v = 1, w = 0.5 for π s: radius v / w = 2, turned π / 2.
    np.testing.assert_allclose(integrate_arc(np.zeros(3), 1.0, 0.5, math.pi), [2, 2, math.pi / 2], atol=1e-12)
    # Straight line limit (w = 0) has no singularity.
    np.testing.assert_allclose(
        integrate_arc(np.array([1.0, 2.0, math.pi / 2]), 3.0, 0.0, 0.5), [1.0, 3.5, math.pi / 2], atol=1e-12
    )


def test_straight_drive_respects_acceleration_limit() -> None:
    c = chair(room(), (1.0, 3.0, 0.0), a_max=1.0)
    states = [c.step(np.array([1.0, 0.0]), 0.1) for _ in range(30)]
    # v ramps at 1 m/s² to v_max = 1: 0.5 m/s after 0.5 s, capped at 1 after 1 s.
    assert states[4].velocity[0] == pytest.approx(0.5)
    assert states[-1].velocity[0] == pytest.approx(1.0)
    # Distance over 3 s: 0.5 m while ramping for 1 s, then 2 m at full speed.
    np.testing.assert_allclose(states[-1].pose, [1.0 + 2.5, 3.0, 0.0], atol=1e-9)
    assert states[-1].stamp == pytest.approx(3.0)


def test_half_circle_and_command_scaling() -> None:
    # With instant acceleration, command (0.5, 1) on v_max 2, w_max 0.5 is v = 1, w = 0.5:
    # radius 2; after π / 0.5 s the chair has turned half a circle to (x, y + 4, π).
    c = chair(room(), (5.0, 1.0, 0.0), v_max=2.0, w_max=0.5, a_max=1e6, alpha_max=1e6)
    start = c.step(np.array([0.5, 1.0]), 1e-4).pose  # reach speed (in 1 µs)
    for _ in range(200):
        state = c.step(np.array([0.5, 1.0]), 2 * math.pi / 200)
    left = np.array([-math.sin(start[2]), math.cos(start[2])])
    np.testing.assert_allclose(state.pose[:2], start[:2] + 4.0 * left, atol=1e-9)
    assert abs(math.remainder(state.pose[2] - start[2] - math.pi, 2 * math.pi)) < 1e-9
    np.testing.assert_allclose(state.velocity, [1.0, 0.5])


def test_stops_at_thin_wall_at_speed_and_counts_one_contact() -> None:
    """One-cell wall at x = 3, 3 m/s and 1 s ticks: no tunnelling, one collision per episode."""
    grid = room(wall_x=3.0)
    c = chair(grid, (1.0, 3.0, 0.0), v_max=3.0, a_max=50.0)
    for _ in range(10):
        state = c.step(np.array([1.0, 0.0]), 1.0)
        front = state.pose[0] + 0.55
        assert front < 3.0  # the body's front never passes the wall's near face
    assert state.in_contact and state.collisions == 1
    assert np.all(state.velocity == 0.0)
    assert front > 3.0 - RES  # stopped within a cell of the wall
    # Back off, then drive in again: a second episode.
    for _ in range(5):
        state = c.step(np.array([-0.2, 0.0]), 0.2)
    assert not state.in_contact
    for _ in range(10):
        state = c.step(np.array([1.0, 0.0]), 0.5)
    assert state.collisions == 2


def test_turning_into_a_wall_is_blocked() -> None:
    """Spinning in place beside a wall: the rotating corners hit it and the turn stops."""
    c = chair(room(), (2.0, 0.36, 0.0), a_max=10.0, alpha_max=10.0)
    for _ in range(20):
        state = c.step(np.array([0.0, 1.0]), 0.2)
    assert state.collisions == 1 and state.in_contact
    assert abs(state.pose[2]) < 0.3  # it could not turn far


def test_noiseless_odometry_equals_motion_in_odom_frame() -> None:
    start = np.array([2.0, 2.0, 0.7])
    c = chair(room(), start)
    for k in range(60):
        state = c.step(np.array([0.8, 0.6 * math.sin(0.1 * k)]), 0.05)
    # odom starts at (0, 0, 0): the true pose seen from the start pose.
    d = state.pose[:2] - start[:2]
    cs, sn = math.cos(start[2]), math.sin(start[2])
    expected = [cs * d[0] + sn * d[1], -sn * d[0] + cs * d[1], state.pose[2] - start[2]]
    np.testing.assert_allclose(state.odometry_pose, expected, atol=1e-9)


def test_wheel_scale_error_drifts_heading_as_predicted() -> None:
    """Left wheel reads 1 % fast, right 1 % slow: w_odo = (0.99 − 1.01) v / track."""
    c = chair(room(), (1.0, 3.0, 0.0), wheel_scale_error=(0.01, -0.01), track=0.5)
    for _ in range(30):
        state = c.step(np.array([1.0, 0.0]), 0.1)
    distance = 2.5  # as in the straight-drive test
    assert state.odometry_pose[2] == pytest.approx(-0.02 * distance / 0.5, rel=1e-9)
    assert state.pose[2] == 0.0


def test_noisy_odometry_drifts_and_imu_has_bias_and_noise() -> None:
    params = ChairParams(wheel_noise=0.05, imu_noise=0.01, imu_bias=0.02)
    c = SimulatedChair(room(), params, pose=np.array([5.0, 3.0, 0.0]), rng=np.random.default_rng(1))
    rates = np.array([c.step(np.array([0.0, 0.5]), 0.05).imu_yaw_rate for _ in range(400)])
    steady = rates[40:]  # w has reached 0.5 rad/s
    assert steady.mean() == pytest.approx(0.5 + 0.02, abs=0.003)
    assert steady.std() == pytest.approx(0.01, rel=0.2)
    assert abs(math.remainder(c.odometry_pose[2] - c.pose[2], 2 * math.pi)) > 1e-4


def test_same_seed_same_run() -> None:
    def run() -> np.ndarray:
        c = SimulatedChair(room(), ChairParams(), pose=np.array([2.0, 2.0, 0.0]), rng=np.random.default_rng(9))
        for _ in range(20):
            c.step(np.array([0.7, -0.3]), 0.05)
        return np.concatenate([c.pose, c.odometry_pose, [c.imu_yaw_rate]])

    np.testing.assert_array_equal(run(), run())


def test_footprint_clearance_to_a_wall() -> None:
    grid = room()
    # Facing +x with the body's right side (y − 0.325) 0.4 m above the south wall face y = 0.
    assert footprint_clearance(grid, np.array([5.0, 0.725, 0.0])) == pytest.approx(0.4, abs=1e-9)
    # Turned 90°: the rear (x − 0.55 along −y) is now the side facing the wall.
    assert footprint_clearance(grid, np.array([5.0, 0.95, math.pi / 2])) == pytest.approx(0.4, abs=1e-9)
    # Touching or overlapping the wall: 0.
    assert footprint_clearance(grid, np.array([5.0, 0.2, 0.0])) == 0.0


def test_bad_input() -> None:
    grid = room()
    c = chair(grid, (2.0, 2.0, 0.0))
    with pytest.raises(InputError, match="command"):
        c.step(np.array([1.0, 0.0, 0.0]), 0.1)
    with pytest.raises(InputError, match="dt"):
        c.step(np.array([1.0, 0.0]), 0.0)
    with pytest.raises(InputError, match="start pose"):
        chair(grid, (0.1, 2.0, 0.0))
    with pytest.raises(InputError, match="v_max"):
        ChairParams(v_max=-1.0)
