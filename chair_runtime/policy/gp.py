"""Exact GP regression for the assistance policy (paper section 4, eq. 3–7; SPEC §2.4).

Kernel (eq. 7 with a signal variance, plus eq. 4's noise), one isotropic length-scale ℓ:

    k(x, x') = σ_f² exp(−|x − x'|² / (2ℓ²)),    Σ_N = K + σ_n² I,

or, with ``ard=True`` (automatic relevance determination, R&W eq. 5.1), one length-scale per
input, for inputs of different kinds (ranges, NIP, pose) that need not vary on one scale:

    k(x, x') = σ_f² exp(−½ Σ_d (x_d − x'_d)² / ℓ_d²).

Both outputs (the assistant's linear and angular command) share one kernel, hence one Cholesky
factor Σ_N = L Lᵀ and one α = Σ_N⁻¹ Y with two columns. Targets are normalised per column
(ỹ = (y − mean) / std), as scikit-learn's ``normalize_y=True`` does.

ML-II: maximise the log marginal likelihood (eq. 6) summed over the m outputs,

    log p(Ỹ | X, θ) = −½ Σ_j ỹ_jᵀ α_j − m Σ_i log L_ii − ½ n m log 2π,

with the analytic gradient (Rasmussen & Williams eq. 5.9, summed over outputs)

    ∂/∂θ_k = ½ Σ_j α_jᵀ (∂Σ_N/∂θ_k) α_j − ½ m tr(Σ_N⁻¹ ∂Σ_N/∂θ_k),

over θ = (log ℓ, log σ_f², log σ_n²) by L-BFGS-B, from several deterministic starts (the
likelihood has several optima), keeping the best. With ARD, θ = (log ℓ_1 … log ℓ_D, log σ_f²,
log σ_n²) and, with W = Σ_j α_j α_jᵀ − m Σ_N⁻¹, M = W ∘ K and r = M 1, on the inputs divided by ℓ,

    ∂/∂log ℓ_d = ½ Σ_pq M_pq (x_pd − x_qd)² = Σ_p r_p x_pd² − Σ_p x_pd (M X)_pd,

every length-scale's gradient from one (n × n)(n × D) product.

Prediction (eq. 5): mean k_*ᵀ α, variance k(x_*, x_*) − k_*ᵀ Σ_N⁻¹ k_* + σ_n² — the variance of a
noisy target y_*, as scikit-learn reports it with a WhiteKernel.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg
import scipy.optimize
from scipy.linalg import blas, lapack
from scipy.spatial.distance import pdist, squareform

from tandem.common.errors import InputError

LOG_2PI = float(np.log(2.0 * np.pi))
KERNELS: tuple[str, ...] = ("isotropic", "ard")


def squared_distances(X: np.ndarray) -> np.ndarray:
    """|x_p − x_q|² for all training pairs (exact pairwise form, no cancellation)."""
    return squareform(pdist(X, metric="sqeuclidean"))


def _cholesky(A: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor (Fortran order, upper triangle zero) of symmetric A; None if not PD.

    A is overwritten. A C-ordered symmetric matrix is its own transpose, so ``A.T`` is the
    Fortran-ordered array LAPACK wants without a copy.
    """
    L, info = lapack.dpotrf(A.T, lower=1, clean=1, overwrite_a=1)
    return L if info == 0 else None


def _factor(Kf: np.ndarray, Y: np.ndarray, sn2: float) -> tuple[np.ndarray, np.ndarray, float] | None:
    """(L, α, LML) of Σ_N = Kf + σ_n² I for targets Y (n, m); None where Σ_N is not PD."""
    n, m = Y.shape
    Ky = Kf.copy()
    Ky.flat[:: n + 1] += sn2
    L = _cholesky(Ky)
    if L is None:
        return None
    alpha = scipy.linalg.cho_solve((L, True), Y)
    return L, alpha, -0.5 * float(np.vdot(Y, alpha)) - m * float(np.log(np.diag(L)).sum()) - 0.5 * n * m * LOG_2PI


def log_marginal_likelihood(
    theta: np.ndarray | Sequence[float],
    sq_dists: np.ndarray,
    Y: np.ndarray,
    *,
    gradient: bool = False,
) -> float | tuple[float, np.ndarray]:
    """LML of (normalised) targets Y (n, m) summed over outputs, at θ = log(ℓ, σ_f², σ_n²).

    ``sq_dists`` is the (n, n) matrix of squared input distances. Returns −inf (and a zero
    gradient) where Σ_N is not numerically positive definite.
    """
    ell2, sf2, sn2 = np.exp(2.0 * theta[0]), np.exp(theta[1]), np.exp(theta[2])
    n, m = Y.shape
    Kf = np.exp(sq_dists * (-0.5 / ell2))
    Kf *= sf2
    factored = _factor(Kf, Y, sn2)
    if factored is None:
        return (-np.inf, np.zeros(3)) if gradient else -np.inf
    L, alpha, lml = factored
    if not gradient:
        return lml
    # Σ_N⁻¹ from the factor, lower triangle only (dpotri leaves the zero upper triangle alone).
    # For a symmetric M: tr(Σ_N⁻¹ M) = 2 Σ tril(Σ_N⁻¹) ∘ M − Σ diag(Σ_N⁻¹) diag(M).
    Kinv_low, info = lapack.dpotri(L, lower=1)
    if info != 0:
        return -np.inf, np.zeros(3)
    Kinv_diag = np.diag(Kinv_low).copy()
    tr_Kinv = float(Kinv_diag.sum())
    KfD = Kf * sq_dists  # ∂Σ_N/∂log ℓ = Kf ∘ D / ℓ²
    tr_KinvKfD = 2.0 * float(np.vdot(Kinv_low.T, KfD)) - float(Kinv_diag @ np.diag(KfD))
    tr_KinvKf = n - sn2 * tr_Kinv  # Σ_N⁻¹ Kf = I − σ_n² Σ_N⁻¹
    grad = 0.5 * np.array(
        [
            (float(np.vdot(alpha, KfD @ alpha)) - m * tr_KinvKfD) / ell2,
            float(np.vdot(alpha, Kf @ alpha)) - m * tr_KinvKf,
            sn2 * (float(np.vdot(alpha, alpha)) - m * tr_Kinv),
        ]
    )
    return lml, grad


def ard_log_marginal_likelihood(
    theta: np.ndarray | Sequence[float],
    X: np.ndarray,
    Y: np.ndarray,
    *,
    gradient: bool = False,
) -> float | tuple[float, np.ndarray]:
    """LML of (normalised) targets Y (n, m) at θ = log(ℓ_1 … ℓ_D, σ_f², σ_n²), inputs X (n, D)."""
    theta = np.asarray(theta, dtype=float)
    d = X.shape[1]
    inv_ell = np.exp(-theta[:d])
    sf2, sn2 = np.exp(theta[d]), np.exp(theta[d + 1])
    n, m = Y.shape
    Xs = X * inv_ell
    Kf = np.exp(squared_distances(Xs) * -0.5)
    Kf *= sf2
    factored = _factor(Kf, Y, sn2)
    if factored is None:
        return (-np.inf, np.zeros(d + 2)) if gradient else -np.inf
    L, alpha, lml = factored
    if not gradient:
        return lml
    Kinv, info = lapack.dpotri(L, lower=1)
    if info != 0:
        return -np.inf, np.zeros(d + 2)
    Kinv = Kinv + np.tril(Kinv, -1).T  # the full symmetric Σ_N⁻¹
    W = alpha @ alpha.T - m * Kinv
    M = W * Kf
    r = M.sum(axis=1)
    grad = np.empty(d + 2)
    grad[:d] = r @ (Xs * Xs) - np.einsum("pd,pd->d", Xs, M @ Xs)
    grad[d] = 0.5 * float(M.sum())
    grad[d + 1] = 0.5 * sn2 * float(np.trace(W))
    return lml, grad


def _check_bounds(name: str, bounds: tuple[float, float]) -> np.ndarray:
    lo, hi = (float(b) for b in bounds)
    if not (0.0 < lo <= hi < np.inf):
        raise InputError(f"GP option {name} must satisfy 0 < low <= high < inf, got {bounds!r}")
    return np.log([lo, hi])


class GPPolicy:
    """Exact GP regressor with a shared isotropic SE kernel; scikit-learn style ``fit`` / ``predict``.

    After ``fit`` it caches the training inputs (centred and divided by ℓ), α folded with σ_f²
    and the output scale, and the Cholesky factor, so one control-rate query is two BLAS calls
    and an ``exp`` (plus one triangular solve for the variance).
    """

    def __init__(
        self,
        *,
        length_scale: float | np.ndarray = 6.0,
        signal_variance: float = 1.0,
        noise_variance: float = 0.1,
        optimize: bool = True,
        n_starts: int = 3,
        seed: int = 0,
        normalize_y: bool = True,
        length_scale_bounds: tuple[float, float] = (1e-2, 1e4),
        signal_variance_bounds: tuple[float, float] = (1e-4, 1e4),
        noise_variance_bounds: tuple[float, float] = (1e-6, 1e2),
        max_iter: int = 200,
        ard: bool = False,
    ) -> None:
        """``ard``: one length-scale per input (``length_scale`` is the start of each, or an array
        of them)."""
        ell = np.asarray(length_scale, dtype=float)
        if not ard and ell.ndim != 0:
            raise InputError(f"GP option length_scale must be one number without ard, got shape {ell.shape}")
        if ell.ndim > 1 or not (np.isfinite(ell).all() and (ell > 0).all()):
            raise InputError(f"GP option length_scale must be positive and finite, got {length_scale!r}")
        for name, value in (
            ("signal_variance", signal_variance),
            ("noise_variance", noise_variance),
        ):
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"GP option {name} must be a positive finite number, got {value!r}")
        if n_starts < 1:
            raise InputError(f"GP option n_starts must be at least 1, got {n_starts!r}")
        self.ard = bool(ard)
        self.length_scale = ell.copy() if ell.ndim else float(ell)
        self.signal_variance = float(signal_variance)
        self.noise_variance = float(noise_variance)
        self.optimize = optimize
        self.n_starts = int(n_starts)
        self.seed = int(seed)
        self.normalize_y = normalize_y
        self.max_iter = int(max_iter)
        self._log_bounds = np.stack(
            [
                _check_bounds("length_scale_bounds", length_scale_bounds),
                _check_bounds("signal_variance_bounds", signal_variance_bounds),
                _check_bounds("noise_variance_bounds", noise_variance_bounds),
            ]
        )
        self._fitted = False

    @property
    def kernel(self) -> str:
        """"ard" (a length-scale per input) or "isotropic" (one for all)."""
        return "ard" if self.ard else "isotropic"

    @property
    def bounds(self) -> dict[str, tuple[float, float]]:
        """The (low, high) range each hyper-parameter is fitted in: a fitted model lies inside it."""
        names = ("length_scale", "signal_variance", "noise_variance")
        return {n: (float(np.exp(lo)), float(np.exp(hi))) for n, (lo, hi) in zip(names, self._log_bounds)}

    # ------------------------------------------------------------------ fitting
    def fit(self, X: np.ndarray, Y: np.ndarray) -> GPPolicy:
        """Fit hyper-parameters by ML-II (unless ``optimize=False``) and cache the predictor."""
        X, Y = self._check_training(X, Y)
        if self.normalize_y:
            y_mean = Y.mean(axis=0)
            y_std = Y.std(axis=0)
            y_std[y_std == 0.0] = 1.0
        else:
            y_mean, y_std = np.zeros(Y.shape[1]), np.ones(Y.shape[1])
        Yn = (Y - y_mean) / y_std
        d = X.shape[1]
        if self.ard:
            ell0 = np.broadcast_to(np.asarray(self.length_scale, dtype=float), (d,))
            theta0 = np.concatenate([np.log(ell0), np.log([self.signal_variance, self.noise_variance])])
            lml_of = lambda theta, gradient=False: ard_log_marginal_likelihood(theta, X, Yn, gradient=gradient)  # noqa: E731
        else:
            sq = squared_distances(X)
            theta0 = np.log([self.length_scale, self.signal_variance, self.noise_variance])
            lml_of = lambda theta, gradient=False: log_marginal_likelihood(theta, sq, Yn, gradient=gradient)  # noqa: E731
        if self.optimize:
            theta, lml = self._maximise(theta0, lml_of)
        else:
            theta, lml = theta0, float(lml_of(theta0))
        self._set_hyper(theta)
        self._cache(X, Y, y_mean, y_std, sq_dists=None if self.ard else sq)
        self.log_marginal_likelihood_ = lml
        return self

    def _set_hyper(self, theta: np.ndarray) -> None:
        values = np.exp(theta)
        self.length_scale_ = values[:-2].copy() if self.ard else float(values[0])
        self.signal_variance_, self.noise_variance_ = float(values[-2]), float(values[-1])

    @classmethod
    def from_state(
        cls,
        X: np.ndarray,
        Y: np.ndarray,
        *,
        length_scale: float | np.ndarray,
        signal_variance: float,
        noise_variance: float,
        y_mean: np.ndarray,
        y_std: np.ndarray,
    ) -> GPPolicy:
        """Rebuild a fitted GP from stored hyper-parameters and normalisation (no optimisation);
        an array of length-scales is an ARD kernel."""
        ard = np.ndim(length_scale) == 1
        gp = cls(length_scale=length_scale, signal_variance=signal_variance, noise_variance=noise_variance,
                 optimize=False, ard=ard)
        X, Y = gp._check_training(X, Y)
        if ard and np.shape(length_scale) != (X.shape[1],):
            raise InputError(f"GP: {np.shape(length_scale)[0]} length-scales for {X.shape[1]} inputs")
        gp.length_scale_, gp.signal_variance_, gp.noise_variance_ = gp.length_scale, gp.signal_variance, gp.noise_variance
        Yn = (Y - np.asarray(y_mean, dtype=float)) / np.asarray(y_std, dtype=float)
        sq = None if ard else squared_distances(X)
        gp._cache(X, Y, np.asarray(y_mean, dtype=float), np.asarray(y_std, dtype=float), sq_dists=sq)
        gp.log_marginal_likelihood_ = float(ard_log_marginal_likelihood(gp.theta, X, Yn) if ard else
                                            log_marginal_likelihood(gp.theta, sq, Yn))
        return gp

    @staticmethod
    def _check_training(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = np.ascontiguousarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if Y.ndim == 1:
            Y = Y[:, None]
        if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0] or X.shape[0] < 2:
            raise InputError(f"GP training data: X must be (N, D) and Y (N, m) with N >= 2, got {X.shape} and {Y.shape}")
        if not (np.isfinite(X).all() and np.isfinite(Y).all()):
            raise InputError("GP training data: X and Y must be finite")
        return X, Y

    def _theta_bounds(self, n_theta: int) -> np.ndarray:
        """(n_theta, 2) log bounds: the length-scale's repeated for every ARD length-scale."""
        return np.vstack([np.repeat(self._log_bounds[:1], n_theta - 2, axis=0), self._log_bounds[1:]])

    def _starts(self, theta0: np.ndarray) -> np.ndarray:
        """The initial point, then log-uniform draws within a decade of it (deterministic)."""
        bounds = self._theta_bounds(theta0.size)
        rng = np.random.default_rng(self.seed)
        draws = rng.uniform(-np.log(10.0), np.log(10.0), size=(self.n_starts - 1, 3))
        if self.ard:  # one draw per start for all length-scales alike: the isotropic starts, spread out
            draws = np.column_stack([np.repeat(draws[:, :1], theta0.size - 2, axis=1), draws[:, 1:]])
        return np.clip(np.vstack([theta0, theta0 + draws]), bounds[:, 0], bounds[:, 1])

    def _maximise(self, theta0: np.ndarray, lml_of) -> tuple[np.ndarray, float]:
        def cost(theta: np.ndarray) -> tuple[float, np.ndarray]:
            lml, grad = lml_of(theta, gradient=True)
            return -lml, -grad

        best_theta, best_lml = None, -np.inf
        bounds = self._theta_bounds(theta0.size)
        for start in self._starts(theta0):
            res = scipy.optimize.minimize(
                cost, start, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": self.max_iter}
            )
            if np.isfinite(res.fun) and -res.fun > best_lml:
                best_theta, best_lml = res.x, float(-res.fun)
        if best_theta is None:
            raise InputError("GP training data: the covariance is not positive definite at any start")
        return best_theta, best_lml

    def _cache(self, X: np.ndarray, Y: np.ndarray, y_mean: np.ndarray, y_std: np.ndarray, *,
               sq_dists: np.ndarray | None) -> None:
        """``sq_dists``: the isotropic kernel's squared distances, if already at hand (ARD: None)."""
        ell, sf2, sn2 = self.length_scale_, self.signal_variance_, self.noise_variance_
        n = X.shape[0]
        if self.ard:
            Ky = np.exp(squared_distances(X / ell) * -0.5)
        else:
            Ky = np.exp(sq_dists * (-0.5 / ell**2))
        Ky *= sf2
        Ky.flat[:: n + 1] += sn2
        L = _cholesky(Ky)
        if L is None:
            raise InputError("GP hyper-parameters: the training covariance is not positive definite")
        self.X_train_, self.Y_train_ = X, Y
        self.y_mean_, self.y_std_ = y_mean, y_std
        self.L_ = L
        self.alpha_ = scipy.linalg.cho_solve((L, True), (Y - y_mean) / y_std)
        # k_* / σ_f² = exp(Xs_i·xs − ½|Xs_i|² − ½|xs|²) with inputs centred then divided by ℓ
        # (centring keeps the expanded |Xs_i − xs|² small, so its cancellation error stays ~1e-15).
        self._centre = X.mean(axis=0)
        self._inv_ell = 1.0 / ell
        self._Xs = np.ascontiguousarray((X - self._centre) * self._inv_ell)
        self._half_sq = -0.5 * np.einsum("ij,ij->i", self._Xs, self._Xs)
        # single-query path: the whole exponent is one gemv, [Xs, −½|Xs|², 1] · [xs, 1, −½|xs|²]
        d = X.shape[1]
        self._Xs_aug = np.ascontiguousarray(np.column_stack([self._Xs, self._half_sq, np.ones(n)]))
        self._xs_aug = np.ones(d + 2)
        self._xs = self._xs_aug[:d]
        self._alpha_out = np.ascontiguousarray(self.alpha_ * (sf2 * y_std))
        self._buf = np.empty(n)
        self._prior_var = sf2 + sn2
        self._fitted = True

    # ------------------------------------------------------------------ properties
    @property
    def theta(self) -> np.ndarray:
        """log(ℓ, σ_f², σ_n²) of the fitted model (ARD: every ℓ_d, then σ_f², σ_n²)."""
        self._require_fitted()
        return np.log(np.concatenate([np.atleast_1d(self.length_scale_), [self.signal_variance_, self.noise_variance_]]))

    @property
    def log_marginal_likelihood(self) -> float:
        """LML of the normalised training targets at the fitted θ, summed over outputs."""
        self._require_fitted()
        return self.log_marginal_likelihood_

    @property
    def prior_std(self) -> np.ndarray:
        """Predictive std far from all data, √(σ_f² + σ_n²), per output in output units."""
        self._require_fitted()
        return np.sqrt(self._prior_var) * self.y_std_

    @property
    def n_features(self) -> int:
        self._require_fitted()
        return int(self.X_train_.shape[1])

    def _require_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError("GPPolicy is not fitted: call fit() first")

    # ------------------------------------------------------------------ prediction
    def predict(self, X: np.ndarray, return_std: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Batch prediction: mean (M, m) and, if asked, the std of y_* (M, m)."""
        self._require_fitted()
        Xq = (np.asarray(X, dtype=float) - self._centre) * self._inv_ell
        if Xq.ndim != 2 or Xq.shape[1] != self._Xs.shape[1]:
            raise ValueError(f"GP query must be (M, {self._Xs.shape[1]}), got {np.shape(X)}")
        exponent = Xq @ self._Xs.T
        exponent += self._half_sq
        exponent -= 0.5 * np.einsum("ij,ij->i", Xq, Xq)[:, None]
        np.minimum(exponent, 0.0, out=exponent)
        Kq = np.exp(exponent, out=exponent)  # k_* / σ_f²
        mean = Kq @ self._alpha_out + self.y_mean_
        if not return_std:
            return mean
        V = scipy.linalg.solve_triangular(self.L_, Kq.T, lower=True, check_finite=False)
        var = self._prior_var - self.signal_variance_**2 * np.einsum("ij,ij->j", V, V)
        return mean, np.sqrt(np.maximum(var, 0.0))[:, None] * self.y_std_

    def predict_one(self, x: np.ndarray, return_std: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """One query x (D,) at the control rate: preallocated buffers, no validation, no copies.

        The caller (the policy) has already checked shape and finiteness. Not thread-safe: the
        buffers are shared, one predictor per control loop.
        """
        xs, buf = self._xs, self._buf
        np.subtract(x, self._centre, out=xs)
        xs *= self._inv_ell
        self._xs_aug[-1] = -0.5 * np.dot(xs, xs)
        np.dot(self._Xs_aug, self._xs_aug, out=buf)
        np.exp(buf, out=buf)  # k_* / σ_f²
        mean = np.dot(buf, self._alpha_out)
        mean += self.y_mean_
        if not return_std:
            return mean
        v = blas.dtrsv(self.L_, buf, lower=1)  # L⁻¹ k_* / σ_f²
        var = self._prior_var - self.signal_variance_**2 * np.dot(v, v)
        return mean, np.sqrt(max(var, 0.0)) * self.y_std_
