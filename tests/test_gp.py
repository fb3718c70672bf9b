"""GP policy estimator against scikit-learn and against its own equations."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.optimize import approx_fprime
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from tandem.chair_runtime.policy.gp import (
    GPPolicy,
    ard_log_marginal_likelihood,
    log_marginal_likelihood,
    squared_distances,
)
from tandem.common.errors import InputError
from tandem.console.benchmarks.gp import synthetic_demonstration



HYPER = dict(length_scale=7.0, signal_variance=1.7, noise_variance=0.03)


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    X, Y = synthetic_demonstration(150, rng)
    Xq, _ = synthetic_demonstration(40, rng)
    return X, Y, Xq


def sklearn_fixed(X: np.ndarray, Y: np.ndarray, *, normalize_y: bool = True) -> GaussianProcessRegressor:
    """sklearn at HYPER without optimisation (the kernel keeps its free θ for LML queries)."""
    kernel = ConstantKernel(HYPER["signal_variance"]) * RBF(HYPER["length_scale"]) + WhiteKernel(HYPER["noise_variance"])
    return GaussianProcessRegressor(kernel, optimizer=None, normalize_y=normalize_y, alpha=0.0).fit(X, Y)


@pytest.mark.parametrize("normalize_y", [True, False])
def test_mean_std_and_lml_match_sklearn_at_fixed_hyperparameters(data, normalize_y: bool) -> None:
    X, Y, Xq = data
    ours = GPPolicy(**HYPER, optimize=False, normalize_y=normalize_y).fit(X, Y)
    peer = sklearn_fixed(X, Y, normalize_y=normalize_y)
    mean, std = ours.predict(Xq, return_std=True)
    peer_mean, peer_std = peer.predict(Xq, return_std=True)
    assert mean.shape == std.shape == (40, 2)
    np.testing.assert_allclose(mean, peer_mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(std, peer_std, rtol=0, atol=1e-9)
    # sklearn sums the per-output LMLs of the (normalised) targets, as we do
    assert ours.log_marginal_likelihood == pytest.approx(peer.log_marginal_likelihood_value_, rel=1e-10, abs=1e-8)


def test_single_query_path_equals_batch_path(data) -> None:
    X, Y, Xq = data
    gp = GPPolicy(**HYPER, optimize=False).fit(X, Y)
    mean, std = gp.predict(Xq, return_std=True)
    for i, x in enumerate(Xq):
        m1, s1 = gp.predict_one(x, return_std=True)
        np.testing.assert_allclose(m1, mean[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(s1, std[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(gp.predict_one(x), mean[i], rtol=0, atol=1e-12)


def test_predictive_equations_by_hand(data) -> None:
    """Eq. 5 written out with a dense inverse: mean k*ᵀ Σ⁻¹ ỹ, var k** − k*ᵀ Σ⁻¹ k* + σ_n²."""
    X, Y, Xq = data
    gp = GPPolicy(**HYPER, optimize=False).fit(X, Y)
    ell, sf2, sn2 = HYPER["length_scale"], HYPER["signal_variance"], HYPER["noise_variance"]
    k = lambda A, B: sf2 * np.exp(-((A[:, None, :] - B[None, :, :]) ** 2).sum(-1) / (2 * ell**2))  # noqa: E731
    Sigma_inv = np.linalg.inv(k(X, X) + sn2 * np.eye(len(X)))
    y_mean, y_std = Y.mean(0), Y.std(0)
    Ks = k(Xq, X)
    mean = Ks @ Sigma_inv @ ((Y - y_mean) / y_std) * y_std + y_mean
    var = sf2 - np.einsum("ij,jk,ik->i", Ks, Sigma_inv, Ks) + sn2
    got_mean, got_std = gp.predict(Xq, return_std=True)
    np.testing.assert_allclose(got_mean, mean, atol=1e-8)
    np.testing.assert_allclose(got_std, np.sqrt(var)[:, None] * y_std, atol=1e-8)
    # far from the data the prediction falls back to the prior
    far = np.full((1, X.shape[1]), 1e3)
    m, s = gp.predict(far, return_std=True)
    np.testing.assert_allclose(m[0], y_mean, atol=1e-12)
    np.testing.assert_allclose(s[0], gp.prior_std, atol=1e-12)
    np.testing.assert_allclose(gp.prior_std, np.sqrt(sf2 + sn2) * y_std)


def test_lml_function_matches_sklearn_for_any_theta(data) -> None:
    X, Y, _ = data
    peer = sklearn_fixed(X, Y)
    Yn = (Y - Y.mean(0)) / Y.std(0)
    sq = squared_distances(X)
    for ell, sf2, sn2 in [(6.0, 1.0, 0.1), (2.5, 0.4, 0.5), (30.0, 9.0, 0.01)]:
        ours = log_marginal_likelihood(np.log([ell, sf2, sn2]), sq, Yn)
        # sklearn's theta order for C * RBF + White: log(σ_f²), log(ℓ), log(σ_n²)
        theirs = peer.log_marginal_likelihood(np.log([sf2, ell, sn2]))
        assert ours == pytest.approx(theirs, rel=1e-10)


def test_analytic_gradient_matches_finite_differences(data) -> None:
    X, Y, _ = data
    Yn = (Y - Y.mean(0)) / Y.std(0)
    sq = squared_distances(X)
    for theta in (np.log([6.0, 1.0, 0.1]), np.log([3.0, 2.0, 0.02])):
        _, grad = log_marginal_likelihood(theta, sq, Yn, gradient=True)
        numeric = approx_fprime(theta, lambda t: log_marginal_likelihood(t, sq, Yn), 1e-6)
        np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-3)


def test_fit_reaches_at_least_sklearns_optimum(data) -> None:
    X, Y, _ = data
    ours = GPPolicy().fit(X, Y)
    kernel = ConstantKernel(1.0, (1e-4, 1e4)) * RBF(6.0, (1e-2, 1e4)) + WhiteKernel(0.1, (1e-6, 1e2))
    peer = GaussianProcessRegressor(kernel, normalize_y=True, alpha=0.0, n_restarts_optimizer=2, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        peer.fit(X, Y)
    assert ours.log_marginal_likelihood >= peer.log_marginal_likelihood_value_ - 1e-3
    # the stored LML is the LML at the stored hyper-parameters
    Yn = (Y - Y.mean(0)) / Y.std(0)
    assert ours.log_marginal_likelihood == pytest.approx(log_marginal_likelihood(ours.theta, squared_distances(X), Yn))
    # and the optimum is stationary (interior) or on a bound
    _, grad = log_marginal_likelihood(ours.theta, squared_distances(X), Yn, gradient=True)
    assert np.abs(grad).max() < 1e-2 * max(1.0, abs(ours.log_marginal_likelihood))


# ------------------------------------------------------------------ ARD: one length-scale per input
def ard_peer(X: np.ndarray, Y: np.ndarray, ell: np.ndarray, sf2: float, sn2: float) -> GaussianProcessRegressor:
    kernel = ConstantKernel(sf2) * RBF(ell) + WhiteKernel(sn2)
    return GaussianProcessRegressor(kernel, optimizer=None, normalize_y=True, alpha=0.0).fit(X, Y)


def test_ard_lml_and_gradient_match_sklearns_anisotropic_rbf(data) -> None:
    X, Y, _ = data
    d = X.shape[1]
    Yn = (Y - Y.mean(0)) / Y.std(0)
    ell = np.geomspace(1.0, 40.0, d)
    peer = ard_peer(X, Y, ell, 1.3, 0.05)
    for scale, sf2, sn2 in [(1.0, 1.3, 0.05), (0.5, 0.4, 0.3), (3.0, 5.0, 0.01)]:
        theta = np.concatenate([np.log(ell * scale), np.log([sf2, sn2])])
        ours, grad = ard_log_marginal_likelihood(theta, X, Yn, gradient=True)
        # sklearn's θ order for C * RBF(ℓ_1…ℓ_D) + White: log σ_f², log ℓ_1 … log ℓ_D, log σ_n²
        theirs, their_grad = peer.log_marginal_likelihood(np.concatenate([[theta[d]], theta[:d], [theta[d + 1]]]),
                                                          eval_gradient=True)
        assert ours == pytest.approx(theirs, rel=1e-9)
        np.testing.assert_allclose(grad[[d, *range(d), d + 1]], their_grad, rtol=1e-7, atol=1e-6)
    # one length-scale for all inputs is the isotropic kernel
    iso = np.log([6.0, 1.0, 0.1])
    same = np.concatenate([np.full(d, iso[0]), iso[1:]])
    assert ard_log_marginal_likelihood(same, X, Yn) == pytest.approx(log_marginal_likelihood(iso, squared_distances(X), Yn))


def test_ard_fit_reaches_sklearns_optimum_and_predicts_like_it(data) -> None:
    X, Y, Xq = data
    ours = GPPolicy(ard=True).fit(X, Y)
    assert ours.kernel == "ard" and ours.length_scale_.shape == (X.shape[1],)
    kernel = ConstantKernel(1.0, (1e-4, 1e4)) * RBF(np.full(X.shape[1], 6.0), (1e-2, 1e4)) + WhiteKernel(0.1, (1e-6, 1e2))
    peer = GaussianProcessRegressor(kernel, normalize_y=True, alpha=0.0, n_restarts_optimizer=2, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        peer.fit(X, Y)
    assert ours.log_marginal_likelihood >= peer.log_marginal_likelihood_value_ - 1e-2
    fixed = ard_peer(X, Y, ours.length_scale_, ours.signal_variance_, ours.noise_variance_)
    mean, std = ours.predict(Xq, return_std=True)
    peer_mean, peer_std = fixed.predict(Xq, return_std=True)
    np.testing.assert_allclose(mean, peer_mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(std, peer_std, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ours.predict_one(Xq[3]), mean[3], rtol=0, atol=1e-12)


def test_fit_is_deterministic_and_better_than_the_initial_point(data) -> None:
    X, Y, _ = data
    a, b = GPPolicy(seed=3).fit(X, Y), GPPolicy(seed=3).fit(X, Y)
    assert a.theta.tolist() == b.theta.tolist()
    fixed = GPPolicy(optimize=False).fit(X, Y)  # the paper's initial ℓ = 6
    assert a.log_marginal_likelihood > fixed.log_marginal_likelihood


def test_noise_variance_recovered_on_a_known_function() -> None:
    rng = np.random.default_rng(0)
    X = rng.uniform(-3, 3, (250, 2))
    f = np.stack([np.sin(X[:, 0]), np.cos(X[:, 1])], axis=1)
    Y = f + 0.1 * rng.standard_normal(f.shape)
    gp = GPPolicy(normalize_y=False, length_scale=1.0).fit(X, Y)
    assert gp.noise_variance_ == pytest.approx(0.01, rel=0.35)
    Xq = rng.uniform(-2.5, 2.5, (100, 2))
    truth = np.stack([np.sin(Xq[:, 0]), np.cos(Xq[:, 1])], axis=1)
    assert np.sqrt(np.mean((gp.predict(Xq) - truth) ** 2)) < 0.05


def test_from_state_rebuilds_the_same_predictor(data) -> None:
    X, Y, Xq = data
    gp = GPPolicy().fit(X, Y)
    again = GPPolicy.from_state(
        X,
        Y,
        length_scale=gp.length_scale_,
        signal_variance=gp.signal_variance_,
        noise_variance=gp.noise_variance_,
        y_mean=gp.y_mean_,
        y_std=gp.y_std_,
    )
    np.testing.assert_array_equal(again.predict(Xq), gp.predict(Xq))
    assert again.log_marginal_likelihood == pytest.approx(gp.log_marginal_likelihood, rel=1e-12)


def test_bad_training_data_and_options_raise_input_error(data) -> None:
    X, Y, _ = data
    bad = X.copy()
    bad[3, 2] = np.nan
    with pytest.raises(InputError, match="finite"):
        GPPolicy().fit(bad, Y)
    with pytest.raises(InputError, match="N >= 2"):
        GPPolicy().fit(X, Y[:-1])
    with pytest.raises(InputError, match="length_scale"):
        GPPolicy(length_scale=-1.0)
    with pytest.raises(InputError, match="noise_variance_bounds"):
        GPPolicy(noise_variance_bounds=(0.0, 1.0))
    with pytest.raises(RuntimeError, match="not fitted"):
        GPPolicy().predict(X)
