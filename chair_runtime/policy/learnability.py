"""How much of the assistant's command the policy's inputs determine at all.

The paper reports RMSE < 0.06 for a GP trained on one lap. Whether *any* learner could reach a
target on some data is a property of the data, not of the GP: if the assistant's command depends
on things the 20-D feature does not hold (her reaction delay, what she saw in the full scan, her
own stick), no model of the feature gets below that floor. This module estimates the floor.

    ceiling   gradient boosting (a flexible learner) trained and tested on the *same* sessions,
              in interleaved blocks of ``block_s`` seconds (block cross-validation): the best a
              learner of the feature can do with in-distribution data, so an optimistic bound for
              a one-lap model tested on later laps
    linear    ridge regression on the same folds: how much of it is a linear function
    with_aim  the ceiling again with the assistant's aim (``assistant_intent``: where her hand
              pushes the stick, in simulation her hidden judgement) as two extra inputs: what the
              feature is missing, if it drops far below the ceiling (an upper bound on that:
              while she rests her aim is her own stick, so it holds part of the target)

Contiguous blocks, not shuffled samples: at 20 Hz neighbouring samples are nearly equal, so a
shuffled split would test on copies of the training rows. Pure: arrays in, numbers out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tandem.chair_runtime.samples import rmse_per_axis
from tandem.common.errors import InputError

MIN_FOLDS = 2


def block_folds(t: np.ndarray, group: np.ndarray, *, block_s: float, n_folds: int) -> np.ndarray:
    """Fold index per sample: blocks of ``block_s`` seconds within each group, dealt round-robin.

    ``group`` keeps blocks from spanning two sessions (their clocks both start near zero). The
    deal continues across groups, so short sessions still fill every fold.
    """
    t = np.asarray(t, dtype=float)
    group = np.asarray(group)
    if t.ndim != 1 or group.shape != t.shape:
        raise InputError(f"block_folds: t and group must be 1-D of one length, got {t.shape} and {group.shape}")
    if not (np.isfinite(block_s) and block_s > 0):
        raise InputError(f"block_s: must be > 0 seconds, got {block_s!r}")
    if isinstance(n_folds, bool) or not isinstance(n_folds, (int, np.integer)) or n_folds < MIN_FOLDS:
        raise InputError(f"n_folds: must be an integer ≥ {MIN_FOLDS}, got {n_folds!r}")
    folds = np.empty(t.shape, dtype=int)
    dealt = 0
    for g in dict.fromkeys(group.tolist()):  # groups in order of first appearance
        rows = np.flatnonzero(group == g)
        block = np.floor((t[rows] - t[rows].min()) / block_s).astype(int)
        _, block = np.unique(block, return_inverse=True)  # number the blocks that hold samples
        folds[rows] = (dealt + block) % n_folds
        dealt += int(block.max()) + 1
    return folds


def cross_validated_rmse(
    X: np.ndarray,
    Y: np.ndarray,
    folds: np.ndarray,
    make_model: Callable[[], object],
    *,
    on_fit: Callable[[], None] | None = None,
) -> np.ndarray:
    """Per-axis RMSE over all held-out predictions: each fold predicted by a model fit on the rest.

    ``make_model()`` returns a fresh sklearn-style regressor (``fit(X, y)``, ``predict(X)``) for
    one output axis; ``on_fit`` is called after each fit (a progress bar).
    """
    X, Y, folds = np.asarray(X, dtype=float), np.asarray(Y, dtype=float), np.asarray(folds)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0] or folds.shape != (X.shape[0],):
        raise InputError(f"cross_validated_rmse: X (N, D), Y (N, K) and folds (N,) expected, got {X.shape}, {Y.shape}, {folds.shape}")
    if np.unique(folds).size < MIN_FOLDS:
        raise InputError(f"cross_validated_rmse: the data fill only {np.unique(folds).size} fold; use shorter blocks")
    predicted = np.empty_like(Y)
    for k in np.unique(folds):
        test = folds == k
        for axis in range(Y.shape[1]):
            model = make_model()
            model.fit(X[~test], Y[~test, axis])
            predicted[test, axis] = model.predict(X[test])
            if on_fit is not None:
                on_fit()
    return rmse_per_axis(predicted, Y)


def n_fits(n_folds: int, with_aim: bool) -> int:
    """How many regressors ``assess_learnability`` fits: per learner, one per fold and axis."""
    return n_folds * 2 * (3 if with_aim else 2)


def _boosting() -> object:
    from sklearn.ensemble import HistGradientBoostingRegressor

    return HistGradientBoostingRegressor(max_iter=300, random_state=0)


RIDGE_ALPHA = 1.0


def ridge_regressor() -> object:
    """Standardised ridge regression: the linear learner here and the baseline of ``tandem evaluate``."""
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return make_pipeline(StandardScaler(), Ridge(alpha=RIDGE_ALPHA))


@dataclass(frozen=True)
class Learnability:
    """Block cross-validated RMSE (linear, angular) of three learners on the same samples."""

    n_samples: int
    n_folds: int
    block_s: float
    ceiling: np.ndarray
    linear: np.ndarray
    with_aim: np.ndarray | None
    target_std: np.ndarray

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"n_samples": self.n_samples, "n_folds": self.n_folds, "block_s": self.block_s}
        rows = {"ceiling": self.ceiling, "linear": self.linear, "with_aim": self.with_aim, "target_std": self.target_std}
        for name, value in rows.items():
            for axis, label in enumerate(("linear", "angular")):
                out[f"{name}_{label}"] = None if value is None else float(value[axis])
        return out


def assess_learnability(
    features: np.ndarray,
    commands: np.ndarray,
    folds: np.ndarray,
    *,
    aim: np.ndarray | None = None,
    block_s: float = float("nan"),
    on_fit: Callable[[], None] | None = None,
) -> Learnability:
    """Ceiling, linear and (with ``aim``) with-aim RMSE of the assistant's commands (N, 2).

    ``n_fits(n_folds, aim is not None)`` fits in all; ``on_fit`` is called after each.
    """
    F = np.asarray(features, dtype=float)
    Y = np.asarray(commands, dtype=float)
    if F.ndim != 2 or Y.shape != (F.shape[0], 2):
        raise InputError(f"learnability: features (N, D) and commands (N, 2) expected, got {F.shape} and {Y.shape}")
    if not (np.isfinite(F).all() and np.isfinite(Y).all()):
        raise InputError("learnability: features and commands must be finite (drop rows before the first scan)")
    with_aim = None
    if aim is not None:
        A = np.asarray(aim, dtype=float)
        if A.shape != Y.shape or not np.isfinite(A).all():
            raise InputError(f"learnability: aim must be finite (N, 2) like the commands, got {A.shape}")
        with_aim = cross_validated_rmse(np.hstack([F, A]), Y, folds, _boosting, on_fit=on_fit)
    return Learnability(
        n_samples=int(F.shape[0]),
        n_folds=int(np.unique(folds).size),
        block_s=float(block_s),
        ceiling=cross_validated_rmse(F, Y, folds, _boosting, on_fit=on_fit),
        linear=cross_validated_rmse(F, Y, folds, ridge_regressor, on_fit=on_fit),
        with_aim=with_aim,
        target_std=Y.std(axis=0),
    )
