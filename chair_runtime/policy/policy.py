"""The assistance policy as the runtime uses it: features → GP → (optional) confidence and smoothing.

A non-finite feature never reaches the GP (SPEC §2.4): the policy answers zero assistance,
reports ``ok=False`` and counts it in ``rejected``. Confidence scaling and smoothing go beyond
the paper and are off by default.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tandem.chair_runtime.policy.features import FeatureOptions, FeatureStream, InputScaling, PolicyInputs
from tandem.chair_runtime.policy.gp import GPPolicy
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError


@dataclass(frozen=True)
class ConfidenceOptions:
    """Scale assistance down where the GP has seen no similar situation.

    With r = std / prior_std ∈ (0, 1] (1 = no nearby training data), the command is multiplied by
    clip(1 − (r − t0) / (t1 − t0), 0, 1): full assistance below t0, none above t1.
    """

    enabled: bool = False
    t0: float = 0.5
    t1: float = 0.9

    def __post_init__(self) -> None:
        if not (np.isfinite(self.t0) and np.isfinite(self.t1) and self.t0 < self.t1):
            raise InputError(f"confidence options need finite t0 < t1, got t0={self.t0!r}, t1={self.t1!r}")

    def factor(self, std_ratio: float | np.ndarray) -> float | np.ndarray:
        return np.clip(1.0 - (std_ratio - self.t0) / (self.t1 - self.t0), 0.0, 1.0)


class CommandSmoother:
    """First-order low-pass y ← y + (1 − e^(−Δt/τ)) (u − y), exact for input held over Δt.

    τ = 0 passes the command through. The state starts (and resets) at zero: no assistance.
    """

    def __init__(self, time_constant: float, n: int = 2) -> None:
        if not (np.isfinite(time_constant) and time_constant >= 0):
            raise InputError(f"smoothing time_constant must be finite and >= 0, got {time_constant!r}")
        self.time_constant = float(time_constant)
        self.state = np.zeros(n)

    def reset(self) -> None:
        self.state[:] = 0.0

    def __call__(self, u: np.ndarray, dt: float) -> np.ndarray:
        if self.time_constant == 0.0:
            self.state[:] = u
        else:
            if not dt > 0:
                raise ValueError(f"CommandSmoother needs dt > 0, got {dt!r}")
            self.state += -np.expm1(-dt / self.time_constant) * (u - self.state)
        return self.state.copy()


class AssistancePolicy:
    """The learned assistant: predicts the assistant's (linear, angular) joystick command, in [−1, 1]."""

    def __init__(
        self,
        gp: GPPolicy,
        *,
        feature_options: FeatureOptions = FeatureOptions(),
        scaling: InputScaling | None = None,
        confidence: ConfidenceOptions = ConfidenceOptions(),
        smoothing_time_constant: float = 0.0,
        training_features: np.ndarray | None = None,
    ) -> None:
        """``training_features``: the raw (unscaled) rows the GP was fitted on, kept for saving;
        by default recovered from the GP through the inverse scaling."""
        d = feature_options.n_features
        if gp.n_features != d:
            raise InputError(f"GP has {gp.n_features} inputs but the feature options give {d}")
        self.gp = gp
        self.feature_options = feature_options
        self.scaling = scaling if scaling is not None else InputScaling.identity(d)
        self.confidence = confidence
        self.smoother = CommandSmoother(smoothing_time_constant)
        self.training_features = (
            training_features
            if training_features is not None
            else self.scaling.mean + gp.X_train_ * self.scaling.scale
        )
        self.rejected = 0
        self.dropped_at_fit = 0
        self._inv_scale = 1.0 / self.scaling.scale
        self._x = np.empty(d)
        self._stream = FeatureStream(feature_options)

    @classmethod
    def fit(
        cls,
        features: np.ndarray,
        commands: np.ndarray,
        *,
        feature_options: FeatureOptions = FeatureOptions(),
        gp: GPPolicy | None = None,
        confidence: ConfidenceOptions = ConfidenceOptions(),
        smoothing_time_constant: float = 0.0,
        scaling: InputScaling | None = None,
    ) -> AssistancePolicy:
        """Train on one demonstration: raw features (N, D) → the assistant's commands (N, 2).

        Rows with a non-finite feature or command are dropped, as they would be rejected at run
        time; ``dropped_at_fit`` says how many. ``scaling``: keep this input scaling (a grown
        model keeping its prior) instead of fitting one to the rows.
        """
        F = np.asarray(features, dtype=float)
        Y = np.asarray(commands, dtype=float)
        d = feature_options.n_features
        if F.ndim != 2 or F.shape[1] != d or Y.shape != (F.shape[0], 2):
            raise InputError(f"training data: features must be (N, {d}) and commands (N, 2), got {F.shape} and {Y.shape}")
        keep = np.isfinite(F).all(axis=1) & np.isfinite(Y).all(axis=1)
        scaling = scaling if scaling is not None else InputScaling.fit(F[keep], feature_options.scaling)
        gp = (gp if gp is not None else GPPolicy()).fit(scaling.apply(F[keep]), Y[keep])
        policy = cls(
            gp,
            training_features=F[keep],
            feature_options=feature_options,
            scaling=scaling,
            confidence=confidence,
            smoothing_time_constant=smoothing_time_constant,
        )
        policy.dropped_at_fit = int((~keep).sum())
        return policy

    def reset(self) -> None:
        """Start of a new run: clear the smoother and the inputs' history (the counter is
        cumulative on purpose)."""
        self.smoother.reset()
        self._stream.reset()

    def predict_from_features(self, features: np.ndarray, *, dt: float = 0.0) -> tuple[np.ndarray, bool]:
        """One control tick from a raw feature vector: (command (2,), ok)."""
        x = self._x
        np.subtract(features, self.scaling.mean, out=x)
        x *= self._inv_scale
        if not np.isfinite(x).all():
            self.rejected += 1
            self.smoother.reset()
            return np.zeros(2), False
        if self.confidence.enabled:
            mean, std = self.gp.predict_one(x, return_std=True)
            mean *= self.confidence.factor(std[0] / self.gp.prior_std[0])
        else:
            mean = self.gp.predict_one(x)
        command = self.smoother(np.clip(mean, -1.0, 1.0), dt)
        return command, True

    def predict_inputs(self, inputs: PolicyInputs, *, dt: float = 0.0) -> tuple[np.ndarray, bool]:
        """One control tick from what the runtime offers (:class:`PolicyInputs`): (command, ok).

        Call it once per control tick: the ``history`` set counts ticks. ``dt`` (s since the
        previous tick) matters only with smoothing on.
        """
        return self.predict_from_features(self._stream.push(inputs), dt=dt)

    def observe(self, inputs: PolicyInputs) -> None:
        """A control tick the policy does not answer (no scan yet, or a supervisor drives): its
        inputs still enter the history, as they do in a replay of the session."""
        self._stream.append(inputs)

    def predict_command(
        self,
        scan: LaserScan,
        velocity: np.ndarray | Sequence[float],
        user_command: np.ndarray | Sequence[float],
        *,
        dt: float = 0.0,
    ) -> tuple[np.ndarray, bool]:
        """One control tick of the paper's inputs: scan, chair (v, ω) and the user's command."""
        return self.predict_inputs(PolicyInputs(scan, np.asarray(velocity, dtype=float),
                                                np.asarray(user_command, dtype=float)), dt=dt)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Offline batch (e.g. replaying a lap for RMSE): (M, D) → (M, 2), no smoothing, no counting.

        Rows with a non-finite feature get zero assistance, as they would live.
        """
        F = np.asarray(features, dtype=float)
        X = self.scaling.apply(F)
        ok = np.isfinite(X).all(axis=1)
        out = np.zeros((F.shape[0], 2))
        if ok.any():
            if self.confidence.enabled:
                mean, std = self.gp.predict(X[ok], return_std=True)
                mean *= self.confidence.factor(std[:, :1] / self.gp.prior_std[0])
            else:
                mean = self.gp.predict(X[ok])
            out[ok] = np.clip(mean, -1.0, 1.0)
        return out
