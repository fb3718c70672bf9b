"""Policy features (REP-117 cleaning, 22.5° sampling) and the AssistancePolicy wrapper."""

from __future__ import annotations

import numpy as np
import pytest

from tandem.chair_runtime.policy.features import FeatureOptions, InputScaling, extract_features, extract_features_batch
from tandem.chair_runtime.policy.gp import GPPolicy
from tandem.chair_runtime.policy.policy import AssistancePolicy, CommandSmoother, ConfidenceOptions
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError
from tandem.console.benchmarks.gp import synthetic_demonstration

DEG = np.pi / 180.0


def full_scan(ranges_of_angle, *, n_beams: int = 1440, range_min: float = 0.1, range_max: float = 10.0) -> LaserScan:
    """360° scan, 0.25° beams starting at −180° (so every 22.5° direction has an exact beam)."""
    inc = 2 * np.pi / n_beams
    angles = -np.pi + np.arange(n_beams) * inc
    return LaserScan(np.asarray(ranges_of_angle(angles), dtype=float), -np.pi, inc, range_min, range_max)


def test_point_sampling_reads_the_beam_at_each_direction() -> None:
    scan = full_scan(lambda a: 1.0 + np.mod(a, 2 * np.pi))  # range encodes the angle in [0, 2π)
    f = extract_features(scan, (0.4, -0.2), (0.6, 0.1))
    assert f.shape == (20,)
    np.testing.assert_allclose(f[:16], 1.0 + np.arange(16) * 22.5 * DEG, atol=1e-9)
    np.testing.assert_array_equal(f[16:], [0.4, -0.2, 0.6, 0.1])


def test_rep117_cleaning_is_applied_before_sampling() -> None:
    values = {0: np.inf, 4: -np.inf, 8: np.nan, 12: 25.0, 2: 0.01}  # direction → raw range

    def ranges(a: np.ndarray) -> np.ndarray:
        r = np.full(a.shape, 3.0)
        for k, v in values.items():
            r[np.argmin(np.abs(np.angle(np.exp(1j * (a - k * 22.5 * DEG)))))] = v
        return r

    f = extract_features(full_scan(ranges, range_min=0.2, range_max=8.0), (0, 0), (0, 0))
    expected = np.full(16, 3.0)
    expected[[0, 8, 12]] = 8.0  # +inf and NaN → range_max; 25 clipped to range_max
    expected[[4, 2]] = 0.2  # −inf → range_min; 0.01 clipped up to range_min
    np.testing.assert_array_equal(f[:16], expected)
    assert np.isfinite(f).all()


def test_sector_min_catches_a_thin_obstacle_that_point_sampling_misses() -> None:
    def post(at_deg: float):
        return lambda a: np.where(np.abs(a - at_deg * DEG) < 0.1 * DEG, 0.5, 4.0)  # one beam

    point = extract_features(full_scan(post(10.0)), (0, 0), (0, 0))
    sector = extract_features(full_scan(post(10.0)), (0, 0), (0, 0), FeatureOptions(sampling="sector_min"))
    assert point[0] == 4.0 and (point[:16] == 4.0).all()
    assert sector[0] == 0.5 and (sector[1:16] == 4.0).all()
    # 12° is nearer the 22.5° direction: sector 1
    sector = extract_features(full_scan(post(12.0)), (0, 0), (0, 0), FeatureOptions(sampling="sector_min"))
    assert sector[1] == 0.5 and sector[0] == 4.0


@pytest.mark.parametrize("sampling", ["point", "sector_min"])
def test_directions_outside_a_partial_scan_read_range_max(sampling: str) -> None:
    n = 1081  # 270° front laser, 0.25° beams from −135° to +135°
    scan = LaserScan(np.full(n, 2.0), -135 * DEG, 270 * DEG / (n - 1), 0.05, 30.0)
    f = extract_features(scan, (0, 0), (0, 0), FeatureOptions(sampling=sampling))
    expected = np.full(16, 2.0)
    expected[[7, 8, 9]] = 30.0  # 157.5°, 180°, 202.5° lie behind the laser
    np.testing.assert_array_equal(f[:16], expected)


def test_batch_equals_single_and_handles_mixed_geometries() -> None:
    rng = np.random.default_rng(2)
    scans = [full_scan(lambda a: rng.uniform(0.3, 8.0, a.shape)) for _ in range(3)]
    scans.append(full_scan(lambda a: rng.uniform(0.3, 8.0, a.shape), n_beams=720))
    vel = rng.uniform(-1, 1, (4, 2))
    cmd = rng.uniform(-1, 1, (4, 2))
    for options in (FeatureOptions(), FeatureOptions(sampling="sector_min", n_sectors=8)):
        batch = extract_features_batch(scans, vel, cmd, options)
        assert batch.shape == (4, options.n_features)
        for i in range(4):
            np.testing.assert_array_equal(batch[i], extract_features(scans[i], vel[i], cmd[i], options))
    with pytest.raises(InputError, match="velocities"):
        extract_features_batch(scans, vel[:3], cmd)


def test_options_are_validated() -> None:
    with pytest.raises(InputError, match="sampling"):
        FeatureOptions(sampling="mean")
    with pytest.raises(InputError, match="scaling"):
        FeatureOptions(scaling="minmax")
    with pytest.raises(InputError, match="n_sectors"):
        FeatureOptions(n_sectors=0)
    with pytest.raises(InputError, match="t0 < t1"):
        ConfidenceOptions(t0=0.9, t1=0.5)


def test_standardise_scaling() -> None:
    X = np.array([[1.0, 5.0, 2.0], [3.0, 5.0, 4.0], [5.0, 5.0, 9.0]])
    s = InputScaling.fit(X, "standardise")
    Z = s.apply(X)
    np.testing.assert_allclose(Z[:, [0, 2]].mean(0), 0, atol=1e-15)
    np.testing.assert_allclose(Z[:, [0, 2]].std(0), 1)
    assert s.scale[1] == 1.0 and (Z[:, 1] == 0).all()  # a constant column is centred, not blown up
    np.testing.assert_array_equal(InputScaling.fit(X, "none").apply(X), X)


@pytest.fixture(scope="module")
def demo() -> tuple[np.ndarray, np.ndarray]:
    return synthetic_demonstration(120, np.random.default_rng(5))


def test_policy_predicts_the_gp_on_scaled_features_and_rejects_non_finite(demo) -> None:
    F, Y = demo
    policy = AssistancePolicy.fit(F, Y, feature_options=FeatureOptions(scaling="standardise"))
    x = F[7] + 0.05
    command, ok = policy.predict_from_features(x)
    assert ok
    expected = policy.gp.predict(((x - F.mean(0)) / F.std(0))[None, :])[0]
    np.testing.assert_allclose(command, np.clip(expected, -1, 1), atol=1e-10)
    np.testing.assert_allclose(policy.predict(F[7:8] + 0.05)[0], command, atol=1e-12)

    scan = full_scan(lambda a: np.full(a.shape, 2.0))
    command, ok = policy.predict_command(scan, (np.nan, 0.0), (0.5, 0.0))
    assert not ok and command.tolist() == [0.0, 0.0] and policy.rejected == 1
    command, ok = policy.predict_command(scan, (0.2, 0.0), (0.5, 0.0))
    assert ok and policy.rejected == 1
    bad = F[:3].copy()
    bad[1, 17] = np.inf
    out = policy.predict(bad)
    assert out[1].tolist() == [0.0, 0.0] and np.abs(out[[0, 2]]).sum() > 0


def test_fit_drops_non_finite_rows(demo) -> None:
    F, Y = demo
    F = F.copy()
    F[[3, 10], 5] = np.nan
    gp = GPPolicy(optimize=False)
    policy = AssistancePolicy.fit(F, Y, gp=gp)
    assert policy.dropped_at_fit == 2 and policy.gp.X_train_.shape == (118, 20)


def test_confidence_factor_and_scaling(demo) -> None:
    options = ConfidenceOptions(enabled=True, t0=0.5, t1=0.9)
    np.testing.assert_allclose(options.factor(np.array([0.2, 0.5, 0.7, 0.9, 1.0])), [1, 1, 0.5, 0, 0])
    F, Y = demo
    plain = AssistancePolicy.fit(F, Y, gp=GPPolicy(length_scale=6.0, noise_variance=0.01, optimize=False))
    confident = AssistancePolicy(plain.gp, confidence=options)
    x_near, x_far = F[0], F[0] + 40.0
    _, std_near = plain.gp.predict_one(x_near, return_std=True)
    ratio = std_near[0] / plain.gp.prior_std[0]
    np.testing.assert_allclose(
        confident.predict_from_features(x_near)[0],
        plain.predict_from_features(x_near)[0] * options.factor(ratio),
        atol=1e-12,
    )
    assert confident.predict_from_features(x_far)[0].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(confident.predict(F[:5]), [confident.predict_from_features(f)[0] for f in F[:5]], atol=1e-12)


def test_command_smoother_is_an_exact_first_order_lag() -> None:
    smoother = CommandSmoother(0.5)
    u = np.array([1.0, -0.5])
    for _ in range(10):
        y = smoother(u, 0.1)
    np.testing.assert_allclose(y, u * (1 - np.exp(-10 * 0.1 / 0.5)))
    one_step = CommandSmoother(0.5)(u, 1.0)  # the same elapsed time in one step: same answer
    np.testing.assert_allclose(one_step, u * (1 - np.exp(-2.0)))
    smoother.reset()
    np.testing.assert_array_equal(smoother.state, [0.0, 0.0])
    np.testing.assert_array_equal(CommandSmoother(0.0)(u, 0.1), u)


def test_policy_smoothing_resets_on_rejection(demo) -> None:
    F, Y = demo
    gp = GPPolicy(optimize=False).fit(F, Y)
    raw = AssistancePolicy(gp)
    smooth = AssistancePolicy(gp, smoothing_time_constant=0.2)
    target, _ = raw.predict_from_features(F[0])
    first, _ = smooth.predict_from_features(F[0], dt=0.1)
    np.testing.assert_allclose(first, target * (1 - np.exp(-0.5)))
    bad = F[0].copy()
    bad[0] = np.nan
    assert smooth.predict_from_features(bad, dt=0.1)[1] is False
    np.testing.assert_allclose(smooth.predict_from_features(F[0], dt=0.1)[0], first)  # restarted from zero
