"""The policy's input: the paper's 20-D context-invariant feature, and named additions.

Feature sets (``FeatureOptions.sets``; ``tandem train --features NAME[,NAME…]``), in this order
in the input vector whatever order they are named in:

    paper          16 laser ranges, one per 22.5° over the full circle, v, ω, joystick linear,
                   joystick angular (paper section 4, SPEC §2.4): always first, the default alone
    nip            the negotiated point's position and velocity (eq. 1's NIP, 4 values): the
                   state the assistant's resting hand rides on
    scan-sectors   the minimum range in each of 16 sectors of the full combined scan (a thin
                   obstacle between two sampled beams is not missed) and the time to collision
                   along the current (v, ω) arc (``safety_layer.free_progress``, capped)
    history        the user's command 0.1, 0.25 and 0.5 s ago (6 values): the assistant reacts
                   to what she saw a moment ago
    pose           the chair's pose on the map (x, y, cos yaw, sin yaw): the localiser's estimate
                   on a real chair. It ties a model to the places it was shown — a figure-8 lap
                   says nothing of where the rectangle's corners are

Ranges are REP-117 cleaned with :func:`chair_runtime.scan.clean_ranges` before sampling, so the
same scan gives the same features at fit time and at run time. Direction k is at angle
``k · 2π / n_sectors`` in the scan frame (0 = straight ahead, counter-clockwise positive). A
direction the scan does not cover (e.g. behind a 270° laser) reads ``range_max`` — "no return",
the REP-117 meaning of +inf.

One code path at fit and run time: every block is a function of :class:`InputSeries`, the
columns of what the runtime offered the policy at successive control ticks. Replaying a log
builds the series of the whole session (:mod:`chair_runtime.policy.replay`); the live policy's
:class:`FeatureStream` keeps the last ticks' series and evaluates the same functions on it. An
input a block needs and the runtime does not offer reads NaN, which the policy answers with zero
assistance; a runtime refuses at load a model whose sets it cannot feed (:func:`require_sets`).

Features are returned raw (metres, m/s, rad/s, joystick units, seconds); :class:`InputScaling`
is fitted on the training set and applied by the policy, so the stored model carries its own
scaling.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from tandem.chair_runtime.footprint import ChairParams
from tandem.chair_runtime.safety_layer import free_progress
from tandem.chair_runtime.scan import LaserScan, clean_ranges
from tandem.common.errors import InputError

SAMPLINGS: tuple[str, ...] = ("point", "sector_min")
SCALINGS: tuple[str, ...] = ("none", "standardise")
N_EXTRA: int = 4  # v, ω, user linear, user angular
FEATURE_SETS: tuple[str, ...] = ("paper", "nip", "scan-sectors", "history", "pose")
SECTORS_OF_SCAN = 16  # the scan-sectors block's sectors of the full scan
TTC_CAP_S = 5.0  # time to collision: "nothing ahead within 5 s" reads 5 s
TTC_STEP_M = 0.05  # the arc is checked this far apart
HISTORY_LAGS: tuple[int, ...] = (2, 5, 10)  # control ticks (20 Hz): 0.1, 0.25, 0.5 s ago
SET_WIDTHS: dict[str, int] = {"nip": 4, "scan-sectors": SECTORS_OF_SCAN + 1, "history": 2 * len(HISTORY_LAGS),
                              "pose": 4}


def parse_sets(text: str) -> tuple[str, ...]:
    """``"paper,nip"`` → the canonical tuple (``FEATURE_SETS`` order, paper first, no repeats)."""
    names = [n.strip() for n in str(text).split(",") if n.strip()]
    unknown = [n for n in names if n not in FEATURE_SETS]
    if unknown or not names:
        raise InputError(f"--features: unknown feature set {', '.join(map(repr, unknown)) or repr(text)}; "
                         f"choose from {', '.join(FEATURE_SETS)} (comma-separated)")
    return canonical_sets(names)


def canonical_sets(names: Collection[str]) -> tuple[str, ...]:
    """Feature sets in the input vector's order; ``paper`` is always part of the input."""
    return tuple(n for n in FEATURE_SETS if n in set(names) | {"paper"})


@dataclass(frozen=True)
class FeatureOptions:
    """Which inputs the policy sees and how a scan becomes range features.

    ``sets``: the feature sets (module docstring), ``("paper",)`` by default.
    ``sampling``: "point" takes the beam nearest each direction (the paper's sub-sampling);
    "sector_min" takes the minimum over the sector centred on it (never misses a thin obstacle).
    ``scaling``: "standardise" (default) maps each feature to zero mean,
    unit variance over the training set, so one isotropic length-scale weighs ranges and commands
    alike (measured: median angular RMSE 0.29 → 0.17 over 8 subjects); "none" keeps raw units (the paper).
    """

    n_sectors: int = 16
    sampling: str = "point"
    scaling: str = "standardise"
    sets: tuple[str, ...] = ("paper",)

    def __post_init__(self) -> None:
        if not isinstance(self.n_sectors, (int, np.integer)) or self.n_sectors < 1:
            raise InputError(f"feature option n_sectors must be a positive integer, got {self.n_sectors!r}")
        if self.sampling not in SAMPLINGS:
            raise InputError(f"feature option sampling must be one of {SAMPLINGS}, got {self.sampling!r}")
        if self.scaling not in SCALINGS:
            raise InputError(f"feature option scaling must be one of {SCALINGS}, got {self.scaling!r}")
        if tuple(self.sets) != canonical_sets(self.sets):  # unknown names are dropped by canonical_sets
            raise InputError(f"feature option sets must be feature sets in the order {FEATURE_SETS} with "
                             f"'paper' first, got {self.sets!r}")

    @property
    def n_features(self) -> int:
        return int(self.n_sectors) + N_EXTRA + sum(SET_WIDTHS[s] for s in self.sets[1:])

    @property
    def extra_sets(self) -> tuple[str, ...]:
        """The sets beyond the paper's."""
        return self.sets[1:]

    @property
    def label(self) -> str:
        return ",".join(self.sets)


@dataclass(frozen=True)
class PolicyInputs:
    """What the runtime offers the policy at one control tick.

    ``nip``: the NIP's (position, velocity), (2, 2); ``pose``: the chair's (x, y, yaw) on the map
    (None: the runtime has none, e.g. a real chair without a localiser)."""

    scan: LaserScan | None
    velocity: np.ndarray
    user_command: np.ndarray
    nip: np.ndarray | None = None
    pose: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class InputSeries:
    """The policy's inputs at M successive control ticks, as columns.

    ``scans`` holds each distinct scan once and ``scan_index`` (M,) which one was the newest at
    each tick (−1: none yet). Missing values (no NIP, no pose) are NaN rows."""

    scans: Sequence[LaserScan]
    scan_index: np.ndarray
    velocity: np.ndarray  # (M, 2)
    user_command: np.ndarray  # (M, 2)
    nip: np.ndarray  # (M, 4): position, velocity
    pose: np.ndarray  # (M, 3)

    @property
    def n(self) -> int:
        return int(self.scan_index.shape[0])

    @classmethod
    def of(cls, inputs: Sequence[PolicyInputs]) -> InputSeries:
        """The series of successive ticks' inputs (the live window)."""
        scans: list[LaserScan] = []
        index = np.full(len(inputs), -1, dtype=np.intp)
        for i, x in enumerate(inputs):
            if x.scan is not None:
                if not scans or scans[-1] is not x.scan:
                    scans.append(x.scan)
                index[i] = len(scans) - 1
        nan = np.full(4, np.nan)
        return cls(
            scans=scans,
            scan_index=index,
            velocity=np.array([np.asarray(x.velocity, dtype=float) for x in inputs]).reshape(-1, 2),
            user_command=np.array([np.asarray(x.user_command, dtype=float) for x in inputs]).reshape(-1, 2),
            nip=np.array([nan if x.nip is None else np.asarray(x.nip, dtype=float).ravel() for x in inputs]).reshape(-1, 4),
            pose=np.array([nan[:3] if x.pose is None else np.asarray(x.pose, dtype=float) for x in inputs]).reshape(-1, 3),
        )


@lru_cache(maxsize=32)
def _sampling_plan(
    n_beams: int, angle_min: float, angle_increment: float, n_sectors: int, sampling: str
) -> tuple[np.ndarray, np.ndarray]:
    """Which beams feed which direction, for one scan geometry (cached: geometry rarely changes).

    Returns ``(beam, direction)`` index pairs; a direction with no pair reads range_max.
    "point": one pair per covered direction (the nearest beam). "sector_min": every beam paired
    with the sector whose centre is nearest to it, sorted by sector for ``np.minimum.reduceat``.
    """
    step = 2.0 * np.pi / n_sectors
    angles = angle_min + np.arange(n_beams) * angle_increment
    centres = np.arange(n_sectors) * step
    if sampling == "point":
        # wrapped angular distance, (n_sectors, n_beams)
        gap = np.abs(np.angle(np.exp(1j * (angles[None, :] - centres[:, None]))))
        beam = np.argmin(gap, axis=1)
        covered = gap[np.arange(n_sectors), beam] <= 0.5 * abs(angle_increment) + 1e-9
        direction = np.flatnonzero(covered)
        beam = beam[covered]
    else:
        sector = np.round(np.mod(angles, 2.0 * np.pi) / step).astype(np.intp) % n_sectors
        beam = np.argsort(sector, kind="stable")
        direction = sector[beam]
    beam.setflags(write=False)
    direction.setflags(write=False)
    return beam, direction


def _range_features(
    ranges: np.ndarray,
    *,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    n_sectors: int,
    sampling: str,
) -> np.ndarray:
    """(M, n_beams) raw ranges of scans sharing one geometry → (M, n_sectors) features."""
    cleaned = clean_ranges(ranges, range_min, range_max)
    beam, direction = _sampling_plan(cleaned.shape[-1], float(angle_min), float(angle_increment), int(n_sectors), sampling)
    out = np.full((cleaned.shape[0], n_sectors), float(range_max))
    if sampling == "point":
        out[:, direction] = cleaned[:, beam]
    else:
        sectors, first = np.unique(direction, return_index=True)
        out[:, sectors] = np.minimum.reduceat(cleaned[:, beam], first, axis=1)
    return out


def scan_ranges(scans: Sequence[LaserScan], *, n_sectors: int, sampling: str) -> np.ndarray:
    """(len(scans), n_sectors) range features, vectorised per scan geometry."""
    out = np.empty((len(scans), n_sectors))
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(scans):
        key = (s.n_beams, float(s.angle_min), float(s.angle_increment), float(s.range_min), float(s.range_max))
        groups.setdefault(key, []).append(i)
    for (_, angle_min, angle_increment, range_min, range_max), rows in groups.items():
        ranges = np.stack([np.asarray(scans[i].ranges, dtype=float) for i in rows])
        out[rows] = _range_features(ranges, angle_min=angle_min, angle_increment=angle_increment, range_min=range_min,
                                    range_max=range_max, n_sectors=n_sectors, sampling=sampling)
    return out


def _held(per_scan: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per-tick rows of a per-scan table: the newest scan's row, NaN before the first scan."""
    out = np.full((index.shape[0], per_scan.shape[1]), np.nan)
    have = index >= 0
    out[have] = per_scan[index[have]]
    return out


def _paper(series: InputSeries, options: FeatureOptions) -> np.ndarray:
    ranges = scan_ranges(series.scans, n_sectors=options.n_sectors, sampling=options.sampling)
    return np.hstack([_held(ranges, series.scan_index), series.velocity, series.user_command])


def time_to_collision(scan: LaserScan | np.ndarray, velocity: np.ndarray, chair: ChairParams) -> float:
    """Seconds until the footprint meets a return of ``scan`` (or its points) at the constant
    (v, ω), ≤ TTC_CAP_S."""
    v, w = float(velocity[0]), float(velocity[1])
    if not (np.isfinite(v) and np.isfinite(w)):
        return float("nan")
    points = scan.points() if isinstance(scan, LaserScan) else scan
    free = free_progress(v, w, points, chair=chair, margin_m=0.0, step_m=TTC_STEP_M, horizon_s=TTC_CAP_S)
    return min(free, TTC_CAP_S)


def _scan_sectors(series: InputSeries, options: FeatureOptions) -> np.ndarray:
    sectors = _held(scan_ranges(series.scans, n_sectors=SECTORS_OF_SCAN, sampling="sector_min"), series.scan_index)
    ttc = np.full((series.n, 1), np.nan)
    chair = ChairParams()
    points: dict[int, np.ndarray] = {}  # a scan is held over several ticks: its points once
    for i in np.flatnonzero(series.scan_index >= 0):
        k = int(series.scan_index[i])
        if k not in points:
            points[k] = series.scans[k].points()
        ttc[i, 0] = time_to_collision(points[k], series.velocity[i], chair)
    return np.hstack([sectors, ttc])


def lagged(values: np.ndarray, lags: Sequence[int]) -> np.ndarray:
    """(M, k) values → (M, k · len(lags)): each row's values ``lag`` rows earlier (NaN before)."""
    m, k = values.shape
    out = np.full((m, k * len(lags)), np.nan)
    for j, lag in enumerate(lags):
        if lag < m:
            out[lag:, j * k:(j + 1) * k] = values[: m - lag]
    return out


def _history(series: InputSeries, options: FeatureOptions) -> np.ndarray:
    return lagged(series.user_command, HISTORY_LAGS)


def _pose(series: InputSeries, options: FeatureOptions) -> np.ndarray:
    p = series.pose
    return np.column_stack([p[:, 0], p[:, 1], np.cos(p[:, 2]), np.sin(p[:, 2])])


def _nip(series: InputSeries, options: FeatureOptions) -> np.ndarray:
    return series.nip


BLOCKS: dict[str, Callable[[InputSeries, FeatureOptions], np.ndarray]] = {
    "paper": _paper, "nip": _nip, "scan-sectors": _scan_sectors, "history": _history, "pose": _pose,
}
LOOKBACK: dict[str, int] = {"history": max(HISTORY_LAGS) + 1}  # ticks a block reads (others: the tick itself)


def features_of(series: InputSeries, options: FeatureOptions) -> np.ndarray:
    """(M, n_features): every selected block of the series, in order."""
    return np.hstack([BLOCKS[name](series, options) for name in options.sets])


def require_sets(options: FeatureOptions, offered: Collection[str], *, where: str) -> None:
    """Refuse a model whose feature sets the runtime cannot feed (one line naming what is missing)."""
    missing = [s for s in options.sets if s not in offered]
    if missing:
        raise InputError(f"{where}: the model needs feature set(s) {', '.join(missing)}, which this runtime "
                         f"does not provide (it provides {', '.join(s for s in FEATURE_SETS if s in offered)})")


class FeatureStream:
    """The live side of :func:`features_of`: push one tick's inputs, get that tick's feature row.

    Keeps the last ticks the sets look back over (``LOOKBACK``) and gives each block function only
    the ticks it reads — the window to ``history``, the newest tick to the rest (their rows do not
    depend on earlier ticks, and a time to collision per tick of the window would be wasted) — so a
    live row equals the replayed row of the same tick."""

    def __init__(self, options: FeatureOptions) -> None:
        self.options = options
        self._window: deque[PolicyInputs] = deque(maxlen=max(LOOKBACK.get(s, 1) for s in options.sets))

    def reset(self) -> None:
        self._window.clear()

    def append(self, inputs: PolicyInputs) -> None:
        """A tick whose row nobody asks for (it still counts for the history)."""
        self._window.append(inputs)

    def push(self, inputs: PolicyInputs) -> np.ndarray:
        """A tick's inputs in, its feature row out."""
        self._window.append(inputs)
        window = list(self._window)
        now = InputSeries.of(window[-1:])
        whole = InputSeries.of(window) if len(window) > 1 else now
        return np.concatenate([BLOCKS[name](whole if LOOKBACK.get(name, 1) > 1 else now, self.options)[-1]
                               for name in self.options.sets])


def _as_pairs(value: np.ndarray | Sequence[float], n: int, field: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n, 2):
        raise InputError(f"{field} must have shape ({n}, 2), got {arr.shape}")
    return arr


def extract_features(
    scan: LaserScan,
    velocity: np.ndarray | Sequence[float],
    user_command: np.ndarray | Sequence[float],
    options: FeatureOptions = FeatureOptions(),
) -> np.ndarray:
    """One sample of the paper's set: (n_sectors + 4,) = [ranges, v, ω, user linear, user angular].

    Non-finite velocity or command values pass through unchanged: the policy checks
    ``np.isfinite`` and falls back to zero assistance rather than guessing here.
    """
    return extract_features_batch([scan], [velocity], [user_command], options)[0]


def extract_features_batch(
    scans: Sequence[LaserScan],
    velocities: np.ndarray | Sequence[Sequence[float]],
    user_commands: np.ndarray | Sequence[Sequence[float]],
    options: FeatureOptions = FeatureOptions(),
) -> np.ndarray:
    """Many samples of the paper's set (e.g. a demonstration lap): (M, n_sectors + 4)."""
    m = len(scans)
    vel = _as_pairs(velocities, m, "velocities")
    cmd = _as_pairs(user_commands, m, "user_commands")
    if options.extra_sets:
        raise InputError(f"extract_features: sets {options.extra_sets} need the runtime's state; use features_of")
    nan = np.full((m, 4), np.nan)
    series = InputSeries(scans=list(scans), scan_index=np.arange(m), velocity=vel, user_command=cmd, nip=nan,
                         pose=nan[:, :3])
    return features_of(series, options)


@dataclass(frozen=True)
class InputScaling:
    """Affine input map x ↦ (x − mean) / scale, fitted once on the training features."""

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def identity(cls, n_features: int) -> InputScaling:
        return cls(np.zeros(n_features), np.ones(n_features))

    @classmethod
    def fit(cls, X: np.ndarray, mode: str) -> InputScaling:
        """"none" → identity; "standardise" → column mean / std (a constant column keeps scale 1)."""
        X = np.asarray(X, dtype=float)
        if mode == "none":
            return cls.identity(X.shape[1])
        if mode != "standardise":
            raise InputError(f"feature option scaling must be one of {SCALINGS}, got {mode!r}")
        std = X.std(axis=0)
        return cls(X.mean(axis=0), np.where(std > 1e-12 * np.maximum(1.0, np.abs(X).max(axis=0)), std, 1.0))

    def apply(self, X: np.ndarray) -> np.ndarray:
        return (np.asarray(X, dtype=float) - self.mean) / self.scale
