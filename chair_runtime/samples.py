"""Checked sample arrays of a recorded session, lap windows, the per-axis RMSE, and the runs of
samples in which a supervising assistant had taken over.

They sit here, below the offline metrics, because the policy's training and learnability
helpers in this layer need the same checks and the same score.
"""

from __future__ import annotations

import numpy as np

from tandem.chair_runtime.modes import Hip2Source
from tandem.common.errors import InputError


def sample_times(t: np.ndarray, name: str) -> np.ndarray:
    """``t`` as floats, refused unless 1-D, finite and strictly increasing; ``name`` goes in the error."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise InputError(f"{name}: sample times must be 1-D, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise InputError(f"{name}: sample times must be finite")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise InputError(f"{name}: sample times must be strictly increasing")
    return t


def sample_series(x: np.ndarray, n: int, name: str, *, width: int | None = 2) -> np.ndarray:
    """``x`` as floats, refused unless it has ``n`` rows of ``width`` (or is (n,) for None) and is finite."""
    x = np.asarray(x, dtype=float)
    shape = (n,) if width is None else (n, width)
    if x.shape != shape:
        raise InputError(f"{name}: expected shape {shape}, got {x.shape}")
    if not np.isfinite(x).all():
        raise InputError(f"{name}: values must be finite")
    return x


def window_mask(t: np.ndarray, window: tuple[float, float] | None) -> np.ndarray:
    """Samples with start ≤ t ≤ end (all of them when ``window`` is None)."""
    if window is None:
        return np.ones(np.shape(t), dtype=bool)
    start, end = window
    return (t >= start) & (t <= end)


def rmse_per_axis(predicted: np.ndarray, actual: np.ndarray) -> np.ndarray:
    """√mean((ŷ − y)²) per column: (2,) for (linear, angular)."""
    return np.sqrt(np.mean((np.asarray(predicted) - np.asarray(actual)) ** 2, axis=0))


def sample_labels(x: np.ndarray, n: int, name: str) -> np.ndarray:
    """``n`` per-sample labels (strings) as a 1-D str array, or a one-line error naming ``name``."""
    a = np.asarray(x)
    if a.shape != (n,) or a.dtype.kind not in "US":
        raise InputError(f"{name}: expected {n} labels, got an array of shape {a.shape} ({a.dtype})")
    return a.astype(str)


def taken_over(hip2_source: np.ndarray) -> np.ndarray:
    """Per sample: a supervising assistant had taken HIP₂ from the learned policy (an intervention)."""
    return np.asarray(hip2_source) == Hip2Source.TAKEN_OVER.value


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs of True in ``mask`` as (first, last) indices, inclusive, in order."""
    m = np.asarray(mask, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[False], m, [False]]).astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]
