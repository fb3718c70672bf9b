"""A recorded session replayed through the policy's feature extraction.

Training, evaluation, the metrics' model RMSE and the review all need "what the live policy
saw at each haptics sample"; it lives beside the features so that all of them agree.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from tandem.chair_runtime.policy.features import FeatureOptions, InputSeries, features_of
from tandem.chair_runtime.recording import TOPIC_AMCL_POSE
from tandem.chair_runtime.samples import sample_series, sample_times
from tandem.common.errors import InputError

if TYPE_CHECKING:
    from tandem.chair_runtime.recording import SessionLog

def _held_index(stamps: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the newest stamp at or before each t (−1 before the first); the same instant counts
    as held: clocks summed in floats differ by ulps."""
    return np.searchsorted(stamps, t + 1e-6, side="right") - 1


def _map_pose(log: SessionLog, t: np.ndarray, chair_t: np.ndarray) -> np.ndarray:
    """The pose the chair believed at each sample: the localiser's newest estimate when the session
    localised, else the logged pose (ground truth in simulation) interpolated, yaw unwrapped."""
    if TOPIC_AMCL_POSE in log.poses:
        stamps, poses = log.poses[TOPIC_AMCL_POSE]
        idx = _held_index(np.asarray(stamps, dtype=float), t)
        out = np.full((t.size, 3), np.nan)
        out[idx >= 0] = np.asarray(poses, dtype=float)[idx[idx >= 0], :3]
        return out
    pose = sample_series(log.chair["pose"], chair_t.size, f"{log.path}: chair.pose", width=3)
    yaw = np.unwrap(pose[:, 2])
    return np.column_stack([np.interp(t, chair_t, pose[:, 0]), np.interp(t, chair_t, pose[:, 1]),
                            np.interp(t, chair_t, yaw)])


def replay_inputs(log: SessionLog, options: FeatureOptions) -> InputSeries:
    """What the runtime offered the live policy at every haptics sample (one per control tick).

    The newest scan at or before the sample (held between scans), the chair velocity interpolated
    to the sample time, the user's HIP1, and — for the sets that need them — the NIP of the
    sample and the chair's map pose. Rows before the first scan hold no scan.
    """
    h = log.haptics
    if not h:
        raise InputError(f"{log.path}: no haptics samples")
    needed = ["t", "hip1"] + (["nip", "nip_vel"] if "nip" in options.sets else [])
    missing = [k for k in needed if k not in h]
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
    scan_index = _held_index(np.array([s.stamp for s in scans]), t)
    chair_t = sample_times(log.chair["t"], f"{log.path}: chair.t")
    vel = sample_series(log.chair["velocity"], chair_t.size, f"{log.path}: chair.velocity")
    velocity = np.column_stack([np.interp(t, chair_t, vel[:, k]) for k in range(2)])
    nip = np.full((t.size, 4), np.nan)
    if "nip" in options.sets:
        nip = np.hstack([sample_series(h["nip"], t.size, f"{log.path}: haptics.nip"),
                         sample_series(h["nip_vel"], t.size, f"{log.path}: haptics.nip_vel")])
    pose = _map_pose(log, t, chair_t) if "pose" in options.sets else np.full((t.size, 3), np.nan)
    return InputSeries(scans=scans, scan_index=scan_index, velocity=velocity, user_command=hip1, nip=nip, pose=pose)


def replay_features(log: SessionLog, options: FeatureOptions) -> np.ndarray:
    """The policy input at every haptics sample (n, n_features), as the live policy saw it.

    Rows before the first scan are NaN, and the policy answers those with zero assistance, as it
    does live.
    """
    return features_of(replay_inputs(log, options), options)
