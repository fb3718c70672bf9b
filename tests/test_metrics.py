"""The paper's per-lap metrics, checked against analytic signals and an independent scipy pipeline."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from tandem.analysis.metrics import (
    LAPS_TABLE_COLUMNS,
    SessionSignals,
    jerk_cost,
    jerk_signal,
    lap_metrics,
    laps_table,
    session_metrics,
)
from tandem.chair_runtime.policy.features import FeatureOptions, extract_features
from tandem.chair_runtime.policy.replay import replay_features
from tandem.chair_runtime.protocol import ChairSample, HapticsSample, LapEvent, SessionInfo
from tandem.chair_runtime.recording import TOPIC_CHAIR, TOPIC_HAPTICS, TOPIC_LAPS, TOPIC_SCAN, SessionWriter, read_session
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError

FS = 20.0
INFO = SessionInfo(
    software_version="test", subject=5, seed=1, track="figure8", feedback="haptic", assist="human",
    phase="session_A", v_max=1.0, w_max=1.0,
)


def write_session(
    path: Path,
    t: np.ndarray,
    *,
    hip1: np.ndarray,
    hip2: np.ndarray,
    f_h1n: np.ndarray,
    f_h2n: np.ndarray,
    clearance: np.ndarray,
    laps: Sequence[tuple[float, float, str]],
    f_d1: np.ndarray | None = None,
    info: SessionInfo = INFO,
    scan_every: int = 0,
) -> None:
    """A synthetic session log: haptics and chair at every t, a 16-beam scan every ``scan_every`` samples."""
    z = [0.0, 0.0]
    f_d1 = np.zeros((t.size, 2)) if f_d1 is None else f_d1
    with SessionWriter(path, info) as log:
        for i, ti in enumerate(t):
            ti = float(ti)
            log.write_message(TOPIC_HAPTICS, HapticsSample(
                t=ti, hip1=list(hip1[i]), hip1_vel=z, hip2=list(hip2[i]), hip2_vel=z, nip=z, nip_vel=z,
                f_h1n=list(f_h1n[i]), f_h2n=list(f_h2n[i]), f_on=z, f_d1=list(f_d1[i]), f_d2=z, user_intent=z,
                assistant_intent=z, command=z, assistant_active=True,
            ), t=ti)
            velocity = [0.5 + 0.1 * np.sin(ti), 0.2 * np.cos(ti)]
            pose = [np.cos(0.2 * ti), np.sin(0.2 * ti), 0.0]
            log.write_message(TOPIC_CHAIR, ChairSample(
                t=ti, pose=pose, odom_pose=pose, velocity=velocity, imu_yaw_rate=0.0, collisions=0,
                in_contact=False, clearance_m=float(clearance[i]),
            ), t=ti)
            if scan_every and i % scan_every == scan_every // 2:
                ranges = 1.0 + 0.5 * np.sin(ti + np.arange(16))
                log.write_scan(TOPIC_SCAN, LaserScan(ranges, 0.0, 2 * np.pi / 16, 0.05, 8.0, stamp=ti))
        for k, (start, end, track) in enumerate(laps, start=1):
            log.write_message(TOPIC_LAPS, LapEvent(t=end, lap=k, track=track, start_t=start,
                                                   lap_time_s=end - start, collisions=0), t=end)


def noisy_session(path: Path, *, seed: int = 0, scan_every: int = 0) -> dict[str, np.ndarray]:
    """A 30 s session with smooth-plus-noise joysticks and forces; returns the arrays written."""
    rng = np.random.default_rng(seed)
    t = np.arange(600) / FS
    smooth = np.column_stack([np.sin(0.7 * t), 0.5 * np.cos(1.3 * t)])
    data = {
        "t": t,
        "hip1": np.clip(0.6 * smooth + 0.05 * rng.standard_normal((t.size, 2)), -1, 1),
        "hip2": np.clip(0.4 * smooth[:, ::-1] + 0.05 * rng.standard_normal((t.size, 2)), -1, 1),
        "f_h1n": rng.normal(0.0, 1.0, (t.size, 2)),
        "f_h2n": rng.normal(0.5, 2.0, (t.size, 2)),
        "f_d1": rng.normal(-0.5, 3.0, (t.size, 2)),
        "clearance": 0.5 + 0.3 * np.abs(np.sin(0.4 * t)),
    }
    laps = [(1.0, 12.0, "figure8"), (12.0, 21.5, "figure8"), (21.5, 29.0, "rectangle")]
    write_session(path, t, hip1=data["hip1"], hip2=data["hip2"], f_h1n=data["f_h1n"], f_h2n=data["f_h2n"],
                  f_d1=data["f_d1"], clearance=data["clearance"], laps=laps, scan_every=scan_every)
    data["laps"] = np.array([(a, b) for a, b, _ in laps])
    return data


def signals_of(t: np.ndarray, hip1: np.ndarray, hip2: np.ndarray | None = None, **kw: np.ndarray) -> SessionSignals:
    zeros = np.zeros((t.size, 2))
    return SessionSignals(t=t, hip1=hip1, hip2=zeros if hip2 is None else hip2,
                          f_h1n=kw.get("f_h1n", zeros), f_h2n=kw.get("f_h2n", zeros),
                          chair_t=kw.get("chair_t", t), clearance_m=kw.get("clearance_m", np.ones(t.size)))


def stencil_gain(omega: float, h: float) -> float:
    """Amplitude factor of the 5-point 3rd-difference stencil on a sine: 4 sin θ sin²(θ/2) / θ³."""
    th = omega * h
    return 4.0 * np.sin(th) * np.sin(th / 2) ** 2 / th**3


# ------------------------------------------------------------------------------------ jerk
def test_jerk_cost_of_sines_matches_a2_omega6_over_2() -> None:
    """x = (a sin ω₁t, b cos ω₂t): ‖x'''‖² averages to (a²ω₁⁶ + b²ω₂⁶)/2 over whole periods."""
    t = np.arange(0, 20 * FS + 1) / FS
    a, w1, b, w2 = 0.8, np.pi, 0.5, np.pi / 2  # 0.5 Hz and 0.25 Hz, well below the 5 Hz cutoff
    x = np.column_stack([a * np.sin(w1 * t), b * np.cos(w2 * t)])
    window = (4.0, 16.0)  # whole periods of both, away from the filter's edge transients
    got = jerk_cost(t, x, window=window)
    continuous = (a**2 * w1**6 + b**2 * w2**6) / 2
    assert got == pytest.approx(continuous, rel=2e-2)
    # exact for the discrete pipeline: the stencil's known gain, the filter's ≈ 1 this far below cutoff
    h = 1 / FS
    discrete = (a**2 * w1**6 * stencil_gain(w1, h) ** 2 + b**2 * w2**6 * stencil_gain(w2, h) ** 2) / 2
    assert got == pytest.approx(discrete, rel=1e-5)


def test_jerk_cost_above_cutoff_is_attenuated_by_the_zero_phase_butterworth() -> None:
    """An 8 Hz sine keeps |H|² of its amplitude through filtfilt, where for the bilinear
    Butterworth |H|² = 1 / (1 + (tan(πf/fs) / tan(πf_c/fs))⁸)."""
    t = np.arange(0, 20 * FS + 1) / FS
    a, f = 0.1, 8.0
    w = 2 * np.pi * f
    x = np.column_stack([a * np.sin(w * t), np.zeros_like(t)])
    gain = 1.0 / (1.0 + (np.tan(np.pi * f / FS) / np.tan(np.pi * 5.0 / FS)) ** 8)
    expected = a**2 * w**6 / 2 * (gain * stencil_gain(w, 1 / FS)) ** 2
    assert jerk_cost(t, x, window=(5.0, 15.0)) == pytest.approx(expected, rel=1e-3)
    # without the low-pass it would be ~8000× larger: the filter matters
    assert gain < 2e-4


def test_non_uniform_samples_are_resampled_before_filtering() -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0, 20 * FS + 1) / FS + rng.uniform(-0.01, 0.01, 401)  # ±20 % jitter
    a, w = 0.8, np.pi
    x = np.column_stack([a * np.sin(w * t), np.zeros_like(t)])
    assert jerk_cost(t, x, window=(4.0, 16.0)) == pytest.approx(a**2 * w**6 / 2, rel=3e-2)


def test_jerk_signal_of_a_cubic_is_its_constant_third_derivative() -> None:
    """x = c t³ has x''' = 6c everywhere. The stencil is exact on cubics, and the filter passes
    polynomials in the interior (to the round-off that a third difference amplifies by ~1/h³)."""
    t = np.arange(200) / FS
    c = 0.01
    tj, j = jerk_signal(t, np.column_stack([c * t**3, -c * t**3]))
    inner = (tj > 2) & (tj < 8)
    np.testing.assert_allclose(j[inner], np.tile([6 * c, -6 * c], (inner.sum(), 1)), rtol=1e-4)


# ----------------------------------------------------------------- against scipy, via a log
def test_session_metrics_match_an_independent_scipy_computation(tmp_path: Path) -> None:
    data = noisy_session(tmp_path / "s.mcap")
    log = read_session(tmp_path / "s.mcap")
    laps = session_metrics(log)
    assert [m.lap for m in laps] == [1, 2, 3]
    assert [m.track for m in laps] == ["figure8", "figure8", "rectangle"]

    t, h = data["t"], 1 / FS
    b, a = signal.butter(4, 5.0, btype="low", fs=FS)  # transfer-function form + filtfilt, not sos
    kernel = np.array([1.0, -2.0, 0.0, 2.0, -1.0]) / (2 * h**3)  # np.convolve flips it

    def jerk_sq(x: np.ndarray) -> np.ndarray:
        xf = signal.filtfilt(b, a, x, axis=0)
        jerk = np.column_stack([np.convolve(xf[:, k], kernel, mode="valid") for k in range(2)])
        return (jerk**2).sum(axis=1)

    tj = t[2:-2]
    ju, ja = jerk_sq(data["hip1"]), jerk_sq(data["hip2"])
    for m, (start, end) in zip(laps, data["laps"]):
        sel = (t >= start) & (t <= end)
        js = (tj >= start) & (tj <= end)
        T = tj[js][-1] - tj[js][0]
        trap = lambda y: h * (y.sum() - 0.5 * (y[0] + y[-1])) / T  # noqa: E731
        assert m.lap_time_s == pytest.approx(end - start)
        assert m.JU == pytest.approx(trap(ju[js]), rel=1e-8)
        assert m.JA == pytest.approx(trap(ja[js]), rel=1e-8)
        assert m.FU == pytest.approx(np.hypot(*data["f_h1n"][sel].T).mean(), rel=1e-12)
        assert m.FA == pytest.approx(np.hypot(*data["f_h2n"][sel].T).mean(), rel=1e-12)
        assert m.FU_device == pytest.approx(np.hypot(*data["f_d1"][sel].T).mean(), rel=1e-12)
        assert m.assist_magnitude == pytest.approx(np.hypot(*data["hip2"][sel].T).mean(), rel=1e-12)
        assert m.proximity_m == pytest.approx(data["clearance"][sel].mean(), rel=1e-12)
        assert m.rmse_linear is None and m.rmse_angular is None
    # the 5 Hz low-pass cuts the white noise's jerk: unfiltered it is far larger
    raw = np.column_stack([np.convolve(data["hip1"][:, k], kernel, mode="valid") for k in range(2)])
    assert (raw**2).sum(axis=1).mean() > 3 * ju.mean()


# ------------------------------------------------------------------------- lap windows etc.
def test_lap_window_includes_both_ends_and_nothing_outside() -> None:
    t = np.arange(0, 30 * FS + 1) / FS
    force = np.column_stack([np.select([t < 10, t < 25], [1.0, 2.0], 3.0), np.zeros_like(t)])
    ramp = np.column_stack([t / 100, np.zeros_like(t)])
    s = signals_of(t, ramp, ramp, f_h1n=force, clearance_m=t.copy())
    for lap, (start, end, level) in enumerate([(1.0, 9.0, 1.0), (11.0, 24.0, 2.0), (26.0, 29.0, 3.0)], start=1):
        m = lap_metrics(s, (start, end), lap=lap)
        assert m.lap == lap and m.lap_time_s == pytest.approx(end - start)
        assert m.FU == level  # no sample of a neighbouring level leaks in
        assert np.isnan(m.FU_device)  # signals without the rendered force: not made up
        # the mean of an evenly sampled ramp over [start, end] with both ends in is their midpoint
        assert m.assist_magnitude == pytest.approx((start + end) / 200, abs=1e-12)
        assert m.proximity_m == pytest.approx((start + end) / 2, abs=1e-9)


def test_the_safety_layer_share_is_the_fraction_of_a_laps_ticks_it_slowed() -> None:
    t = np.arange(0, 20 * FS + 1) / FS
    z = np.zeros((t.size, 2))
    scale = np.where((t >= 5.0) & (t < 7.5), 0.4, 1.0)  # it slowed 2.5 s of the lap [0, 10]
    s = SessionSignals(t=t, hip1=z, hip2=z, f_h1n=z, f_h2n=z, limit_scale=scale)
    assert lap_metrics(s, (0.0, 10.0)).safety_layer_share == pytest.approx(2.5 / 10.0, abs=2 / (10 * FS))
    assert lap_metrics(s, (10.0, 20.0)).safety_layer_share == 0.0
    assert lap_metrics(signals_of(t, z), (0.0, 10.0)).safety_layer_share == 0.0  # no layer in the log
    with pytest.raises(InputError, match="limit_scale"):
        SessionSignals(t=t, hip1=z, hip2=z, f_h1n=z, f_h2n=z, limit_scale=scale[:-1])


def test_rmse_per_axis_of_a_constant_offset() -> None:
    t = np.arange(200) / FS
    rng = np.random.default_rng(1)
    hip2 = rng.uniform(-1, 1, (t.size, 2))
    s = signals_of(t, np.zeros((t.size, 2)), hip2)
    m = lap_metrics(s, (1.0, 8.0), predictions=hip2 + [0.1, -0.05])
    assert (m.rmse_linear, m.rmse_angular) == pytest.approx((0.1, 0.05), abs=1e-12)
    # a random error: √mean(e²) per axis over the window only
    err = rng.normal(0, 0.2, (t.size, 2))
    m = lap_metrics(s, (1.0, 8.0), predictions=hip2 + err)
    sel = (t >= 1.0) & (t <= 8.0)
    assert m.rmse_linear == pytest.approx(np.sqrt(np.mean(err[sel, 0] ** 2)))
    assert m.rmse_angular == pytest.approx(np.sqrt(np.mean(err[sel, 1] ** 2)))


def test_bad_input_raises_input_error_naming_the_field() -> None:
    t = np.arange(100) / FS
    z = np.zeros((100, 2))
    with pytest.raises(InputError, match="haptics.t.*increasing"):
        signals_of(t[::-1].copy(), z)
    with pytest.raises(InputError, match="haptics.hip2"):
        SessionSignals(t=t, hip1=z, hip2=z[:50], f_h1n=z, f_h2n=z)
    s = signals_of(t, z)
    with pytest.raises(InputError, match="predictions"):
        lap_metrics(s, (0.0, 4.0), predictions=np.zeros((100, 3)))
    with pytest.raises(InputError, match="lap 7 .* holds 0 haptics samples"):
        lap_metrics(s, (40.0, 50.0), lap=7)


def test_laps_table_has_one_row_per_lap_with_context_columns(tmp_path: Path) -> None:
    noisy_session(tmp_path / "a.mcap", seed=1)
    other = SessionInfo(**{**INFO.model_dump(), "subject": 9, "assist": "learned", "feedback": "none", "phase": "session_B"})
    t = np.arange(200) / FS
    z = np.zeros((200, 2))
    write_session(tmp_path / "b.mcap", t, hip1=z, hip2=z + 0.3, f_h1n=z, f_h2n=z, clearance=np.ones(200),
                  laps=[(0.5, 9.5, "rectangle")], info=other)
    logs = [read_session(tmp_path / "a.mcap"), read_session(tmp_path / "b.mcap")]
    rows = laps_table(logs, predictions=[None, np.full((200, 2), 0.1)])
    assert [tuple(r) for r in rows] == [LAPS_TABLE_COLUMNS] * 4
    assert [(r["subject"], r["assist"], r["feedback"], r["phase"], r["track"], r["lap"]) for r in rows] == [
        (5, "human", "haptic", "session_A", "figure8", 1),
        (5, "human", "haptic", "session_A", "figure8", 2),
        (5, "human", "haptic", "session_A", "rectangle", 3),
        (9, "learned", "none", "session_B", "rectangle", 1),
    ]
    assert rows[3]["file"].endswith("b.mcap")
    assert rows[3]["assist_magnitude"] == pytest.approx(0.3 * np.sqrt(2))
    assert rows[3]["rmse_linear"] == pytest.approx(0.2) and rows[0]["rmse_linear"] is None


def test_replay_features_hold_the_newest_scan_and_interpolate_velocity(tmp_path: Path) -> None:
    data = noisy_session(tmp_path / "s.mcap", scan_every=2)  # scans at 10 Hz, first at sample 1
    log = read_session(tmp_path / "s.mcap")
    options = FeatureOptions()
    F = replay_features(log, options)
    assert F.shape == (600, options.n_features)
    assert np.isnan(F[0, :16]).all()  # no scan seen yet
    stamps = log.scan_times
    for i in (1, 2, 301, 599):
        held = log.scans[int(np.searchsorted(stamps, data["t"][i], side="right")) - 1]
        expected = extract_features(held, log.chair["velocity"][i], data["hip1"][i], options)
        np.testing.assert_allclose(F[i], expected, atol=1e-12)
