"""Safety supervisor rules with simulated times (no clocks)."""

from __future__ import annotations

import math

import pytest

from tandem.chair_runtime.safety import SafetySupervisor, SequenceGuard, TakeOver, Watchdog
from tandem.common.errors import InputError


def test_watchdog_is_stale_until_fed_and_after_the_timeout() -> None:
    dog = Watchdog(0.2)
    assert dog.stale(0.0) and math.isinf(dog.age(0.0))
    dog.feed(1.0)
    assert not dog.stale(1.2)  # exactly at the timeout is still fresh (> not >=)
    assert dog.stale(1.2001)
    dog.feed(0.5)  # a late packet does not rejuvenate it
    assert dog.age(1.1) == pytest.approx(0.1)
    with pytest.raises(InputError):
        Watchdog(0.0)


def _driving(t: float = 0.0) -> SafetySupervisor:
    """Both inputs fresh at ``t``; the rules are tested with round 200 / 100 ms timeouts."""
    sup = SafetySupervisor(assistant_timeout_s=0.2, user_timeout_s=0.1)
    sup.take_over("ot1", t)
    sup.accept_assistant("ot1", 0, t)
    sup.accept_user("user", 0, t)
    return sup


def test_default_timeouts_leave_room_for_a_source_period_within_the_200_and_100_ms_bounds() -> None:
    # a 50 Hz console dies up to 20 ms after its last input, a 100 Hz device up to 10 ms
    sup = SafetySupervisor()
    sup.take_over("ot1", 0.0)
    sup.accept_assistant("ot1", 0, 0.0)
    sup.accept_user("user", 0, 0.0)
    assert not sup.decide(0.079).chair_stopped
    assert sup.decide(0.081).chair_stopped
    sup.accept_user("user", 1, 0.1)
    assert not sup.decide(0.149).assistant_released
    assert sup.decide(0.151).assistant_released


def test_fresh_inputs_drive_and_nothing_is_restricted() -> None:
    d = _driving().decide(0.05)
    assert not d.assistant_released and not d.chair_stopped and d.reason == "" and d.controller == "ot1"


def test_assistant_stale_after_200_ms_releases_hip2_only() -> None:
    sup = _driving()
    seq = 0
    for k in range(1, 4):  # user keeps feeding every 50 ms
        seq += 1
        sup.accept_user("user", seq, 0.05 * k)
    assert not sup.decide(0.15).assistant_released
    d = sup.decide(0.201)
    assert d.assistant_released and not d.chair_stopped
    assert "assistant ot1 input stale (201 ms > 200 ms)" in d.reason
    assert d.counters["assistant_timeouts"] == 1
    sup.decide(0.202)
    assert sup.decide(0.203).counters["assistant_timeouts"] == 1  # counted once per episode


def test_user_stale_after_100_ms_stops_the_chair() -> None:
    sup = _driving()
    sup.accept_assistant("ot1", 1, 0.1)
    assert not sup.decide(0.1).chair_stopped
    d = sup.decide(0.1005)
    assert d.chair_stopped and not d.assistant_released and "user input stale" in d.reason
    sup.accept_user("user", 1, 0.11)
    assert not sup.decide(0.12).chair_stopped  # recovers once input returns


def test_estop_latches_until_explicit_reset() -> None:
    sup = _driving()
    sup.estop("rs1", "person ahead")
    for k in range(1, 5):  # fresh inputs do not clear it
        sup.accept_user("user", k, 0.01 * k)
        sup.accept_assistant("ot1", k, 0.01 * k)
        d = sup.decide(0.01 * k)
        assert d.chair_stopped and d.estop and d.reason.startswith("e-stop by rs1: person ahead")
    sup.reset_estop("ot1")
    d = sup.decide(0.04)
    assert not d.chair_stopped and not d.estop and d.counters["estop_resets"] == 1


def test_only_the_controller_drives_and_others_are_counted() -> None:
    sup = _driving()
    assert not sup.accept_assistant("intruder", 5, 0.01)
    assert not sup.accept_assistant("intruder", 6, 0.02)
    assert sup.decide(0.02).counters["assistant_rejected"] == 2
    # an explicit, forced take-over hands HIP2 over: the old controller is now rejected
    assert sup.take_over("ot2", 0.03, force=True) is TakeOver.FORCED
    d = sup.decide(0.03)
    assert d.controller == "ot2" and d.assistant_released and "no assistant ot2 input yet" in d.reason
    assert not sup.accept_assistant("ot1", 1, 0.04)
    assert sup.accept_assistant("ot2", 0, 0.04)
    d = sup.decide(0.05)
    assert not d.assistant_released and d.counters["assistant_rejected"] == 3 and d.counters["takeovers"] == 2


def test_no_controller_means_released() -> None:
    sup = SafetySupervisor()
    sup.accept_user("user", 0, 0.0)
    assert not sup.accept_assistant("ot1", 0, 0.0)
    d = sup.decide(0.01)
    assert d.assistant_released and not d.chair_stopped and d.reason == "no assistant in control"
    sup.take_over("ot1", 0.01)
    assert not sup.release("ot2") and sup.release("ot1") and sup.controller is None


def test_replayed_or_reordered_sequence_numbers_are_refused() -> None:
    sup = _driving()
    assert sup.accept_assistant("ot1", 3, 0.05)
    assert not sup.accept_assistant("ot1", 3, 0.19)  # replay must not keep the watchdog fresh
    assert not sup.accept_assistant("ot1", 2, 0.19)
    sup.accept_user("user", 1, 0.2)
    d = sup.decide(0.251)
    assert d.assistant_released and d.counters["assistant_out_of_order"] == 2


def test_decision_counters_are_a_snapshot() -> None:
    sup = _driving()
    d = sup.decide(0.0)
    sup.accept_assistant("nobody", 1, 0.0)
    assert "assistant_rejected" not in d.counters
    with pytest.raises(TypeError):
        d.counters["x"] = 1  # type: ignore[index]


def test_a_restarted_publisher_is_a_new_session_counting_from_zero() -> None:
    sup = _driving()
    assert sup.accept_assistant("ot1", 500, 0.01, session=7)
    assert not sup.accept_assistant("ot1", 0, 0.02, session=7)  # out of order within one session
    assert sup.accept_assistant("ot1", 0, 0.03, session=8)  # the same console, a new process: no take-over needed
    assert sup.accept_user("user", 1, 0.03, session=9)  # and a restarted user device
    assert sup.accept_user("user", 0, 0.04, session=10)
    assert not sup.decide(0.05).chair_stopped


def test_a_wild_sequence_number_spoils_only_its_own_session() -> None:
    sup = _driving()
    assert sup.accept_assistant("ot1", 2**52, 0.01, session=666)  # a bug, or anyone speaking as ot1
    for k in range(1, 5):  # ot1's own session is not locked out
        assert sup.accept_assistant("ot1", k, 0.01 * k, session=0)
    assert sup.decide(0.05).counters.get("assistant_out_of_order", 0) == 0


def test_sessions_remembered_per_sender_are_bounded() -> None:
    guard = SequenceGuard(sessions_per_sender=2)
    assert guard.accept("assistant", "ot1", 1, 10)
    assert guard.accept("assistant", "ot1", 2, 10) and guard.accept("assistant", "ot1", 1, 11)  # 1 used last
    assert guard.accept("assistant", "ot1", 3, 0)  # a third: session 2, least recently used, is forgotten
    assert not guard.accept("assistant", "ot1", 1, 11)  # 1 is still remembered
    assert guard.accept("assistant", "ot1", 2, 0)  # 2 starts afresh
    assert guard.accept("user", "ot1", 1, 0)  # streams apart


def test_a_second_assistant_cannot_take_over_from_the_controller_unless_it_forces() -> None:
    sup = _driving()
    assert sup.take_over("ot2", 0.01) is TakeOver.REFUSED
    assert sup.controller == "ot1" and sup.accept_assistant("ot1", 1, 0.02)
    assert not sup.accept_assistant("ot2", 1, 0.02)  # its inputs never drive HIP2
    assert not sup.decide(0.03).assistant_released
    for t in (0.3, 5.0):  # released by its watchdog, ot1 still holds control: it may be back any moment
        assert sup.decide(t).assistant_released and sup.take_over("ot2", t) is TakeOver.REFUSED
    assert sup.take_over("ot1", 5.0) is TakeOver.TAKEN  # the controller itself, e.g. its console restarted
    assert sup.take_over("ot2", 5.1, force=True) is TakeOver.FORCED and sup.controller == "ot2"
    c = sup.decide(5.1).counters
    assert c["takeovers_refused"] == 3 and c["takeovers_forced"] == 1
    assert not sup.release("ot1") and sup.release("ot2")
    assert sup.take_over("ot1", 5.2) is TakeOver.TAKEN  # nobody in control: no force needed


def test_anyone_may_take_over_from_a_yielding_controller() -> None:
    sup = SafetySupervisor(yielding=("sim-assistant",))
    sup.take_over("sim-assistant", 0.0)
    assert sup.refusal("ot1", "change the mode") == ""
    assert sup.take_over("ot1", 0.1) is TakeOver.TAKEN and sup.controller == "ot1"


def test_while_an_assistant_is_in_control_only_it_commands_the_chair() -> None:
    sup = _driving()
    assert sup.refusal("ot2", "change the mode") == "ot1 is in control: only ot1 may change the mode"
    assert sup.refusal("ot1", "change the mode") == ""
    sup.estop("ot2", "anyone may stop the chair")
    assert sup.estopped
    assert not sup.reset_estop("ot2") and sup.estopped  # but not start it again
    assert sup.reset_estop("ot1") and not sup.estopped
    c = sup.decide(0.0).counters
    assert c["commands_refused"] == 2 and c["estop_resets_refused"] == 1 and c["estop_resets"] == 1
    sup.release("ot1")
    assert sup.refusal("ot2", "change the mode") == ""  # nobody in control: anyone may
