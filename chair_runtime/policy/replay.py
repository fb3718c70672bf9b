"""A recorded session replayed through the policy's feature extraction.

Training, evaluation, the metrics' model RMSE and the review all need "what the live policy
saw at each haptics sample"; it lives beside the features so that all of them agree.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from tandem.chair_runtime.policy.features import FeatureOptions, extract_features_batch
from tandem.chair_runtime.samples import sample_series, sample_times
from tandem.common.errors import InputError

if TYPE_CHECKING:
    from tandem.chair_runtime.recording import SessionLog


def replay_features(log: SessionLog, options: FeatureOptions) -> np.ndarray:
    """The policy input at every haptics sample (n, n_sectors + 4), as the live policy saw it.

    It uses the newest scan at or before the sample (held between scans), the chair velocity
    interpolated to the sample time, and the user's HIP1. Rows before the first scan are NaN,
    and the policy answers those with zero assistance, as it does live.
    """
    h = log.haptics
    if not h:
        raise InputError(f"{log.path}: no haptics samples")
    missing = [k for k in ("t", "hip1") if k not in h]
    if missing:
        raise InputError(f"{log.path}: haptics lack {', '.join(missing)}")
    t = sample_times(h["t"], f"{log.path}: haptics.t")
    if t.size == 0:
        raise InputError(f"{log.path}: no haptics samples")
    hip1 = sample_series(h["hip1"], t.size, f"{log.path}: haptics.hip1")
    if not log.scans:
        raise InputError(f"{log.path}: no scans logged; a model replay needs them")
    if "velocity" not in log.chair or len(log.chair["t"]) == 0:
        raise InputError(f"{log.path}: no chair velocity logged; a model replay needs it")
    scans = sorted(log.scans, key=lambda s: s.stamp)
    scan_t = np.array([s.stamp for s in scans])
    m = len(scans)
    ranges = extract_features_batch(scans, np.zeros((m, 2)), np.zeros((m, 2)), options)[:, : options.n_sectors]
    # the scan of the same instant counts as held: clocks summed in floats differ by ulps
    idx = np.searchsorted(scan_t, t + 1e-6, side="right") - 1
    held = np.where((idx >= 0)[:, None], ranges[np.maximum(idx, 0)], np.nan)
    chair_t = sample_times(log.chair["t"], f"{log.path}: chair.t")
    vel = sample_series(log.chair["velocity"], chair_t.size, f"{log.path}: chair.velocity")
    velocity = np.column_stack([np.interp(t, chair_t, vel[:, k]) for k in range(2)])
    return np.hstack([held, velocity, hip1])
