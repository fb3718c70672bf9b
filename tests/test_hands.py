"""Devices held by hands, coupled through the negotiation: LTI vs single steps, and what feedback does."""

from __future__ import annotations

import numpy as np
import pytest

from tandem.chair_runtime.hands import (
    HIP1,
    HIP2,
    NIP,
    CoupledHaptics,
    CoupledState,
    DeviceParams,
    HandParams,
)
from tandem.chair_runtime.modes import AssistSource, Feedback
from tandem.chair_runtime.negotiation import FiniteDifference, NegotiationParams, coupling_forces
from tandem.common.errors import InputError

H, NH = Feedback.HAPTIC, Feedback.NONE
FIELDS = ("nip", "nip_vel", "hip1", "hip1_vel", "hip2", "hip2_vel", "f_h1n", "f_h2n", "f_on", "f_d1", "f_d2")
UNCLAMPED = NegotiationParams(force_limit=None)


def _assert_same(a: CoupledState, b: CoupledState, atol: float = 1e-12) -> None:
    for name in FIELDS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=atol, err_msg=name)


def _make(mode: AssistSource, params: NegotiationParams | None = None, **kw) -> CoupledHaptics:
    sim = CoupledHaptics(params, assistant=mode, **kw)
    sim.reset(nip=(0.1, -0.1), hip1=(0.2, 0.0), hip2=(-0.1, 0.3))
    return sim


@pytest.mark.parametrize("mode", list(AssistSource))
@pytest.mark.parametrize("feedback", [H, NH])
def test_advance_is_exact(mode: AssistSource, feedback: Feedback) -> None:
    kw = {"hip2_vel": (0.4, -0.2)} if mode is AssistSource.LEARNED else {}
    single, multi = _make(mode), _make(mode)
    for tick in range(3):  # three 50 ms control ticks with new intents
        i1, i2 = (0.5 + 0.1 * tick, 0.2), (-0.2, 0.4 - 0.1 * tick)
        for _ in range(50):
            want = single.step(i1, i2, feedback, **kw)
        got = multi.advance(50, i1, i2, feedback, **kw)
        _assert_same(got, want)


def test_advance_is_exact_where_the_clamp_acts() -> None:
    # stiff hands in full disagreement stretch the springs past 9 N: the clamp (nonlinear) acts
    hands = {"user": HandParams.dominant(), "assistant_hand": HandParams.dominant()}
    single, multi = _make(AssistSource.HUMAN, **hands), _make(AssistSource.HUMAN, **hands)
    for _ in range(2000):
        want = single.step((1.0, 0.3), (-1.0, -0.3), H)
        assert np.hypot(*want.f_d1) <= 9.0 + 1e-12 and np.hypot(*want.f_d2) <= 9.0 + 1e-12
    assert np.hypot(*want.f_h1n) > 9.0  # the NIP-side force is not clamped
    got = multi.advance(2000, (1.0, 0.3), (-1.0, -0.3), H)
    _assert_same(got, want)


def test_intents_beyond_the_workspace_meet_the_end_stop() -> None:
    single, multi = _make(AssistSource.NONE), _make(AssistSource.NONE)
    for _ in range(1000):
        want = single.step((1.5, -2.0), None, NH)
        assert np.all(np.abs(want.hip1) <= 1.0)
    np.testing.assert_array_equal(np.abs(want.hip1), [1.0, 1.0])
    np.testing.assert_array_equal(want.hip1_vel, [0.0, 0.0])
    _assert_same(multi.advance(1000, (1.5, -2.0), None, NH), want)


def test_feedback_changes_where_the_users_hand_settles() -> None:
    # Hands K = 30, intents i₁ = 0.8, i₂ = 0 (linear axis; angular 0), no clamp. At rest:
    #   user device   30 (0.8 − x₁) + F_d1 = 0,  assistant 30 (0 − x₂) − 15 (x₂ − n) = 0 → x₂ = n/3
    #   NIP           15 (x₁ − n) + 15 (x₂ − n) − 15 n = 0 → x₁ + x₂ = 3n
    # H  (F_d1 = −15 (x₁ − n)): x₁ = (24 + 15n)/45, so n = 8/35, x₁ = 64/105, x₂ = 8/105,
    #    FU = 15 (x₁ − n) = 40/7 = 5.714 N
    # NH (F_d1 = −15 x₁):       x₁ = 24/45 = 8/15, n = 3x₁/8 = 1/5, x₂ = 1/15, FU = 15 (8/15 − 1/5) = 5 N
    expect = {H: (8 / 35, 64 / 105, 8 / 105, 40 / 7), NH: (1 / 5, 8 / 15, 1 / 15, 5.0)}
    for fb, (n, x1, x2, fu) in expect.items():
        sim = CoupledHaptics(UNCLAMPED)
        eq = sim.equilibrium((0.8, 0.0), (0.0, 0.0), fb)
        np.testing.assert_allclose(eq[[NIP, HIP1, HIP2], 0], [n, x1, x2], atol=1e-12)
        s = sim.advance(60_000, (0.8, 0.0), (0.0, 0.0), fb)  # the simulation settles there
        np.testing.assert_allclose([s.nip[0], s.hip1[0], s.hip2[0]], [n, x1, x2], atol=1e-7)
        np.testing.assert_allclose(np.linalg.norm(s.f_h1n), fu, atol=1e-6)
    # Under NH the user's hand does not feel the assistant: its rest point ignores i₂; under H it moves.
    for fb, moves in ((NH, False), (H, True)):
        x1 = [CoupledHaptics(UNCLAMPED).equilibrium((0.8, 0.0), (i2, 0.0), fb)[HIP1, 0] for i2 in (-0.5, 0.0, 0.5)]
        assert bool(np.ptp(x1) > 0.05) == moves, (fb, x1)



def test_device_force_is_higher_under_nh_as_eq8_ties_the_device_to_the_origin() -> None:
    # The rest points of the test above (K = 30, i₁ = 0.8, i₂ = 0). The force the user's device
    # renders, what the hand holds against, is ‖F_d1‖:
    #   H:  15 (x₁ − n) = 15 (64/105 − 8/35) = 40/7 = 5.714 N   (= ‖F_H1N‖)
    #   NH: 15 x₁       = 15 · 8/15          = 8 N             (while ‖F_H1N‖ = 5 N)
    # so the device force is higher under NH although the spring on the NIP is lower (the paper's
    # direction for FU, from eq. 8 alone).
    forces = {}
    for fb in (H, NH):
        s = CoupledHaptics(UNCLAMPED).advance(60_000, (0.8, 0.0), (0.0, 0.0), fb)
        forces[fb] = (float(np.linalg.norm(s.f_d1)), float(np.linalg.norm(s.f_h1n)))
    np.testing.assert_allclose(forces[H], (40 / 7, 40 / 7), atol=1e-6)
    np.testing.assert_allclose(forces[NH], (8.0, 5.0), atol=1e-6)

def test_user_force_h_vs_nh_follows_who_leads() -> None:
    # A consequence of the model, no rule added. At rest x₁ − n is K₁(i₁ − n)/(K₁ + 15) under H but
    # (K₁ i₁ − (K₁ + 15) n)/(K₁ + 15) under NH: H stretches the user's spring less exactly when the
    # NIP is pulled off the user's side (past the intent or across the origin) — the assistant leads.
    def fu(user: HandParams, asst: HandParams, i1: float, i2: float, fb: Feedback) -> float:
        sim = CoupledHaptics(UNCLAMPED, user=user, assistant_hand=asst)
        s = sim.advance(60_000, (i1, 0.0), (i2, 0.0), fb)
        return float(np.linalg.norm(s.f_h1n))

    weak, dominant, default = HandParams.weak(), HandParams.dominant(), HandParams()
    # a dominant assistant wants faster than a weak user: FU drops from 2.89 N (NH) to 0.28 N (H)
    assert fu(weak, dominant, 0.4, 1.0, H) < 0.2 * fu(weak, dominant, 0.4, 1.0, NH)
    # a dominant assistant brakes a weak user: 5.07 N (H) vs 5.33 N (NH)
    assert fu(weak, dominant, 0.8, -0.5, H) < fu(weak, dominant, 0.8, -0.5, NH)
    # equal hands, the user leads (NIP between 0 and the intent): H is higher, 5.71 N vs 5.0 N
    assert fu(default, default, 0.8, 0.0, H) > fu(default, default, 0.8, 0.0, NH)


def test_policy_takes_the_place_of_hip2() -> None:
    sim = CoupledHaptics(assistant=AssistSource.LEARNED)
    sim.reset(nip=(0.2, 0.1), hip1=(0.5, 0.0))
    fd = FiniteDifference(dt=0.05)
    fd((0.1, 0.3))
    vel = fd((0.2, 0.25))  # (2.0, −1.0)
    s = sim.step((0.6, 0.0), (0.2, 0.25), H, hip2_vel=vel)
    want = coupling_forces(NegotiationParams(), np.array([0.5, 0.0]), np.zeros(2), np.array([0.2, 0.25]), vel,
                           np.array([0.2, 0.1]), np.zeros(2))  # fmt: skip
    np.testing.assert_allclose(s.f_h1n, want[0])
    np.testing.assert_allclose(s.f_h2n, want[1])  # = 15 (0.2 − 0.2, 0.25 − 0.1) + 0.25 (2, −1)
    np.testing.assert_allclose(s.f_h2n, [0.5, 2.0])
    np.testing.assert_array_equal(s.f_d1, -s.f_h1n)  # the user feels the policy through the NIP
    np.testing.assert_array_equal(s.f_d2, [0.0, 0.0])  # the assistant's device is off
    np.testing.assert_array_equal(s.hip2, [0.2, 0.25])  # held, not integrated
    with pytest.raises(ValueError, match="hip2_vel"):
        sim.step((0.6, 0.0), (0.2, 0.25), H)


def test_without_an_assistant_the_nip_follows_the_user_alone() -> None:
    # H at rest: n = 15 x₁ / (15 + 15) = x₁/2, and 30 (0.8 − x₁) = 15 (x₁ − n) = 7.5 x₁ → x₁ = 0.64
    sim = CoupledHaptics(UNCLAMPED, assistant=AssistSource.NONE)
    s = sim.advance(120_000, (0.8, 0.0), None, H)
    np.testing.assert_allclose([s.nip[0], s.hip1[0]], [0.32, 0.64], atol=1e-6)
    np.testing.assert_array_equal(s.hip2, [0.0, 0.0])
    np.testing.assert_array_equal(s.f_h2n, [0.0, 0.0])
    np.testing.assert_array_equal(s.f_d2, [0.0, 0.0])


@pytest.mark.parametrize("hand", [HandParams.weak(), HandParams(), HandParams.dominant()])
def test_coupled_system_is_asymptotically_stable(hand: HandParams) -> None:
    for fb in (H, NH):
        a = CoupledHaptics(user=hand, assistant_hand=hand)._recurrence(fb).a
        assert np.abs(np.linalg.eigvals(a)).max() < 1.0


@pytest.mark.parametrize("mode", list(AssistSource))
def test_ten_seconds_of_changing_intents_stay_bounded(mode: AssistSource) -> None:
    rng = np.random.default_rng(7)
    sim = CoupledHaptics(assistant=mode, user=HandParams.weak(), assistant_hand=HandParams.dominant())
    fd = FiniteDifference(dt=0.05)
    for tick in range(200):  # 10 s of 50 ms control ticks, feedback switching
        i1, i2 = rng.uniform(-1.2, 1.2, 2), rng.uniform(-1.2, 1.2, 2)
        kw = {"hip2_vel": fd(np.clip(i2, -1, 1))} if mode is AssistSource.LEARNED else {}
        s = sim.advance(50, i1, i2, H if tick % 3 else NH, **kw)
        for name in FIELDS:
            assert np.all(np.isfinite(getattr(s, name))), name
        assert np.all(np.abs(sim.state_vector[[NIP, HIP1, HIP2]]) <= 1.0)
        assert np.hypot(*s.f_d1) <= 9.0 + 1e-9 and np.hypot(*s.f_d2) <= 9.0 + 1e-9


def test_bad_parameters_name_the_field() -> None:
    with pytest.raises(InputError, match="hand.stiffness"):
        HandParams(stiffness=-1.0)
    with pytest.raises(InputError, match="device.mass"):
        DeviceParams(mass=0.0)
    with pytest.raises(InputError, match="intent2"):
        CoupledHaptics().step((0, 0), None, H)
    with pytest.raises(TypeError, match="assistant"):
        CoupledHaptics(assistant="policy")  # type: ignore[arg-type]


def test_assistant_grip_multi_step_equals_single_steps_and_relaxed_hand_lets_go() -> None:
    """A relaxed assistant hand (grip → 0) lets the rendered force carry the device to the NIP."""
    fb = Feedback.HAPTIC
    fast, slow = CoupledHaptics(), CoupledHaptics()
    for grip in (0.35, 1.0, 0.0):
        a = fast.advance(40, (0.7, -0.2), (0.0, 0.0), fb, assistant_grip=grip)
        for _ in range(40):
            b = slow.step((0.7, -0.2), (0.0, 0.0), fb, assistant_grip=grip)
        np.testing.assert_allclose(fast.state_vector, slow.state_vector, atol=1e-12)
        np.testing.assert_allclose(a.f_h2n, b.f_h2n, atol=1e-12)
    relaxed = CoupledHaptics()
    for _ in range(200):
        relaxed.advance(50, (0.8, 0.0), (0.0, 0.0), fb, assistant_grip=0.0)
    held = CoupledHaptics()
    for _ in range(200):
        held.advance(50, (0.8, 0.0), (0.0, 0.0), fb, assistant_grip=1.0)
    # relaxed: HIP2 sits on the NIP, whose rest point is then HIP1 / 2 (user spring vs centring)
    np.testing.assert_allclose(relaxed.hip2, relaxed.nip, atol=1e-3)
    np.testing.assert_allclose(relaxed.nip[0], relaxed.hip1[0] / 2, atol=3e-3)
    assert held.nip[0] < relaxed.nip[0]  # a hand held at centre brakes the chair


def test_grip_outside_unit_interval_is_rejected() -> None:
    with pytest.raises(InputError, match="assistant_grip"):
        CoupledHaptics().step((0, 0), (0, 0), Feedback.HAPTIC, assistant_grip=1.5)
