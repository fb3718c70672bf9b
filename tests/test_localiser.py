"""Localiser: the map ← odom ← base composition, the None before a first estimate, the display
decimation, bad input, and tracking / global localisation on the small asymmetric test room."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tandem.chair_runtime.localisation.localiser import MAX_DISPLAY_PARTICLES, Localiser, LocaliserParams
from tandem.common.errors import InputError
from tandem.common.se2 import between, compose, invert, wrap_angle
from tests.test_amcl import loop, pose_error, room, simulate

GRID = room()
START = loop(1)[0]
#: the odom frame as the chair's wheels define it: it starts at (0, 0, 0) wherever the chair is
ODOM_AT_START = np.zeros(3)


def small(odometry: str = "wheel", **amcl) -> LocaliserParams:
    """Runtime parameters with fewer particles, so the tests stay fast."""
    base = LocaliserParams(odometry=odometry)
    amcl_params = dataclasses.replace(base.amcl, **{"min_particles": 200, "max_particles": 1000, **amcl})
    return dataclasses.replace(base, amcl=amcl_params)


def make(mode: str = "known", seed: int = 0, **kw) -> Localiser:
    return Localiser(GRID, mode=mode, initial_pose=START, rng=np.random.default_rng(seed), params=small(**kw))


def drive(loc: Localiser, poses: list[np.ndarray], *, rng: np.random.Generator, t0: float = 0.0) -> list:
    """Feed perfect wheel odometry (odom = the pose relative to the start) and noisy scans."""
    out = []
    for i, pose in enumerate(poses):
        scan = simulate(GRID, pose, rng=rng)
        out.append(loc.update(t0 + 0.1 * i, scan, odom_pose=between(START, pose), imu_yaw_rate=0.0))
    return out


def test_invert_and_compose_by_hand() -> None:
    T = np.array([1.0, 2.0, np.pi / 2])
    # T maps (x, y) ↦ (1 − y, 2 + x); its inverse must map (1, 2) back to the origin.
    np.testing.assert_allclose(invert(T), [-2.0, 1.0, -np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(compose(T, invert(T)), np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(compose(invert(T), T), np.zeros(3), atol=1e-12)


def test_first_scan_gives_the_amcl_pose_and_map_to_odom_closes_the_loop() -> None:
    loc = make()
    pose = loc.update(0.0, simulate(GRID, START, rng=np.random.default_rng(1)), odom_pose=ODOM_AT_START,
                      imu_yaw_rate=0.0)
    assert pose is not None
    np.testing.assert_allclose(pose, loc.estimate.pose)
    # odom = identity at the start, so map ← odom is the AMCL pose itself.
    np.testing.assert_allclose(loc.map_to_odom, loc.estimate.pose)
    assert pose_error(pose, START)[0] < 0.1


def test_gated_scans_move_the_pose_by_the_odometry_step() -> None:
    """Below update_min_d / update_min_a AMCL does not move; the output must follow the odometry
    exactly: pose_k = pose_0 ⊕ (odom_0⁻¹ ⊕ odom_k)."""
    loc = make()
    rng = np.random.default_rng(2)
    odom0 = np.array([0.3, -0.2, 0.4])  # the odom frame need not be where the map is
    pose0 = loc.update(0.0, simulate(GRID, START, rng=rng), odom_pose=odom0, imu_yaw_rate=0.0)
    amcl_pose = loc.estimate.pose.copy()
    gate = min(loc.params.amcl.update_min_d, loc.params.amcl.update_min_a)
    assert gate >= 0.045  # the steps below stay under it
    for k, step in enumerate([np.array([0.02, 0.0, 0.01]), np.array([0.04, 0.01, 0.04])], start=1):
        odom = compose(odom0, step)
        truth = compose(START, step)
        pose = loc.update(0.1 * k, simulate(GRID, truth, rng=rng), odom_pose=odom, imu_yaw_rate=0.0)
        np.testing.assert_allclose(loc.estimate.pose, amcl_pose)  # the filter was gated
        np.testing.assert_allclose(pose, compose(pose0, step), atol=1e-12)
    # and by hand for the last step, pose0 = (x, y, θ): x + cos θ·0.04 − sin θ·0.01, ...
    c, s = np.cos(pose0[2]), np.sin(pose0[2])
    np.testing.assert_allclose(pose[:2], pose0[:2] + [c * 0.04 - s * 0.01, s * 0.04 + c * 0.01], atol=1e-12)
    assert pose[2] == pytest.approx(float(wrap_angle(pose0[2] + 0.04)))


def test_none_until_a_scan_with_returns() -> None:
    loc = make()
    blind = simulate(GRID, START)
    blind = dataclasses.replace(blind, ranges=np.full(blind.n_beams, np.nan))
    assert loc.update(0.0, blind, odom_pose=ODOM_AT_START, imu_yaw_rate=0.0) is None
    assert loc.map_to_odom is None and loc.estimate is None
    pose = loc.update(0.1, simulate(GRID, START), odom_pose=ODOM_AT_START, imu_yaw_rate=0.0)
    assert pose is not None and pose_error(pose, START)[0] < 0.1
    # a blind scan later keeps the last correction and follows the odometry
    step = np.array([0.05, 0.0, 0.0])
    again = loc.update(0.2, blind, odom_pose=step, imu_yaw_rate=0.0)
    np.testing.assert_allclose(again, compose(pose, step), atol=1e-12)


def test_display_particles_decimates_to_at_most_200_of_the_set() -> None:
    loc = make("global")
    particles = np.asarray(loc.amcl.particles)
    assert particles.shape[0] == 1000
    shown = loc.display_particles()
    assert shown.shape == (MAX_DISPLAY_PARTICLES, 3)
    # every displayed pose is one of the filter's particles, spread through the whole set
    assert np.isin(shown[:, 0], particles[:, 0]).all()
    np.testing.assert_array_equal(shown[[0, -1]], particles[[0, -1]])
    shown[:] = 0.0  # a copy: the display cannot write into the filter
    assert np.asarray(loc.amcl.particles).any()
    few = Localiser(GRID, mode="known", initial_pose=START, rng=np.random.default_rng(0),
                    params=small(min_particles=50, max_particles=120))
    np.testing.assert_array_equal(few.display_particles(), few.amcl.particles)


@pytest.mark.parametrize("odometry", ["wheel", "scan"])
def test_tracks_a_loop_from_the_known_start(odometry: str) -> None:
    loc = make(odometry=odometry)
    # 0.1 m / 0.1 rad per scan, 1.2 times round: the runtime filter steps every 0.05 m / 0.05 rad
    # (with test_amcl's coarse 0.3 m steps its cloud spreads over 0.1 m and more, and the
    # recovery trickle of a few % random poses a step makes the error spike to 0.15 m)
    poses = [loop(1, start=0.1 * i)[0] for i in range(75)]
    estimates = drive(loc, poses, rng=np.random.default_rng(3))
    errors = np.array([pose_error(e, p) for e, p in zip(estimates, poses)])
    assert errors[:, 0].max() < 0.1
    assert np.sqrt(np.mean(errors[:, 0] ** 2)) < 0.05
    assert np.degrees(np.sqrt(np.mean(errors[:, 1] ** 2))) < 1.5


def test_global_localisation_converges_on_the_room() -> None:
    loc = make("global", seed=4)
    poses = loop(40)
    estimates = drive(loc, poses, rng=np.random.default_rng(5))
    errors = np.array([pose_error(e, p) for e, p in zip(estimates, poses)])
    assert errors[0, 0] > 0.2 or errors[0, 1] > 0.2  # it did not start at the answer
    assert (errors[-10:, 0] < 0.15).all() and (errors[-10:, 1] < np.radians(5)).all()


def test_bad_input() -> None:
    with pytest.raises(InputError, match="mode"):
        Localiser(GRID, mode="somewhere", initial_pose=START, rng=np.random.default_rng(0))
    with pytest.raises(InputError, match="initial_pose"):
        Localiser(GRID, mode="known", initial_pose=np.array([np.nan, 0.0, 0.0]), rng=np.random.default_rng(0))
    with pytest.raises(InputError, match="odometry"):
        LocaliserParams(odometry="gps")
    loc = make()
    scan = simulate(GRID, START)
    loc.update(1.0, scan, odom_pose=ODOM_AT_START, imu_yaw_rate=0.0)
    with pytest.raises(InputError, match="increasing"):
        loc.update(1.0, scan, odom_pose=ODOM_AT_START, imu_yaw_rate=0.0)
    with pytest.raises(InputError, match="odom_pose"):
        loc.update(2.0, scan, odom_pose=np.zeros(2), imu_yaw_rate=0.0)
