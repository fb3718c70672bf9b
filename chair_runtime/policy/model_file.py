"""Policy model files: a plain ``.npz`` of arrays, never a pickle (loading a pickle runs code).

Everything needed to rebuild the predictor exactly is stored: the training set, the fitted
hyper-parameters, the input scaling, the output normalisation and the feature / confidence /
smoothing options, plus ``format_version`` and ``checksum`` = sha256 over the canonical bytes
of every other array. ``length_scale`` is one number (isotropic kernel) or one per input (ARD).
``feature_sets`` (comma-separated) was added later: a file without it
was trained on the paper's set. Loading re-factorises Σ_N (no optimisation) and validates every field.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tandem.chair_runtime.files import atomic_write
from tandem.chair_runtime.policy.features import FeatureOptions, InputScaling
from tandem.chair_runtime.policy.gp import GPPolicy
from tandem.chair_runtime.policy.policy import AssistancePolicy, ConfidenceOptions
from tandem.common.errors import InputError

FORMAT_VERSION = 1

_SCALARS = (
    "signal_variance",
    "noise_variance",
    "confidence_t0",
    "confidence_t1",
    "smoothing_time_constant",
)
_STRINGS = ("feature_sampling", "feature_scaling")
REQUIRED_KEYS: tuple[str, ...] = (
    "format_version",
    "X",
    "Y",
    "length_scale",
    *_SCALARS,
    "input_mean",
    "input_scale",
    "y_mean",
    "y_std",
    "feature_n_sectors",
    *_STRINGS,
    "confidence_enabled",
    "checksum",
)


def _canonical_bytes(name: str, arr: np.ndarray) -> bytes:
    """Name, dtype (little-endian), shape and C-order data: equal arrays give equal bytes."""
    dt = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
    a = np.ascontiguousarray(arr, dtype=dt)
    return b"|".join([name.encode(), a.dtype.str.encode(), repr(a.shape).encode(), a.tobytes()])


def checksum(arrays: Mapping[str, np.ndarray]) -> str:
    """sha256 hex digest over every array except ``checksum``, in sorted key order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name != "checksum":
            h.update(_canonical_bytes(name, np.asarray(arrays[name])))
    return h.hexdigest()


def policy_arrays(policy: AssistancePolicy) -> dict[str, np.ndarray]:
    """The file's content for ``policy``, checksum included."""
    gp, opts = policy.gp, policy.feature_options
    arrays: dict[str, np.ndarray] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        # raw features: the GP's inputs are recomputed as (X − input_mean) / input_scale
        "X": policy.training_features,
        "Y": gp.Y_train_,
        "length_scale": np.array(gp.length_scale_),
        "signal_variance": np.array(gp.signal_variance_),
        "noise_variance": np.array(gp.noise_variance_),
        "input_mean": np.asarray(policy.scaling.mean, dtype=float),
        "input_scale": np.asarray(policy.scaling.scale, dtype=float),
        "y_mean": np.asarray(gp.y_mean_, dtype=float),
        "y_std": np.asarray(gp.y_std_, dtype=float),
        "feature_n_sectors": np.array(opts.n_sectors, dtype=np.int64),
        "feature_sampling": np.array(opts.sampling),
        "feature_scaling": np.array(opts.scaling),
        "feature_sets": np.array(opts.label),
        "confidence_enabled": np.array(policy.confidence.enabled),
        "confidence_t0": np.array(float(policy.confidence.t0)),
        "confidence_t1": np.array(float(policy.confidence.t1)),
        "smoothing_time_constant": np.array(policy.smoother.time_constant),
    }
    arrays["checksum"] = np.array(checksum(arrays))
    return arrays


def write_arrays(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> None:
    """Atomic ``np.savez``: write a temp file beside ``path``, fsync, then ``os.replace``.

    A failure at any point leaves an existing file at ``path`` untouched. The name is used as
    given (np.savez would append ``.npz`` to a bare path; a file object keeps it exact).
    """
    atomic_write(path, lambda stream: np.savez(stream, **arrays))


def save_model(path: str | os.PathLike[str], policy: AssistancePolicy) -> None:
    """Write ``policy`` to ``path`` (an ``.npz``), atomically."""
    write_arrays(path, policy_arrays(policy))


_READ_ERRORS = (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)


def _read(path: Path) -> dict[str, np.ndarray]:
    try:
        loaded = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(f"{path}: no such model file") from None
    except _READ_ERRORS as exc:
        raise InputError(f"{path}: not a model file (.npz zip archive): {exc}") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise InputError(f"{path}: not a model file (.npz zip archive): it holds a single array")
    arrays = {}
    with loaded as npz:
        for name in npz.files:
            try:
                arrays[name] = npz[name]
            except ValueError as exc:  # object arrays refuse to load without pickle
                raise InputError(f"{path}: field {name!r} cannot be read without pickle ({exc})") from None
            except _READ_ERRORS as exc:
                raise InputError(f"{path}: not a model file (.npz zip archive): field {name!r}: {exc}") from None
    return arrays


# accepted numpy dtype kinds per expected kind: a float field may be stored as integers
_KINDS = {"f": "fiu", "i": "iu", "b": "b", "U": "U"}


def _field(path: Path, arrays: Mapping[str, np.ndarray], name: str, *, shape: tuple | None, kind: str) -> np.ndarray:
    """One field, checked for dtype kind ('f' float, 'i' integer, 'b' bool, 'U' string) and shape."""
    a = arrays[name]
    if a.dtype.kind not in _KINDS[kind]:
        raise InputError(f"{path}: field {name!r} has dtype {a.dtype}, expected kind {kind!r}")
    if shape is not None and a.shape != shape:
        raise InputError(f"{path}: field {name!r} has shape {a.shape}, expected {shape}")
    if kind == "f" and not np.isfinite(a).all():
        raise InputError(f"{path}: field {name!r} has non-finite values")
    return a


MAX_CONDITION = 1e10  # bound on cond(K + σ_n² I): past it float64 leaves ~6 digits to the LML and the predictions


def _check_meaning(path: Path, n: int, Y: np.ndarray, s: Mapping[str, float], y_mean: np.ndarray,
                   y_std: np.ndarray) -> None:
    """What the checksum cannot say: that the model is one this code could have fitted.

    Targets are joystick positions, so they lie in [−1, 1] (their mean too, their spread at most
    1); the hyper-parameters lie in the ranges the fit searches; and the kernel matrix is well
    conditioned: cond(σ_f² K + σ_n² I) ≤ 1 + N σ_f² / σ_n² stays under MAX_CONDITION."""
    peak = float(np.abs(Y).max())
    if peak > 1.0 + 1e-9:
        raise InputError(f"{path}: field 'Y' must hold joystick positions in [-1, 1], its largest |value| is {peak:.6g}")
    if np.abs(y_mean).max() > 1.0 + 1e-9:
        raise InputError(f"{path}: field 'y_mean' must lie in [-1, 1] (the mean of joystick positions), got {y_mean}")
    if y_std.max() > 1.0 + 1e-9:
        raise InputError(f"{path}: field 'y_std' must be at most 1 (the spread of joystick positions), got {y_std}")
    for name, (lo, hi) in GPPolicy().bounds.items():
        value = np.asarray(s[name])
        if not (lo * (1 - 1e-9) <= value).all() or not (value <= hi * (1 + 1e-9)).all():
            raise InputError(f"{path}: field {name!r} is {value}, outside the fitted range [{lo:g}, {hi:g}]")
    condition = 1.0 + n * s["signal_variance"] / s["noise_variance"]
    if condition > MAX_CONDITION:
        raise InputError(f"{path}: the kernel matrix is ill-conditioned (bound {condition:.3g} > {MAX_CONDITION:g}): "
                         "signal_variance / noise_variance is too large for its N")


def load_model(path: str | os.PathLike[str]) -> AssistancePolicy:
    """Read and validate a model file; every problem is an InputError naming the file and field."""
    path = Path(path)
    arrays = _read(path)
    if "format_version" not in arrays:
        raise InputError(f"{path}: missing field 'format_version'")
    version = _field(path, arrays, "format_version", shape=(), kind="i")
    if int(version) != FORMAT_VERSION:
        raise InputError(f"{path}: field 'format_version' is {int(version)}, this build reads {FORMAT_VERSION}")
    for name in REQUIRED_KEYS:
        if name not in arrays:
            raise InputError(f"{path}: missing field {name!r}")
    stored = _field(path, arrays, "checksum", shape=(), kind="U")
    if str(stored) != checksum(arrays):
        raise InputError(f"{path}: field 'checksum' does not match the content (file corrupted or edited)")

    n_sectors = int(_field(path, arrays, "feature_n_sectors", shape=(), kind="i"))
    sampling, scaling = (str(_field(path, arrays, k, shape=(), kind="U")) for k in _STRINGS)
    sets = str(_field(path, arrays, "feature_sets", shape=(), kind="U")) if "feature_sets" in arrays else "paper"
    try:
        options = FeatureOptions(n_sectors=n_sectors, sampling=sampling, scaling=scaling, sets=tuple(sets.split(",")))
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    d = options.n_features
    X = _field(path, arrays, "X", shape=None, kind="f")
    if X.ndim != 2 or X.shape[1] != d or X.shape[0] < 2:
        raise InputError(f"{path}: field 'X' has shape {X.shape}, expected (N >= 2, {d})")
    n = X.shape[0]
    Y = _field(path, arrays, "Y", shape=(n, 2), kind="f")
    s: dict[str, float | np.ndarray] = {k: float(_field(path, arrays, k, shape=(), kind="f")) for k in _SCALARS}
    ell = _field(path, arrays, "length_scale", shape=None, kind="f").astype(float)
    if ell.shape not in ((), (d,)):
        raise InputError(f"{path}: field 'length_scale' has shape {ell.shape}, expected () or ({d},) (one per input: ARD)")
    s["length_scale"] = ell if ell.ndim else float(ell)
    input_mean = _field(path, arrays, "input_mean", shape=(d,), kind="f").astype(float)
    input_scale = _field(path, arrays, "input_scale", shape=(d,), kind="f").astype(float)
    y_mean = _field(path, arrays, "y_mean", shape=(2,), kind="f").astype(float)
    y_std = _field(path, arrays, "y_std", shape=(2,), kind="f").astype(float)
    positive = {k: s[k] for k in ("length_scale", "signal_variance", "noise_variance")}
    for k, v in {**positive, "input_scale": input_scale, "y_std": y_std}.items():
        if np.any(np.asarray(v) <= 0):
            raise InputError(f"{path}: field {k!r} must be positive")
    if s["smoothing_time_constant"] < 0:
        raise InputError(f"{path}: field 'smoothing_time_constant' must be >= 0")
    _check_meaning(path, n, Y, s, y_mean, y_std)
    enabled = bool(_field(path, arrays, "confidence_enabled", shape=(), kind="b"))
    try:
        confidence = ConfidenceOptions(enabled=enabled, t0=s["confidence_t0"], t1=s["confidence_t1"])
        in_scaling = InputScaling(input_mean, input_scale)
        gp = GPPolicy.from_state(
            in_scaling.apply(X),
            Y,
            length_scale=s["length_scale"],
            signal_variance=s["signal_variance"],
            noise_variance=s["noise_variance"],
            y_mean=y_mean,
            y_std=y_std,
        )
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    except (ArithmeticError, np.linalg.LinAlgError, ValueError) as exc:  # e.g. a kernel that cannot be factorised
        raise InputError(f"{path}: the stored GP cannot be rebuilt ({type(exc).__name__}: {exc})") from None
    return AssistancePolicy(
        gp,
        feature_options=options,
        scaling=in_scaling,
        confidence=confidence,
        smoothing_time_constant=s["smoothing_time_constant"],
        training_features=X.astype(float),
    )
