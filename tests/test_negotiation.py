"""Haptic negotiation against the paper's equations (§3.2 eq. 1–2, §5.1 eq. 8)."""

from __future__ import annotations

import numpy as np
import pytest

from tandem.chair_runtime.modes import Feedback
from tandem.chair_runtime.negotiation import (
    FiniteDifference,
    HapticNegotiation,
    NegotiationParams,
    clamp_force,
    velocity_command,
)
from tandem.common.errors import InputError
from tandem.console.benchmarks.negotiation import reference_step

H, NH = Feedback.HAPTIC, Feedback.NONE

# one tick from a moving NIP, used by the hand-worked cases
NIP0, NIP_VEL0 = (0.1, -0.2), (0.5, 0.0)
HIP1, HIP1_VEL = (0.4, 0.3), (1.0, -2.0)
HIP2, HIP2_VEL = (-0.4, 0.1), (0.0, 0.4)


def test_defaults_are_the_papers_gains() -> None:
    p = NegotiationParams()
    assert (p.kp_hn, p.kp_no, p.kd_hn, p.kd_no, p.mass, p.dt) == (15.0, 15.0, 0.25, 0.2, 1.0, 1e-3)
    assert p.force_limit == 9.0 and p.deadband == 0.3 and p.deadband_mode == "axis"


def test_step_haptic_hand_worked() -> None:
    # F_H1N = 15 (x_HIP1 − x_NIP) + 0.25 (v_HIP1 − v_NIP)
    #   linear  15 (0.4 − 0.1)    + 0.25 (1.0 − 0.5)   = 4.5 + 0.125  =  4.625
    #   angular 15 (0.3 + 0.2)    + 0.25 (−2.0 − 0.0)  = 7.5 − 0.5    =  7.0
    # F_H2N linear 15 (−0.4 − 0.1) + 0.25 (0 − 0.5)    = −7.5 − 0.125 = −7.625
    #       angular 15 (0.1 + 0.2) + 0.25 (0.4 − 0)     = 4.5 + 0.1    =  4.6
    # F_ON  linear −15 · 0.1 − 0.2 · 0.5 = −1.6;  angular −15 · (−0.2) − 0 = 3.0
    # a = ΣF / 1 kg = (4.625 − 7.625 − 1.6, 7.0 + 4.6 + 3.0) = (−4.6, 14.6)
    # v' = v + a Δt = (0.5 − 0.0046, 0.0146) = (0.4954, 0.0146)
    # x' = x + v Δt + a Δt² = (0.1 + 0.0005 − 4.6e-6, −0.2 + 0 + 14.6e-6) = (0.1004954, −0.1999854)
    # rendered (H): F_d1 = −F_H1N = (−4.625, −7.0), ‖·‖ = 8.39 N; F_d2 = −F_H2N = (7.625, −4.6), 8.91 N:
    # both under the 9 N clamp.
    neg = HapticNegotiation(nip=NIP0, nip_vel=NIP_VEL0)
    s = neg.step(HIP1, HIP1_VEL, HIP2, HIP2_VEL, H)
    np.testing.assert_allclose(s.f_h1n, [4.625, 7.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.f_h2n, [-7.625, 4.6], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.f_on, [-1.6, 3.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.nip_vel, [0.4954, 0.0146], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.nip, [0.1004954, -0.1999854], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.f_d1, [-4.625, -7.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.f_d2, [7.625, -4.6], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(neg.nip, s.nip)


def test_step_non_haptic_hand_worked() -> None:
    # eq. 8: F_d1 = −15 x_HIP1 − 0.25 v_HIP1
    #   linear  −15 · 0.4 − 0.25 · 1.0    = −6.0 − 0.25 = −6.25
    #   angular −15 · 0.3 − 0.25 · (−2.0) = −4.5 + 0.5  = −4.0
    # the NIP still moves by F_H1N, so it is exactly where it is under H; F_d2 = −F_H2N as in H.
    h = HapticNegotiation(nip=NIP0, nip_vel=NIP_VEL0).step(HIP1, HIP1_VEL, HIP2, HIP2_VEL, H)
    nh = HapticNegotiation(nip=NIP0, nip_vel=NIP_VEL0).step(HIP1, HIP1_VEL, HIP2, HIP2_VEL, NH)
    np.testing.assert_allclose(nh.f_d1, [-6.25, -4.0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(nh.nip, h.nip)
    np.testing.assert_array_equal(nh.nip_vel, h.nip_vel)
    np.testing.assert_array_equal(nh.f_h1n, h.f_h1n)
    np.testing.assert_array_equal(nh.f_d2, h.f_d2)


def test_integrator_position_uses_the_new_velocity() -> None:
    # x + v_old Δt + a Δt² is semi-implicit Euler: x + v_new Δt
    neg = HapticNegotiation(nip=(0.3, -0.6), nip_vel=(-0.7, 1.1))
    x0 = neg.nip
    s = neg.step((0.9, 0.1), (0.2, 0.0), (-0.5, -0.8), (0.0, 0.3), H)
    np.testing.assert_allclose(s.nip, x0 + s.nip_vel * 1e-3, rtol=0, atol=1e-15)


@pytest.mark.parametrize("feedback", [H, NH])
@pytest.mark.parametrize("n", [1, 2, 50, 1500])
@pytest.mark.parametrize("assistant_active", [True, False])
def test_advance_equals_single_steps(feedback: Feedback, n: int, assistant_active: bool) -> None:
    args = ((0.5, -0.3), (0.05, 0.0), (0.2, 0.6), (0.0, -0.1), feedback)
    single = HapticNegotiation(nip=(0.1, 0.2), nip_vel=(0.3, -0.2))
    for _ in range(n):
        want = single.step(*args, assistant_active=assistant_active)
    multi = HapticNegotiation(nip=(0.1, 0.2), nip_vel=(0.3, -0.2))
    got = multi.advance(n, *args, assistant_active=assistant_active)
    for name in ("nip", "nip_vel", "f_h1n", "f_h2n", "f_on", "f_d1", "f_d2"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=0, atol=1e-12, err_msg=name)


def test_nip_transients_overshoot_and_hit_the_end_stop() -> None:
    # Both HIPs jump to +1 while moving fast: the lightly damped NIP would pass 1.
    args = ((1.0, -1.0), (3.0, -3.0), (1.0, -1.0), (3.0, -3.0), H)
    free = HapticNegotiation(NegotiationParams())
    peak = 0.0
    x, v = np.zeros(2), np.zeros(2)
    for _ in range(2000):  # the same equations without the end stop
        f = 2 * (15 * (np.array([1.0, -1.0]) - x) + 0.25 * (np.array([3.0, -3.0]) - v)) - 15 * x - 0.2 * v
        x, v = x + v * 1e-3 + f * 1e-6, v + f * 1e-3
        peak = max(peak, np.abs(x).max())
    assert peak > 1.0
    single = []
    for _ in range(2000):
        s = free.step(*args)
        single.append(s.nip)
        assert np.all(np.abs(s.nip) <= 1.0)
    assert np.isclose(np.abs(single).max(), 1.0)
    multi = HapticNegotiation().advance(2000, *args)
    np.testing.assert_allclose(multi.nip, single[-1], rtol=0, atol=1e-12)


def test_static_equilibrium_is_within_two_thirds() -> None:
    # ΣF = 0 at rest: 15 (1 − x) + 15 (1 − x) − 15 x = 0 → x = 2/3 — why the paper calls the NIP bounded.
    neg = HapticNegotiation()
    s = neg.advance(60_000, (1.0, -1.0), (0.0, 0.0), (1.0, -1.0), (0.0, 0.0), H)
    np.testing.assert_allclose(s.nip, [2 / 3, -2 / 3], atol=1e-6)
    # without an assistant the NIP follows the user alone: 15 (x₁ − x) − 15 x = 0 → x = x₁ / 2
    s = HapticNegotiation().advance(120_000, (0.8, 0.4), (0, 0), (0.9, 0.9), (0, 0), H, assistant_active=False)
    np.testing.assert_allclose(s.nip, [0.4, 0.2], atol=1e-6)
    np.testing.assert_array_equal(s.f_h2n, [0.0, 0.0])
    np.testing.assert_array_equal(s.f_d2, [0.0, 0.0])


def test_rendered_forces_are_clamped_by_norm_nip_forces_are_not() -> None:
    # disagreement of 1.6 linear, 0 angular: F_H1N = 15 · 0.8 = 12 N rendered as 9 N
    neg = HapticNegotiation()
    s = neg.step((0.8, 0.0), (0, 0), (-0.8, 0.0), (0, 0), H)
    np.testing.assert_allclose(s.f_h1n, [12.0, 0.0])
    np.testing.assert_allclose(s.f_d1, [-9.0, 0.0])
    np.testing.assert_allclose(s.f_d2, [9.0, 0.0])
    unclamped = HapticNegotiation(NegotiationParams(force_limit=None)).step((0.8, 0.0), (0, 0), (-0.8, 0.0), (0, 0), H)
    np.testing.assert_allclose(unclamped.f_d1, [-12.0, 0.0])
    # norm clamp keeps the direction: (12, −5) has norm 13
    np.testing.assert_allclose(clamp_force(np.array([12.0, -5.0]), 9.0), [12 * 9 / 13, -5 * 9 / 13])
    batch = clamp_force(np.array([[12.0, -5.0], [3.0, 4.0]]), 9.0)
    np.testing.assert_allclose(np.hypot(*batch.T), [9.0, 5.0])


def test_deadband_per_axis_and_by_norm() -> None:
    np.testing.assert_array_equal(velocity_command(np.array([0.25, -0.5])), [0.0, -0.5])
    np.testing.assert_array_equal(velocity_command(np.array([0.29, -0.29])), [0.0, 0.0])
    np.testing.assert_array_equal(velocity_command(np.array([0.3, -0.3])), [0.3, -0.3])  # "less than 0.3"
    np.testing.assert_array_equal(velocity_command(np.array([1.4, 0.0])), [1.0, 0.0])
    # norm mode: ‖(0.25, 0.25)‖ = 0.354 moves the chair, ‖(0.2, 0.1)‖ = 0.224 does not
    np.testing.assert_array_equal(velocity_command(np.array([0.25, 0.25]), mode="norm"), [0.25, 0.25])
    np.testing.assert_array_equal(velocity_command(np.array([0.2, 0.1]), mode="norm"), [0.0, 0.0])
    neg = HapticNegotiation(NegotiationParams(deadband_mode="norm"), nip=(0.25, 0.25))
    np.testing.assert_array_equal(neg.velocity_command(), [0.25, 0.25])


def test_deadband_does_not_touch_the_dynamics() -> None:
    # a HIP inside the deadband still moves the NIP
    s = HapticNegotiation().advance(500, (0.2, 0.1), (0, 0), (0.1, 0.0), (0, 0), H)
    assert np.all(np.abs(s.nip) > 0.0)
    np.testing.assert_array_equal(velocity_command(s.nip), [0.0, 0.0])


def test_hri_finite_difference() -> None:
    fd = FiniteDifference(dt=0.05)
    np.testing.assert_array_equal(fd((0.4, 0.1)), [0.0, 0.0])
    np.testing.assert_allclose(fd((0.5, 0.0)), [2.0, -2.0])  # (0.1, −0.1) / 0.05
    np.testing.assert_allclose(fd((0.5, 0.0)), [0.0, 0.0])
    fd.reset()
    np.testing.assert_array_equal(fd((0.9, 0.9)), [0.0, 0.0])


def test_ten_seconds_of_moving_hands_stay_bounded_and_settle() -> None:
    rng = np.random.default_rng(3)
    neg = HapticNegotiation()
    h1 = h2 = np.zeros(2)
    for tick in range(200):  # 10 s: HIPs held 50 ms each, as between control ticks
        n1, n2 = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        v1, v2 = (n1 - h1) / 0.05, (n2 - h2) / 0.05
        h1, h2 = n1, n2
        fb = H if tick % 2 else NH
        for _ in range(50):
            s = neg.step(h1, v1 if _ == 0 else (0, 0), h2, v2 if _ == 0 else (0, 0), fb)
            assert np.all(np.abs(s.nip) <= 1.0) and np.all(np.isfinite(s.nip_vel))
            assert np.hypot(*s.f_d1) <= 9.0 + 1e-12 and np.hypot(*s.f_d2) <= 9.0 + 1e-12
    s = neg.advance(60_000, h1, (0, 0), h2, (0, 0), H)
    np.testing.assert_allclose(s.nip, (h1 + h2) / 3, atol=1e-6)


def test_benchmark_peer_computes_the_same_step() -> None:
    p = NegotiationParams()
    for fb, haptic in ((H, True), (NH, False)):
        x, v, fd1, fd2 = reference_step(p, NIP0, NIP_VEL0, (0.9, 0.3), HIP1_VEL, HIP2, HIP2_VEL, haptic)
        s = HapticNegotiation(p, nip=NIP0, nip_vel=NIP_VEL0).step((0.9, 0.3), HIP1_VEL, HIP2, HIP2_VEL, fb)
        np.testing.assert_allclose([x, v, fd1, fd2], [s.nip, s.nip_vel, s.f_d1, s.f_d2], rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"kp_hn": -1.0}, "negotiation.kp_hn"),
        ({"mass": 0.0}, "negotiation.mass"),
        ({"dt": float("nan")}, "negotiation.dt"),
        ({"force_limit": -9.0}, "negotiation.force_limit"),
        ({"deadband": 1.0}, "negotiation.deadband"),
        ({"deadband_mode": "radial"}, "negotiation.deadband_mode"),
    ],
)
def test_bad_params_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(InputError, match=field):
        NegotiationParams(**kwargs)


def test_bad_inputs_name_the_argument() -> None:
    neg = HapticNegotiation()
    with pytest.raises(InputError, match="hip2_vel"):
        neg.step((0, 0), (0, 0), (0, 0), (0, float("nan")), H)
    with pytest.raises(InputError, match="hip1"):
        neg.step((0, 0, 0), (0, 0), (0, 0), (0, 0), H)
    with pytest.raises(InputError, match="n_steps"):
        neg.advance(0, (0, 0), (0, 0), (0, 0), (0, 0), H)
    with pytest.raises(TypeError, match="feedback"):
        neg.step((0, 0), (0, 0), (0, 0), (0, 0), "H")  # type: ignore[arg-type]
