"""The paper's per-lap metrics (sections 6–7, SPEC §2.5): arrays in, numbers out.

Every metric of a lap uses the samples whose time lies in the lap window ``[start_t, t]``
(both ends included). The jerk is cut differently on purpose: the low-pass and the finite
differences run over the whole session first and the lap window is cut afterwards, so a lap
boundary gets no filter or stencil edge effects.

- Jerk cost (eq. 9–10): ``J = (1/T) ∫ ‖d³x/dt³‖² dt`` of the user's (HIP1 → JU) and the
  assistant's (HIP2 → JA) joystick position. First x is low-passed by a 4th-order Butterworth
  at 5 Hz run forwards and backwards (``scipy.signal.sosfiltfilt`` on second-order sections: zero
  phase, magnitude |H|²). Then the third derivative is taken with the central 5-point stencil
  ``x'''ᵢ ≈ (xᵢ₊₂ − 2xᵢ₊₁ + 2xᵢ₋₁ − xᵢ₋₂) / (2h³)`` (error O(h²); for a sine of phase step
  θ = ωh it scales the amplitude by ``4 sin θ sin²(θ/2) / θ³``). Last, the integral is the
  trapezoid rule over the jerk samples in the window, and T is their time span.
- ``FU``, ``FA``: mean ‖F_H1N‖, ‖F_H2N‖ (SPEC §2.3). ``FU_device``: mean ‖F_d1‖, the force the
  user's device renders — what the user's hand holds against, and all a Falcon can log as the
  force at HIP1 (the paper's F_HIP1 in eq. 11 may be either). Under H it is ‖F_H1N‖ up to the 9 N
  clamp; under NH it is eq. 8's ‖K x_HIP1 + D ẋ_HIP1‖, which differs from ‖F_H1N‖ whenever the
  NIP is away from the origin. (The assistant always feels −F_H2N, so FA needs no such twin.)
  ``assist_magnitude``: mean ‖HIP2‖. ``proximity_m``: mean
  ``clearance_m``. These are sample means, which equal time means because logging is uniform
  at 20 Hz.
- ``rmse_linear``, ``rmse_angular``: √mean((ŷ − HIP2)²) per axis, where ŷ is a model's
  prediction for each haptics sample.

The filter and the stencil need a fixed step. If the samples are not uniform to 0.1 %, they are
first linearly interpolated onto the uniform grid with the same count and span. fs = 1/h.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from tandem.chair_runtime.samples import rmse_per_axis, sample_labels, sample_series, sample_times, taken_over, window_mask
from tandem.common.errors import InputError

if TYPE_CHECKING:
    from tandem.chair_runtime.recording import SessionLog

JERK_CUTOFF_HZ = 5.0
JERK_FILTER_ORDER = 4
UNIFORM_RTOL = 1e-3  # relative step deviation still treated as uniform sampling

METRIC_KEYS: tuple[str, ...] = (
    "lap_time_s",
    "proximity_m",
    "JU",
    "JA",
    "FU",
    "FA",
    "FU_device",
    "assist_magnitude",
    "rmse_linear",
    "rmse_angular",
    "safety_layer_share",
    "takeover_share",
)
LAPS_TABLE_COLUMNS: tuple[str, ...] = ("file", "subject", "assist", "feedback", "track", "phase", "lap", *METRIC_KEYS)


# ------------------------------------------------------------------------------------------
# Signal processing
# ------------------------------------------------------------------------------------------
def uniform_samples(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) on a uniform time grid. Samples that are already uniform come back unchanged.
    Otherwise they are linearly interpolated onto ``linspace(t₀, t_end, n)``."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    n = t.size
    if n < 2:
        return t, x
    h = (t[-1] - t[0]) / (n - 1)
    if np.max(np.abs(np.diff(t) - h)) <= UNIFORM_RTOL * h:
        return t, x
    tu = np.linspace(t[0], t[-1], n)
    cols = x.reshape(n, -1)
    xu = np.column_stack([np.interp(tu, t, cols[:, k]) for k in range(cols.shape[1])])
    return tu, xu.reshape(x.shape)


def lowpass_zero_phase(
    x: np.ndarray, fs: float, *, cutoff_hz: float = JERK_CUTOFF_HZ, order: int = JERK_FILTER_ORDER
) -> np.ndarray:
    """Butterworth low-pass run forwards and backwards along axis 0 (zero phase, gain |H|²).

    If the cutoff is at or above Nyquist, no content above it can be represented, so the filter
    is the identity.
    """
    from scipy.signal import butter, sosfiltfilt  # scipy.signal takes ~0.6 s to import: only when filtering

    x = np.asarray(x, dtype=float)
    if cutoff_hz >= 0.5 * fs:
        return x.copy()
    sos = butter(order, cutoff_hz, btype="low", fs=fs, output="sos")
    # scipy's default pad length for these sections, shortened for series that are too short for it
    padlen = min(3 * (2 * len(sos) + 1), x.shape[0] - 1)
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)


def third_derivative(x: np.ndarray, h: float) -> np.ndarray:
    """Central 5-point stencil along axis 0: (x[i+2] − 2x[i+1] + 2x[i−1] − x[i−2]) / (2h³), i = 2 … n−3."""
    return (x[4:] - 2.0 * x[3:-1] + 2.0 * x[1:-3] - x[:-4]) / (2.0 * h**3)


def jerk_signal(
    t: np.ndarray, x: np.ndarray, *, cutoff_hz: float = JERK_CUTOFF_HZ, order: int = JERK_FILTER_ORDER
) -> tuple[np.ndarray, np.ndarray]:
    """Filtered jerk of a position series: (times (n−4,), d³x/dt³ (n−4, …)). Empty below 5 samples."""
    t = sample_times(t, "jerk")
    x = np.asarray(x, dtype=float)
    if t.size < 5:
        return t[:0], x[:0]
    tu, xu = uniform_samples(t, x)
    h = (tu[-1] - tu[0]) / (tu.size - 1)
    xf = lowpass_zero_phase(xu, 1.0 / h, cutoff_hz=cutoff_hz, order=order)
    return tu[2:-2], third_derivative(xf, h)


def time_mean(t: np.ndarray, y: np.ndarray) -> float:
    """(1/T) ∫ y dt by the trapezoid rule over the span of ``t``; NaN with fewer than 2 samples."""
    if t.size < 2:
        return float("nan")
    return float(np.trapezoid(y, t) / (t[-1] - t[0]))


def jerk_cost(
    t: np.ndarray,
    x: np.ndarray,
    *,
    window: tuple[float, float] | None = None,
    cutoff_hz: float = JERK_CUTOFF_HZ,
    order: int = JERK_FILTER_ORDER,
) -> float:
    """J = (1/T) ∫ ‖d³x/dt³‖² dt over ``window``. The whole series is filtered first (eq. 9–10)."""
    tj, jerk = jerk_signal(t, x, cutoff_hz=cutoff_hz, order=order)
    m = window_mask(tj, window)
    return _jerk_cost_of(tj[m], jerk[m])


def _jerk_cost_of(tj: np.ndarray, jerk: np.ndarray) -> float:
    return time_mean(tj, np.sum(jerk.reshape(tj.size, -1) ** 2, axis=1))


def mean_norm(v: np.ndarray) -> float:
    """Mean Euclidean norm of the rows of ``v`` (n, 2); NaN when empty."""
    return float(np.linalg.norm(v, axis=1).mean()) if len(v) else float("nan")


# ------------------------------------------------------------------------------------------
# Laps
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LapMetrics:
    """The paper's measures of one lap. The RMSEs are None when there were no model predictions."""

    lap: int
    track: str
    lap_time_s: float
    proximity_m: float
    JU: float
    JA: float
    FU: float
    FA: float
    FU_device: float
    assist_magnitude: float
    rmse_linear: float | None = None
    rmse_angular: float | None = None
    safety_layer_share: float = 0.0  # the fraction of the lap's ticks in which the safety layer slowed the command
    takeover_share: float = 0.0  # the fraction in which a supervising assistant had taken HIP₂ from the policy

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


@dataclass(frozen=True, eq=False)
class SessionSignals:
    """The columns the metrics need, on the haptics clock ``t`` and the chair clock ``chair_t``.

    The chair columns may be empty (then proximity is NaN), and so may ``f_d1`` (logs without the
    rendered forces: FU_device is NaN) and ``limit_scale`` (no safety layer: it never acted), and
    ``hip2_source`` (who drove HIP₂ per sample, "" where the log does not say: nobody took over).
    ``source`` names the data in errors.
    """

    t: np.ndarray
    hip1: np.ndarray
    hip2: np.ndarray
    f_h1n: np.ndarray
    f_h2n: np.ndarray
    f_d1: np.ndarray | None = None
    chair_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clearance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    limit_scale: np.ndarray | None = None
    hip2_source: np.ndarray | None = None
    source: str = "session"

    def __post_init__(self) -> None:
        s = self.source
        t = sample_times(self.t, f"{s}: haptics.t")
        if t.size == 0:
            raise InputError(f"{s}: no haptics samples")
        chair_t = sample_times(self.chair_t, f"{s}: chair.t")
        checked = {
            "t": t,
            **{k: sample_series(getattr(self, k), t.size, f"{s}: haptics.{k}") for k in ("hip1", "hip2", "f_h1n", "f_h2n")},
            "f_d1": None if self.f_d1 is None else sample_series(self.f_d1, t.size, f"{s}: haptics.f_d1"),
            "limit_scale": None if self.limit_scale is None else sample_series(
                self.limit_scale, t.size, f"{s}: haptics.limit_scale", width=None),
            "hip2_source": None if self.hip2_source is None else sample_labels(
                self.hip2_source, t.size, f"{s}: haptics.hip2_source"),
            "chair_t": chair_t,
            "clearance_m": sample_series(self.clearance_m, chair_t.size, f"{s}: chair.clearance_m", width=None),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)  # frozen dataclass: store the validated arrays

    @classmethod
    def from_log(cls, log: SessionLog) -> SessionSignals:
        h, c = log.haptics, log.chair
        if not h:
            raise InputError(f"{log.path}: no haptics samples")
        missing = [k for k in ("t", "hip1", "hip2", "f_h1n", "f_h2n") if k not in h]
        if missing:
            raise InputError(f"{log.path}: haptics lack {', '.join(missing)}")
        return cls(
            t=h["t"], hip1=h["hip1"], hip2=h["hip2"], f_h1n=h["f_h1n"], f_h2n=h["f_h2n"], f_d1=h.get("f_d1"),
            chair_t=c.get("t", np.zeros(0)), clearance_m=c.get("clearance_m", np.zeros(0)),
            limit_scale=h.get("limit_scale"), hip2_source=h.get("hip2_source"), source=str(log.path),
        )

    @cached_property
    def user_jerk(self) -> tuple[np.ndarray, np.ndarray]:
        return jerk_signal(self.t, self.hip1)

    @cached_property
    def assistant_jerk(self) -> tuple[np.ndarray, np.ndarray]:
        return jerk_signal(self.t, self.hip2)


def lap_metrics(
    signals: SessionSignals,
    window: tuple[float, float],
    *,
    lap: int = 0,
    track: str = "",
    predictions: np.ndarray | None = None,
) -> LapMetrics:
    """Metrics of the lap ``window = (start_t, end_t)``. ``predictions`` is (n, 2), one row per haptics sample."""
    start, end = (float(v) for v in window)
    if not end > start:
        raise InputError(f"{signals.source}: lap {lap} window [{start:g}, {end:g}] s is empty")
    m = window_mask(signals.t, (start, end))
    if m.sum() < 2:
        raise InputError(f"{signals.source}: lap {lap} [{start:g}, {end:g}] s holds {int(m.sum())} haptics samples")
    (tu, ju), (ta, ja) = signals.user_jerk, signals.assistant_jerk
    mu, ma = window_mask(tu, (start, end)), window_mask(ta, (start, end))
    mc = window_mask(signals.chair_t, (start, end))
    rmse: Sequence[float | None] = (None, None)
    if predictions is not None:
        pred = sample_series(predictions, signals.t.size, f"{signals.source}: predictions")
        rmse = [float(v) for v in rmse_per_axis(pred[m], signals.hip2[m])]
    return LapMetrics(
        lap=int(lap),
        track=track,
        lap_time_s=end - start,
        proximity_m=float(signals.clearance_m[mc].mean()) if mc.any() else float("nan"),
        JU=_jerk_cost_of(tu[mu], ju[mu]),
        JA=_jerk_cost_of(ta[ma], ja[ma]),
        FU=mean_norm(signals.f_h1n[m]),
        FA=mean_norm(signals.f_h2n[m]),
        FU_device=float("nan") if signals.f_d1 is None else mean_norm(signals.f_d1[m]),
        assist_magnitude=mean_norm(signals.hip2[m]),
        rmse_linear=rmse[0],
        rmse_angular=rmse[1],
        safety_layer_share=0.0 if signals.limit_scale is None else float(np.mean(signals.limit_scale[m] < 1.0)),
        takeover_share=0.0 if signals.hip2_source is None else float(np.mean(taken_over(signals.hip2_source[m]))),
    )


def session_metrics(log: SessionLog, predictions: np.ndarray | None = None) -> list[LapMetrics]:
    """One LapMetrics per LapEvent, in lap order, each over the window [start_t, t]."""
    signals = SessionSignals.from_log(log)
    laps = sorted(log.laps, key=lambda ev: ev.t)
    return [
        lap_metrics(signals, (ev.start_t, ev.t), lap=ev.lap, track=ev.track, predictions=predictions)
        for ev in laps
    ]


def laps_table(
    sessions: Iterable[SessionLog], *, predictions: Sequence[np.ndarray | None] | None = None
) -> list[dict[str, object]]:
    """Rows for a CSV of every lap of many sessions, with the columns in ``LAPS_TABLE_COLUMNS``.

    ``predictions[k]`` (or None) goes with the k-th session. A lap's track comes from its
    LapEvent, because one session can mix figure-8 and rectangle laps.
    """
    sessions = list(sessions)
    preds = list(predictions) if predictions is not None else [None] * len(sessions)
    if len(preds) != len(sessions):
        raise InputError(f"laps_table: {len(preds)} prediction arrays for {len(sessions)} sessions")
    rows: list[dict[str, object]] = []
    for log, pred in zip(sessions, preds):
        info = log.info
        for lm in session_metrics(log, pred):
            row = {
                "file": str(log.path),
                "subject": info.subject,
                "assist": info.assist.value,
                "feedback": info.feedback.value,
                "phase": info.phase,
                **lm.as_dict(),
            }
            rows.append({k: row[k] for k in LAPS_TABLE_COLUMNS})
    return rows
