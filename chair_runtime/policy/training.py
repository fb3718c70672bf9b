"""From recorded sessions to the policy's training arrays, and back to per-lap scores.

What counts as a demonstration (paper section 5): the laps a human assistant helped with. A
session recorded with ``assist == "human"`` contributes every haptics sample inside one of its
lap windows ``[start_t, t]`` (the bell to bell of :mod:`chair_runtime.metrics`); its target is the
assistant's device position HIP2, its input the 20-D feature the live policy would have seen at
that instant (:func:`chair_runtime.metrics.replay_features`). Samples before the first scan have
no feature and are dropped by :meth:`AssistancePolicy.fit`, as the policy rejects them live.

Everything here takes :class:`~chair_runtime.recording.SessionLog` objects and returns arrays or
a fitted policy: no file I/O, no printing (the CLI does that).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from chair_runtime.policy.features import FeatureOptions
from chair_runtime.policy.gp import GPPolicy
from chair_runtime.policy.learnability import (
    RIDGE_ALPHA,
    Learnability,
    assess_learnability,
    block_folds,
    ridge_regressor,
)
from chair_runtime.policy.policy import AssistancePolicy, ConfidenceOptions
from chair_runtime.policy.replay import replay_features
from chair_runtime.protocol import AssistSource
from chair_runtime.recording import SessionLog
from chair_runtime.samples import rmse_per_axis, window_mask
from common.errors import InputError

SCORE_KEYS: tuple[str, ...] = ("rmse_linear", "rmse_angular", "assist_magnitude_human", "assist_magnitude_model")


@dataclass(frozen=True, eq=False)
class Demonstration:
    """Training rows of one or more sessions: raw features (N, D) and the assistant's HIP2 (N, 2)."""

    features: np.ndarray
    commands: np.ndarray
    n_laps: int

    @property
    def n_samples(self) -> int:
        return int(self.features.shape[0])


def lap_mask(log: SessionLog) -> np.ndarray:
    """Haptics samples inside any completed lap window ``[start_t, t]`` of the session."""
    t = np.asarray(log.haptics.get("t", np.zeros(0)), dtype=float)
    mask = np.zeros(t.shape, dtype=bool)
    for ev in log.laps:
        mask |= window_mask(t, (ev.start_t, ev.t))
    return mask


def _require_human_laps(log: SessionLog, purpose: str) -> None:
    if log.info.assist != AssistSource.HUMAN:
        raise InputError(
            f"{log.path}: session assist is {log.info.assist.value!r}; {purpose} needs a session "
            "with human assistance (tandem sim --assist human)"
        )
    if not log.laps:
        raise InputError(f"{log.path}: no completed lap in the session; {purpose} uses lap windows")
    if not log.haptics:
        raise InputError(f"{log.path}: no haptics samples")


def demonstration(logs: Sequence[SessionLog], options: FeatureOptions, *, every: int = 1) -> Demonstration:
    """The assisted-lap samples of every session, concatenated in the order given.

    ``every`` keeps every k-th lap sample of each session (20 Hz / k). Why thin: ML-II reads the
    20 Hz samples as independent, but 50 ms apart the assistant's stick barely moves, so the
    likelihood finds a near noise-free function and the GP interpolates the lap (measured over 8
    subjects: in-sample angular RMSE 0.011, later laps 0.15–0.37; every 4th sample: 0.11–0.28).
    A session without human assistance or without a completed lap is refused: training on it
    would teach the policy to do nothing.
    """
    if not logs:
        raise InputError("no demonstration sessions given")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InputError(f"every: must be a positive integer (keep every k-th sample), got {every!r}")
    features, commands, n_laps = [], [], 0
    for log in logs:
        _require_human_laps(log, "a demonstration")
        rows = np.flatnonzero(lap_mask(log))[::every]
        features.append(replay_features(log, options)[rows])
        commands.append(np.asarray(log.haptics["hip2"], dtype=float)[rows])
        n_laps += len(log.laps)
    return Demonstration(np.concatenate(features), np.concatenate(commands), n_laps)


def train_policy(
    demo: Demonstration,
    *,
    feature_options: FeatureOptions = FeatureOptions(),
    base: AssistancePolicy | None = None,
    confidence: ConfidenceOptions | None = None,
    smoothing_time_constant: float | None = None,
    n_starts: int = 3,
) -> AssistancePolicy:
    """Fit the GP policy (ML-II) on ``demo``; with ``base``, grow that model instead.

    Growing (personalisation) keeps ``base``'s training rows and feature options, appends the new
    rows, refits the input scaling and re-optimises the hyper-parameters starting from ``base``'s
    (the likelihood of the larger set has its optimum near the old one). Confidence and smoothing
    default to ``base``'s settings, or off for a fresh model.
    """
    if base is not None:
        if feature_options != base.feature_options:
            raise InputError(
                f"--append: the model's feature options {base.feature_options} differ from the requested {feature_options}"
            )
        features = np.vstack([base.training_features, demo.features])
        commands = np.vstack([base.gp.Y_train_, demo.commands])
        gp = GPPolicy(
            length_scale=base.gp.length_scale_,
            signal_variance=base.gp.signal_variance_,
            noise_variance=base.gp.noise_variance_,
            n_starts=n_starts,
        )
        confidence = base.confidence if confidence is None else confidence
        smoothing_time_constant = (
            base.smoother.time_constant if smoothing_time_constant is None else smoothing_time_constant
        )
    else:
        features, commands, gp = demo.features, demo.commands, GPPolicy(n_starts=n_starts)
    if not np.isfinite(features).all(axis=1).any():
        raise InputError("demonstration: no sample has a laser scan, so there is nothing to learn from")
    return AssistancePolicy.fit(
        features,
        commands,
        feature_options=feature_options,
        gp=gp,
        confidence=confidence if confidence is not None else ConfidenceOptions(),
        smoothing_time_constant=smoothing_time_constant if smoothing_time_constant is not None else 0.0,
    )


BASELINE_KEYS: tuple[str, ...] = ("rmse_linear_ridge", "rmse_angular_ridge")


class RidgeBaseline:
    """Ridge regression fit on a policy's own training rows: the linear baseline its GP should beat.

    Same rows, same 20-D feature, standardised; answers like ``AssistancePolicy.predict`` (zero
    for a row with a non-finite feature, clipped to [−1, 1]). Measured over the 12 HHI subjects
    of the 24-subject study it beats the one-lap GP on the angular axis for all 12.
    """

    ALPHA = RIDGE_ALPHA

    def __init__(self, policy: AssistancePolicy) -> None:
        self.model = ridge_regressor()
        self.model.fit(policy.training_features, policy.gp.Y_train_)

    def predict(self, features: np.ndarray) -> np.ndarray:
        F = np.asarray(features, dtype=float)
        ok = np.isfinite(F).all(axis=1)
        out = np.zeros((F.shape[0], 2))
        if ok.any():
            out[ok] = np.clip(self.model.predict(F[ok]), -1.0, 1.0)
        return out


@dataclass(frozen=True)
class LapScore:
    """How well the model's replayed command matches the human's HIP2 over one lap (or all)."""

    file: str
    lap: int | None  # None: all laps pooled
    track: str
    n_samples: int
    rmse_linear: float
    rmse_angular: float
    assist_magnitude_human: float
    assist_magnitude_model: float
    rmse_linear_ridge: float | None = None  # with a baseline only
    rmse_angular_ridge: float | None = None

    def as_dict(self) -> dict[str, object]:
        keys = ("file", "lap", "track", "n_samples", *SCORE_KEYS)
        if self.rmse_linear_ridge is not None:
            keys += BASELINE_KEYS
        return {k: getattr(self, k) for k in keys}


def _score(
    file: str, lap: int | None, track: str, predicted: np.ndarray, actual: np.ndarray, baseline: np.ndarray | None
) -> LapScore:
    rmse = rmse_per_axis(predicted, actual)
    ridge = rmse_per_axis(baseline, actual) if baseline is not None else (None, None)
    return LapScore(
        file=file,
        lap=lap,
        track=track,
        n_samples=int(actual.shape[0]),
        rmse_linear=float(rmse[0]),
        rmse_angular=float(rmse[1]),
        assist_magnitude_human=float(np.linalg.norm(actual, axis=1).mean()),
        assist_magnitude_model=float(np.linalg.norm(predicted, axis=1).mean()),
        rmse_linear_ridge=None if ridge[0] is None else float(ridge[0]),
        rmse_angular_ridge=None if ridge[1] is None else float(ridge[1]),
    )


def evaluate(
    policy: AssistancePolicy, logs: Sequence[SessionLog], *, baseline: bool = False
) -> tuple[list[LapScore], LapScore]:
    """Replay each session's inputs through ``policy`` (offline: no smoothing, as ``predict``).

    Returns one score per lap, in time order per session, and the pool of every lap sample of
    every session (an RMSE over all samples, not a mean of lap RMSEs). Samples before the first
    scan get zero assistance, as live. With ``baseline``, each score also holds the RMSE of
    :class:`RidgeBaseline` on the same samples.
    """
    if not logs:
        raise InputError("no sessions to evaluate")
    ridge = RidgeBaseline(policy) if baseline else None
    laps: list[LapScore] = []
    pooled_pred, pooled_base, pooled_true = [], [], []
    for log in logs:
        _require_human_laps(log, "evaluation against the assistant")
        features = replay_features(log, policy.feature_options)
        predicted = policy.predict(features)
        based = ridge.predict(features) if ridge is not None else None
        actual = np.asarray(log.haptics["hip2"], dtype=float)
        t = np.asarray(log.haptics["t"], dtype=float)
        for ev in sorted(log.laps, key=lambda e: e.t):
            m = window_mask(t, (ev.start_t, ev.t))
            if m.sum() < 1:
                raise InputError(f"{log.path}: lap {ev.lap} [{ev.start_t:g}, {ev.t:g}] s holds no haptics samples")
            laps.append(_score(str(log.path), ev.lap, ev.track, predicted[m], actual[m],
                               based[m] if based is not None else None))
        m = lap_mask(log)
        pooled_pred.append(predicted[m])
        pooled_true.append(actual[m])
        if based is not None:
            pooled_base.append(based[m])
    files = sorted({str(log.path) for log in logs})
    tracks = sorted({s.track for s in laps})
    overall = _score(",".join(files), None, ",".join(tracks), np.vstack(pooled_pred), np.vstack(pooled_true),
                     np.vstack(pooled_base) if pooled_base else None)
    return laps, overall


def learnability(
    logs: Sequence[SessionLog],
    options: FeatureOptions = FeatureOptions(),
    *,
    block_s: float = 10.0,
    n_folds: int = 5,
    on_fit: Callable[[], None] | None = None,
) -> Learnability:
    """How well the features of these sessions' laps determine the assistant's HIP2 at all.

    Every lap sample with a scan, block cross-validated within the sessions (see
    :mod:`chair_runtime.policy.learnability`); the assistant's logged aim gives the with-aim row.
    """
    if not logs:
        raise InputError("no sessions given")
    features, commands, aims, times, groups = [], [], [], [], []
    for k, log in enumerate(logs):
        _require_human_laps(log, "a learnability check")
        X = replay_features(log, options)
        rows = np.flatnonzero(lap_mask(log) & np.isfinite(X).all(axis=1))
        features.append(X[rows])
        commands.append(np.asarray(log.haptics["hip2"], dtype=float)[rows])
        aims.append(np.asarray(log.haptics["assistant_intent"], dtype=float)[rows])
        times.append(np.asarray(log.haptics["t"], dtype=float)[rows])
        groups.append(np.full(rows.size, k))
    t, group = np.concatenate(times), np.concatenate(groups)
    folds = block_folds(t, group, block_s=block_s, n_folds=n_folds)
    filled = int(np.unique(folds).size)
    if filled < n_folds:
        raise InputError(f"the laps' {t.size} samples fill only {filled} of {n_folds} folds of {block_s:g} s blocks; "
                         "use shorter blocks or fewer folds")
    return assess_learnability(
        np.vstack(features), np.vstack(commands), folds, aim=np.vstack(aims), block_s=block_s, on_fit=on_fit
    )
