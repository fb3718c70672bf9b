"""From recorded sessions to the policy's training arrays, and back to per-lap scores.

What counts as a demonstration (paper section 5): the laps a human assistant helped with. A
session recorded with ``assist == "human"`` contributes every haptics sample inside one of its
lap windows ``[start_t, t]`` (the bell to bell of :mod:`analysis.metrics`); its target is the
assistant's device position HIP2, its input the 20-D feature the live policy would have seen at
that instant (:func:`chair_runtime.policy.replay.replay_features`). Samples before the first scan have
no feature and are dropped by :meth:`AssistancePolicy.fit`, as the policy rejects them live.

:func:`lap_samples` is the one place a session becomes samples: ``tandem train``, the chair's
train service (:func:`train_from_recording`), ``tandem evaluate`` and the learnability check all
read a session through it, so they see the same samples, lap rules and refusals. Everything
takes :class:`~chair_runtime.recording.SessionLog` objects and returns arrays or a fitted policy,
except the two file-facing entry points :func:`fit_from_recordings` and :func:`train_from_recording`
shared by the CLI and the chair; nothing prints (callers get progress through a callback).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tandem.chair_runtime.policy.features import FeatureOptions
from tandem.chair_runtime.policy.gp import KERNELS, GPPolicy
from tandem.chair_runtime.policy.model_file import save_model
from tandem.chair_runtime.policy.learnability import (
    RIDGE_ALPHA,
    Learnability,
    assess_learnability,
    block_folds,
    ridge_regressor,
)
from tandem.chair_runtime.policy.policy import AssistancePolicy, ConfidenceOptions
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.protocol import AssistSource, LapEvent
from tandem.chair_runtime.recording import SessionLog, read_session
from tandem.chair_runtime.samples import rmse_per_axis, runs, taken_over, window_mask
from tandem.common.errors import InputError

SCORE_KEYS: tuple[str, ...] = ("rmse_linear", "rmse_angular", "assist_magnitude_human", "assist_magnitude_model")


@dataclass(frozen=True, eq=False)
class Demonstration:
    """Training rows of one or more sessions: raw features (N, D) and the assistant's HIP2 (N, 2),
    from ``n_laps`` demonstrated laps or ``n_interventions`` take-overs."""

    features: np.ndarray
    commands: np.ndarray
    n_laps: int
    n_interventions: int = 0

    @classmethod
    def of_interventions(cls, found: Sequence[Interventions], *, every: int = 1) -> Demonstration:
        """The training rows of sessions' take-overs (:func:`intervention_samples`), every k-th."""
        return cls(np.concatenate([f.features[::every] for f in found]),
                   np.concatenate([f.commands[::every] for f in found]), 0, sum(len(f.segments) for f in found))

    @property
    def n_samples(self) -> int:
        return int(self.features.shape[0])


def _check_lap(lap: int | None) -> None:
    if lap is not None and (isinstance(lap, bool) or not isinstance(lap, (int, np.integer)) or lap < 1):
        raise InputError(f"lap: must be a lap number >= 1 (or every lap), got {lap!r}")


def select_laps(log: SessionLog, lap: int | None = None) -> tuple[LapEvent, ...]:
    """The session's completed laps in time order; with ``lap``, only the one logged with that number.

    The number is the logged ``LapEvent.lap`` (what ``tandem evaluate`` prints), not a position.
    """
    _check_lap(lap)
    laps = tuple(sorted(log.laps, key=lambda e: e.t))
    if lap is None:
        return laps
    chosen = tuple(ev for ev in laps if ev.lap == lap)
    if not chosen:
        have = ", ".join(str(ev.lap) for ev in laps) or "none"
        raise InputError(f"{log.path}: no lap {lap} in the session (its laps: {have})")
    return chosen


def lap_mask(log: SessionLog, lap: int | None = None) -> np.ndarray:
    """Haptics samples inside any selected completed lap window ``[start_t, t]`` of the session."""
    t = np.asarray(log.haptics.get("t", np.zeros(0)), dtype=float)
    mask = np.zeros(t.shape, dtype=bool)
    for ev in select_laps(log, lap):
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


@dataclass(frozen=True, eq=False)
class LapSamples:
    """One session's haptics samples inside its selected lap windows, in time order.

    ``rows`` index the session's haptics arrays; ``features`` is the input the live policy saw at
    each (NaN before the first scan), ``commands`` the assistant's HIP2, ``laps`` the windows.
    """

    laps: tuple[LapEvent, ...]
    rows: np.ndarray
    t: np.ndarray
    features: np.ndarray
    commands: np.ndarray

    def in_lap(self, ev: LapEvent) -> np.ndarray:
        """The samples inside ``ev``'s window (a sample on a shared bell belongs to both laps)."""
        return window_mask(self.t, (ev.start_t, ev.t))


def lap_samples(log: SessionLog, options: FeatureOptions, *, lap: int | None = None,
                purpose: str = "a demonstration") -> LapSamples:
    """Every haptics sample (20 Hz) inside the session's lap windows, with the held scan's feature.

    Why every haptics sample and not one per scan: the live policy answers at the control rate
    from the newest scan, so these are the inputs it will see. A session without human
    assistance or without a completed lap is refused (``purpose`` says for what): its HIP2 would
    teach or score doing nothing.
    """
    _require_human_laps(log, purpose)
    laps = select_laps(log, lap)
    rows = np.flatnonzero(lap_mask(log, lap))
    return LapSamples(
        laps=laps,
        rows=rows,
        t=np.asarray(log.haptics["t"], dtype=float)[rows],
        features=replay_features(log, options)[rows],
        commands=np.asarray(log.haptics["hip2"], dtype=float)[rows],
    )


@dataclass(frozen=True, eq=False)
class Interventions:
    """One supervised session's take-overs: per run of samples in which the assistant held HIP₂
    instead of the policy, its (start, end) on the haptics clock; and all their samples, with the
    feature the policy saw and what she did (HIP₂) — where the policy was wrong, and the answer."""

    segments: tuple[tuple[float, float], ...]
    rows: np.ndarray
    features: np.ndarray
    commands: np.ndarray


def intervention_samples(log: SessionLog, options: FeatureOptions) -> Interventions:
    """Every haptics sample of a supervised learned session in which the assistant had taken over.

    Every such sample, in a lap or not: a take-over that saved a lap which then timed out is the
    most telling of all. A session that is not assist learned, or that does not log who drove
    HIP₂ per tick (recorded before tandem kept it), is refused; one with no take-over gives none."""
    if log.info.assist != AssistSource.LEARNED:
        raise InputError(f"{log.path}: session assist is {log.info.assist.value!r}; interventions come from "
                         "supervised learned sessions (tandem sim --assist learned --supervised)")
    sources = log.haptics.get("hip2_source")
    if sources is None or (sources.size and not np.any(sources != "")):
        raise InputError(f"{log.path}: the log does not say who drove HIP2 per tick (recorded by an older "
                         "tandem): no interventions can be read from it")
    held = taken_over(sources)
    t = np.asarray(log.haptics["t"], dtype=float)
    rows = np.flatnonzero(held)
    return Interventions(
        segments=tuple((float(t[a]), float(t[b])) for a, b in runs(held)),
        rows=rows,
        features=replay_features(log, options)[rows] if rows.size else np.zeros((0, options.n_features)),
        commands=np.asarray(log.haptics["hip2"], dtype=float)[rows],
    )


def demonstration(logs: Sequence[SessionLog], options: FeatureOptions, *, every: int = 1,
                  lap: int | None = None, interventions: bool = False) -> Demonstration:
    """The assisted-lap samples of every session (:func:`lap_samples`), concatenated in the order given.

    ``lap`` keeps only the lap of that number in each session (default: every completed lap).
    ``every`` keeps every k-th lap sample of each session (20 Hz / k). Why thin: ML-II reads the
    20 Hz samples as independent, but 50 ms apart the assistant's stick barely moves, so the
    likelihood finds a near noise-free function and the GP interpolates the lap (measured over 8
    subjects: in-sample angular RMSE 0.011, later laps 0.15–0.37; every 4th sample: 0.11–0.28).

    ``interventions``: the sessions are supervised learned ones, and the rows are their
    take-overs (:func:`intervention_samples`) instead of demonstrated laps.
    """
    if not logs:
        raise InputError("no demonstration sessions given")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InputError(f"every: must be a positive integer (keep every k-th sample), got {every!r}")
    if interventions:
        return Demonstration.of_interventions([intervention_samples(log, options) for log in logs], every=every)
    features, commands, n_laps = [], [], 0
    for log in logs:
        samples = lap_samples(log, options, lap=lap)
        features.append(samples.features[::every])
        commands.append(samples.commands[::every])
        n_laps += len(samples.laps)
    return Demonstration(np.concatenate(features), np.concatenate(commands), n_laps)


def train_policy(
    demo: Demonstration,
    *,
    feature_options: FeatureOptions = FeatureOptions(),
    base: AssistancePolicy | None = None,
    confidence: ConfidenceOptions | None = None,
    smoothing_time_constant: float | None = None,
    n_starts: int = 3,
    kernel: str = "isotropic",
) -> AssistancePolicy:
    """Fit the GP policy (ML-II) on ``demo``; with ``base``, grow that model instead.

    ``kernel``: "isotropic" (the paper's one length-scale) or "ard" (one per input; a grown
    model keeps its base's kernel).

    Growing (personalisation) keeps ``base``'s training rows and feature options, appends the new
    rows, refits the input scaling and re-optimises the hyper-parameters starting from ``base``'s
    (the likelihood of the larger set has its optimum near the old one). Confidence and smoothing
    default to ``base``'s settings, or off for a fresh model.

    Growing by interventions (``demo.n_interventions``) keeps ``base``'s hyper-parameters and input
    scaling — its prior of how her command varies with the state, learned from her demonstration —
    and conditions the GP on the new rows: the posterior weighs each take-over sample by how
    well the existing rows already explain its neighbourhood, which is the weighting the data
    gives. Re-optimised instead, ML-II reads a take-over's 20 Hz samples as independent and
    shrinks the length scale towards memorising them (measured over the 12 HRI subjects of the
    24-subject study, 3 rounds: 3.04 → 0.16 for one whose first round she drove for 69 % of the
    time; 2.5 → 1.5–1.9 for others), and the model then reverts to its mean away from them.
    """
    keep_prior = base is not None and demo.n_interventions > 0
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
            optimize=not keep_prior,
            ard=base.gp.ard,
        )
        confidence = base.confidence if confidence is None else confidence
        smoothing_time_constant = (
            base.smoother.time_constant if smoothing_time_constant is None else smoothing_time_constant
        )
    else:
        if kernel not in KERNELS:
            raise InputError(f"--kernel: must be one of {', '.join(KERNELS)}, got {kernel!r}")
        features, commands, gp = demo.features, demo.commands, GPPolicy(n_starts=n_starts, ard=kernel == "ard")
    if not np.isfinite(features).all(axis=1).any():
        raise InputError("demonstration: no sample has a laser scan, so there is nothing to learn from")
    return AssistancePolicy.fit(
        features,
        commands,
        feature_options=feature_options,
        gp=gp,
        confidence=confidence if confidence is not None else ConfidenceOptions(),
        smoothing_time_constant=smoothing_time_constant if smoothing_time_constant is not None else 0.0,
        scaling=base.scaling if keep_prior else None,
    )


@dataclass(frozen=True, eq=False)
class Fitted:
    """A policy fitted on recordings, the rows it was built from and how long the GP fit took."""

    policy: AssistancePolicy
    demo: Demonstration
    fit_time_s: float


def fit_from_recordings(
    paths: Sequence[str | os.PathLike[str]],
    *,
    lap: int | None = None,
    options: FeatureOptions = FeatureOptions(),
    every: int = 1,
    base: AssistancePolicy | None = None,
    confidence: ConfidenceOptions | None = None,
    smoothing_time_constant: float | None = None,
    interventions: bool = False,
    kernel: str = "isotropic",
    progress: Callable[[str], None] | None = None,
) -> Fitted:
    """Read the session logs, build their :func:`demonstration` and fit the policy on it.

    ``interventions``: the logs are supervised learned sessions whose take-overs grow ``base``
    (required); with none in them ``base`` comes back as it was, unfitted (``fit_time_s`` 0).

    The one path from recordings to a model: ``tandem train`` and the chair's train service both
    call it, so with the same arguments they fit the same rows and get the same model. The fit
    runs on one BLAS thread: on a shared machine threaded BLAS waits on preempted threads and a
    seconds-long fit turns into minutes (and the chair's real-time loops keep their cores).
    """
    from threadpoolctl import threadpool_limits

    say = progress if progress is not None else (lambda _message: None)
    _check_lap(lap)
    if interventions and base is None:
        raise InputError("--interventions: they refine a model: give the one that drove (--append MODEL.npz)")
    logs = []
    for path in paths:
        say(f"reading {path}")
        logs.append(read_session(path))
    demo = demonstration(logs, options, every=every, lap=lap, interventions=interventions)
    grown = f" + {base.gp.X_train_.shape[0]} of the grown model" if base is not None else ""
    if interventions:
        if demo.n_samples == 0:
            say("no take-over in the sessions: the model stays as it was")
            return Fitted(base, demo, 0.0)
        say(f"{demo.n_samples} samples from {demo.n_interventions} take-over(s){grown}; fitting the GP")
    else:
        say(f"{demo.n_samples} samples from {demo.n_laps} assisted lap(s){grown}; fitting the GP")
    with threadpool_limits(limits=1):
        t0 = time.perf_counter()
        policy = train_policy(demo, feature_options=options, base=base, confidence=confidence,
                              smoothing_time_constant=smoothing_time_constant, kernel=kernel)
        fit_time_s = time.perf_counter() - t0
    return Fitted(policy, demo, fit_time_s)


def write_model(path: str | os.PathLike[str], policy: AssistancePolicy, *, option: str = "") -> None:
    """:func:`save_model` (atomic) with a write failure as an InputError naming the file."""
    try:
        save_model(path, policy)
    except OSError as exc:
        where = f"{option} {path}" if option else str(path)
        raise InputError(f"{where}: cannot write ({exc.strerror or exc})") from None


def model_path_for(recording: str | os.PathLike[str]) -> Path:
    """Where the chair keeps the model trained on ``recording``: ``<stem>.model.npz`` beside it."""
    path = Path(recording)
    return path.with_name(f"{path.stem}.model.npz")


def train_from_recording(
    path: str | os.PathLike[str],
    *,
    lap: int | None = None,
    out: str | os.PathLike[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[AssistancePolicy, str]:
    """The chair's "train from demonstration": ``tandem train PATH [--lap N] --out OUT`` in-process.

    Same builder, defaults and refusals as the CLI (:func:`fit_from_recordings`); the model is
    written to ``out`` (default :func:`model_path_for`) so a researcher can reuse it. Returns the
    policy and a one-line description for the chair's status.
    """
    path = Path(path)
    target = model_path_for(path) if out is None else Path(out)
    fitted = fit_from_recordings([path], lap=lap, progress=progress)
    write_model(target, fitted.policy)
    laps = f"lap {lap}" if lap is not None else f"{fitted.demo.n_laps} assisted lap(s)"
    n = fitted.policy.gp.X_train_.shape[0]
    return fitted.policy, f"{n} samples of {laps} of {path.name}; model saved to {target}"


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
        samples = lap_samples(log, policy.feature_options, purpose="evaluation against the assistant")
        predicted = policy.predict(samples.features)
        based = ridge.predict(samples.features) if ridge is not None else None
        for ev in samples.laps:
            m = samples.in_lap(ev)
            if m.sum() < 1:
                raise InputError(f"{log.path}: lap {ev.lap} [{ev.start_t:g}, {ev.t:g}] s holds no haptics samples")
            laps.append(_score(str(log.path), ev.lap, ev.track, predicted[m], samples.commands[m],
                               based[m] if based is not None else None))
        pooled_pred.append(predicted)
        pooled_true.append(samples.commands)
        if based is not None:
            pooled_base.append(based)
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
    with_aim: bool = True,
    on_fit: Callable[[], None] | None = None,
) -> Learnability:
    """How well the features of these sessions' laps determine the assistant's HIP2 at all.

    Every lap sample with a scan, block cross-validated within the sessions (see
    :mod:`chair_runtime.policy.learnability`); the assistant's logged aim gives the with-aim row
    (``with_aim=False``: not measured, a third fewer fits). One BLAS and OpenMP thread, as
    :func:`fit_from_recordings`: the boosting's threads spin on a shared machine.
    """
    from threadpoolctl import threadpool_limits

    if not logs:
        raise InputError("no sessions given")
    features, commands, aims, times, groups = [], [], [], [], []
    for k, log in enumerate(logs):
        samples = lap_samples(log, options, purpose="a learnability check")
        ok = np.isfinite(samples.features).all(axis=1)
        features.append(samples.features[ok])
        commands.append(samples.commands[ok])
        aims.append(np.asarray(log.haptics["assistant_intent"], dtype=float)[samples.rows[ok]])
        times.append(samples.t[ok])
        groups.append(np.full(int(ok.sum()), k))
    t, group = np.concatenate(times), np.concatenate(groups)
    folds = block_folds(t, group, block_s=block_s, n_folds=n_folds)
    filled = int(np.unique(folds).size)
    if filled < n_folds:
        raise InputError(f"the laps' {t.size} samples fill only {filled} of {n_folds} folds of {block_s:g} s blocks; "
                         "use shorter blocks or fewer folds")
    with threadpool_limits(limits=1):
        return assess_learnability(np.vstack(features), np.vstack(commands), folds,
                                   aim=np.vstack(aims) if with_aim else None, block_s=block_s, on_fit=on_fit)
