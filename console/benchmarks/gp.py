"""GP policy: our cached predictor and ML-II fit beside scikit-learn's on the same data.

Data are synthetic but shaped like the policy's features (16 ranges in [0.3, 8] m, v, ω and a
joystick command) with smooth 2-D targets, so length-scale and conditioning resemble a lap.

Both sides run with one BLAS thread: on a shared machine (and on the chair, where the runtime,
transport and console compete for the cores) threaded BLAS waits on preempted threads and turns
a 0.3 s fit into 15 s, which measures the scheduler, not the algorithm.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

from tandem.chair_runtime.policy.gp import GPPolicy
from tandem.console.benchmarks import BenchResult, time_per_call


def synthetic_demonstration(n: int, rng: np.random.Generator, *, noise: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(n, 20) features and (n, 2) assistant commands: smooth in ranges and user command, + noise."""
    ranges = rng.uniform(0.3, 8.0, (n, 16))
    velocity = rng.uniform([-0.3, -1.0], [1.0, 1.0], (n, 2))
    user = rng.uniform(-1.0, 1.0, (n, 2))
    X = np.hstack([ranges, velocity, user])
    front, left, right = ranges[:, 0], ranges[:, 4], ranges[:, 12]
    Y = np.stack(
        [
            np.sin(0.6 * front) * user[:, 0] + 0.3 * np.cos(0.5 * ranges[:, 3]) - 0.2 * velocity[:, 0],
            np.cos(0.5 * left) - 0.5 * np.sin(0.4 * right) * user[:, 1] + 0.1 * velocity[:, 1],
        ],
        axis=1,
    )
    return X, Y + noise * rng.standard_normal((n, 2))


def run(*, quick: bool) -> list[BenchResult]:
    with threadpool_limits(1):
        return _run(quick=quick)


def _run(*, quick: bool) -> list[BenchResult]:
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    rng = np.random.default_rng(0)
    results: list[BenchResult] = []

    for n in (600,) if quick else (600, 2400):
        X, Y = synthetic_demonstration(n, rng)
        ours = GPPolicy(length_scale=10.0, signal_variance=2.0, noise_variance=0.01, optimize=False).fit(X, Y)
        kernel = ConstantKernel(2.0, "fixed") * RBF(10.0, "fixed") + WhiteKernel(0.01, "fixed")
        peer = GaussianProcessRegressor(kernel, optimizer=None, normalize_y=True, alpha=0.0).fit(X, Y)
        x = synthetic_demonstration(1, rng)[0][0]
        x2 = x[None, :]
        diff = float(np.abs(ours.predict_one(x) - peer.predict(x2)[0]).max())
        results.append(
            BenchResult(
                f"gp predict one query mean N={n}",
                time_per_call(lambda: ours.predict_one(x)) * 1e6,
                time_per_call(lambda: peer.predict(x2)) * 1e6,
                "us",
                peer_name="sklearn GaussianProcessRegressor.predict",
                note=f"same hyper-parameters; max |Δmean| = {diff:.1e}",
            )
        )
        sd = float(np.abs(ours.predict_one(x, return_std=True)[1] - peer.predict(x2, return_std=True)[1][0]).max())
        results.append(
            BenchResult(
                f"gp predict one query mean+std N={n}",
                time_per_call(lambda: ours.predict_one(x, return_std=True)) * 1e6,
                time_per_call(lambda: peer.predict(x2, return_std=True)) * 1e6,
                "us",
                peer_name="sklearn GaussianProcessRegressor.predict(return_std=True)",
                note=f"float64 triangular solve; max |Δstd| = {sd:.1e}",
            )
        )

    for n in (300, 600) if quick else (600, 1200, 2400):
        X, Y = synthetic_demonstration(n, rng)
        t0 = time.perf_counter()
        ours = GPPolicy(n_starts=3).fit(X, Y)
        t_ours = time.perf_counter() - t0
        kernel = ConstantKernel(1.0, (1e-4, 1e4)) * RBF(6.0, (1e-2, 1e4)) + WhiteKernel(0.1, (1e-6, 1e2))
        peer = GaussianProcessRegressor(kernel, normalize_y=True, alpha=0.0, n_restarts_optimizer=2, random_state=0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            t0 = time.perf_counter()
            peer.fit(X, Y)
            t_peer = time.perf_counter() - t0
        results.append(
            BenchResult(
                f"gp fit ML-II N={n}",
                t_ours,
                t_peer,
                "s",
                peer_name="sklearn GaussianProcessRegressor.fit (3 starts)",
                note=(
                    f"3 starts each; LML ours {ours.log_marginal_likelihood:.3f} "
                    f"(l={ours.length_scale_:.3g}), sklearn {peer.log_marginal_likelihood_value_:.3f}"
                ),
            )
        )
    results += _ard(rng, quick=quick)
    return results


def _ard(rng: np.random.Generator, *, quick: bool) -> list[BenchResult]:
    """The ARD kernel on a 30-D input (the paper's 20 + nip + history): a control-rate query and
    the fit, each beside sklearn's anisotropic RBF."""
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    def wide(n: int) -> tuple[np.ndarray, np.ndarray]:
        X, Y = synthetic_demonstration(n, rng)
        return np.hstack([X, rng.uniform(-1.0, 1.0, (n, 10))]), Y

    X, Y = wide(600)
    ell = np.geomspace(2.0, 50.0, X.shape[1])
    ours = GPPolicy(length_scale=ell, signal_variance=2.0, noise_variance=0.01, optimize=False, ard=True).fit(X, Y)
    kernel = ConstantKernel(2.0, "fixed") * RBF(ell, "fixed") + WhiteKernel(0.01, "fixed")
    peer = GaussianProcessRegressor(kernel, optimizer=None, normalize_y=True, alpha=0.0).fit(X, Y)
    x = wide(1)[0][0]
    diff = float(np.abs(ours.predict_one(x) - peer.predict(x[None, :])[0]).max())
    results = [BenchResult("gp ARD predict one query mean N=600 D=30", time_per_call(lambda: ours.predict_one(x)) * 1e6,
                           time_per_call(lambda: peer.predict(x[None, :])) * 1e6, "us",
                           peer_name="sklearn GaussianProcessRegressor.predict, anisotropic RBF",
                           note=f"same hyper-parameters; max |Δmean| = {diff:.1e}; the control tick is 50 000 us")]
    n = 300 if quick else 600
    X, Y = wide(n)
    t0 = time.perf_counter()
    ours = GPPolicy(n_starts=1, ard=True).fit(X, Y)
    t_ours = time.perf_counter() - t0
    kernel = ConstantKernel(1.0, (1e-4, 1e4)) * RBF(np.full(X.shape[1], 6.0), (1e-2, 1e4)) + WhiteKernel(0.1, (1e-6, 1e2))
    peer = GaussianProcessRegressor(kernel, normalize_y=True, alpha=0.0, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        t0 = time.perf_counter()
        peer.fit(X, Y)
        t_peer = time.perf_counter() - t0
    results.append(BenchResult(f"gp ARD fit ML-II N={n} D=30", t_ours, t_peer, "s",
                               peer_name="sklearn GaussianProcessRegressor.fit, anisotropic RBF (1 start)",
                               note=f"1 start each; LML ours {ours.log_marginal_likelihood:.3f}, "
                                    f"sklearn {peer.log_marginal_likelihood_value_:.3f}"))
    return results
