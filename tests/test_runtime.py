"""The chair runtime on loopback: deadline loops, watchdogs, E-stop, floods, ACL, services.

Timing claims are checked on the runtime's own clock (its recorded event time minus its recorded
input time), never against the test's wall clock.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.modes import AssistSource
from tandem.chair_runtime.policy import load_model
from tandem.chair_runtime.periodic import PeriodStats, run_periodic
from tandem.chair_runtime.runtime import SIM_ASSISTANT, ChairRuntime, RuntimeConfig, SafetyEvent
from tandem.chair_runtime.session import SessionConfig
from tandem.chair_runtime.transport import ConsoleLink, QueryTimeout, TransportConfig, TransportError, free_tcp_port
from tandem.common.errors import InputError
from tandem.console.cli import main
from tests.helpers import until as _until, ask as _ask
from tests.test_train_cli import N_LAP_SAMPLES, tiny_session

CHAIR = f"rt-{os.getpid()}"  # unique: other test runs on this machine use their own chairs
USERS = {"ot1": ("assist-pw", "assistant"), "rs1": ("view-pw", "viewer")}
LOOP_MARGIN_S = 0.05  # scheduling slack of the 1 kHz loop on a loaded two-core machine


def _config(tmp_path: Path, **kw) -> RuntimeConfig:
    return RuntimeConfig(session=SessionConfig(laps=1000, assist="human"), camera=False, localise=False,
                         recordings_dir=tmp_path, **kw)


def _event_after(rt: ChairRuntime, kind: str, after: float, timeout_s: float = 3.0) -> SafetyEvent:
    found: list[SafetyEvent] = []

    def seen() -> bool:
        found[:] = [e for e in list(rt.events) if e.kind == kind and e.t > after]
        return bool(found)

    assert _until(seen, timeout_s), f"no {kind} event after t = {after:.3f}: {list(rt.events)[-5:]}"
    return found[0]


class _Stream:
    """A device publishing at ``rate_hz`` on its own thread until stopped (a console or user rig)."""

    def __init__(self, console: ConsoleLink, name: str, make: Callable[[int], p.Message], rate_hz: float = 50.0):
        self._stop = threading.Event()
        self.sent = 0

        def loop() -> None:
            while not self._stop.is_set():
                self.sent += 1
                console.publish(name, make(self.sent))
                time.sleep(1.0 / rate_hz)

        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()

    def stop(self) -> None:  # the console is killed: nothing more is sent
        self._stop.set()
        self._thread.join(2.0)


@pytest.fixture
def port() -> int:
    return free_tcp_port()


@pytest.fixture
def runtime(port: int, tmp_path: Path) -> Iterator[ChairRuntime]:
    with ChairRuntime(_config(tmp_path), TransportConfig.loopback(CHAIR, listen_port=port)) as rt:
        yield rt


@pytest.fixture
def console(runtime: ChairRuntime, port: int) -> Iterator[ConsoleLink]:
    with ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port)) as link:
        assert link.wait_for_chair(timeout_s=5.0)
        yield link


def _assist(seq: int, sender: str = "ot1", hip=(0.6, 0.3)) -> p.AssistantInput:
    return p.AssistantInput(t=0.0, sender=sender, session=1, seq=seq, hip=list(hip), hip_vel=[0.0, 0.0])


# --- deadline loops -----------------------------------------------------------------------------


def test_period_stats_are_the_interval_error() -> None:
    stats = PeriodStats(0.001)
    for t in (0.0, 0.001, 0.0025, 0.0035):  # intervals 1.0, 1.5, 1.0 ms → errors 0, 0.5, 0 ms
        stats.wake(t)
    p50, p99 = stats.percentiles()
    assert p50 == pytest.approx(0.0, abs=1e-12)
    assert p99 == pytest.approx(np.percentile([0.0, 0.0005, 0.0], 99))
    stats.skipped(3)  # a gap is not a period: the next wake starts a new interval
    stats.wake(0.01)
    assert stats.overruns == 3 and stats.samples == 3 and stats.ticks == 5


def test_a_loop_that_falls_behind_skips_deadlines_instead_of_bursting() -> None:
    stop, stats, calls = threading.Event(), PeriodStats(0.01), []

    def step(now: float) -> None:
        calls.append(now)
        if len(calls) == 2:
            time.sleep(0.045)  # 4.5 periods late
        if len(calls) == 6:
            stop.set()

    run_periodic(0.01, step, stop, stats)
    assert stats.overruns >= 3
    assert min(np.diff(calls[2:])) > 0.005  # no burst of back-to-back catch-up calls


# --- safety ---------------------------------------------------------------------------------------


def test_killing_the_console_mid_drive_releases_the_assistant_within_200_ms(runtime: ChairRuntime,
                                                                            console: ConsoleLink) -> None:
    assert runtime.status().controller == SIM_ASSISTANT
    _event_after(runtime, "assistant_engaged", 0.0)  # the simulated assistant at start-up
    asked = runtime.now()
    reply = _ask(console, "takeover", p.TakeOverRequest(sender="ot1"))
    assert reply.ok and reply.reason == "ot1 took over from sim-assistant", reply
    assert runtime.status().controller == "ot1"
    stream = _Stream(console, "assistant_input", _assist)
    engaged = _event_after(runtime, "assistant_engaged", asked)
    assert engaged.controller == "ot1"
    assert _until(lambda: runtime.haptic_state is not None and runtime.haptic_state.hip2[0] > 0.3)  # HIP2 follows the pad
    time.sleep(0.3)
    stream.stop()  # the console dies: its input stops
    killed = runtime.now()
    last = runtime.last_assistant_input_t
    released = _event_after(runtime, "assistant_released", last)
    timeout = runtime.config.assistant_timeout_s
    assert timeout < released.t - last <= timeout + LOOP_MARGIN_S, (released, last)
    assert released.t - killed <= 0.2, (released, killed)  # the bound, from the death
    assert "stale" in released.reason
    assert runtime.health().assistant_released and runtime.health().counters["assistant_timeouts"] >= 1
    assert runtime.status().controller == "ot1"  # released, not handed back: no silent take-over


def test_in_assist_learned_a_console_in_control_supervises_and_takes_over_with_its_inputs(
        runtime: ChairRuntime, console: ConsoleLink) -> None:
    """The policy drives HIP₂ until the controller's device moves (taken over, at 1 kHz), and
    again once her inputs stop (given back: released, so the policy resumes — not "nobody")."""
    from tandem.chair_runtime.modes import Hip2Source
    from tests.test_interventions import Reckless

    runtime.policy = Reckless()  # full speed ahead: easy to tell from her (0.6, 0.3)
    assert runtime.set_mode(AssistSource.LEARNED, p.Feedback.HAPTIC).ok
    assert _until(lambda: runtime.plan.source is Hip2Source.POLICY)  # the simulated assistant does not supervise
    assert _ask(console, "takeover", p.TakeOverRequest(sender="ot1")).ok
    stream = _Stream(console, "assistant_input", _assist)
    try:
        assert _until(lambda: runtime.plan.source is Hip2Source.TAKEN_OVER)
        assert _until(lambda: np.allclose(runtime.haptic_inputs[1], [0.6, 0.3]))
        assert _until(lambda: runtime.haptic_mode is AssistSource.HUMAN)  # her device in her hand, as in assist human
        assert _until(lambda: runtime.haptic_state is not None
                      and np.allclose(runtime.haptic_state.hip2, [0.6, 0.3], atol=0.1))
    finally:
        stream.stop()
    assert _until(lambda: runtime.plan.source is Hip2Source.SUPERVISED)  # she let go; still in control
    assert _until(lambda: np.allclose(runtime.haptic_inputs[1], [1.0, 0.0]))
    assert _until(lambda: runtime.haptic_mode is AssistSource.LEARNED)
    assert runtime.control.takeovers == 1
    assert _ask(console, "release", p.ReleaseRequest(sender="ot1")).ok
    assert _until(lambda: runtime.plan.source is Hip2Source.POLICY)


def test_user_input_stale_stops_the_chair_within_100_ms(port: int, tmp_path: Path) -> None:
    with ChairRuntime(_config(tmp_path, user_input="network"), TransportConfig.loopback(CHAIR, listen_port=port)) as rt, \
            ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port)) as user:
        assert user.wait_for_chair(timeout_s=5.0)
        assert rt.health().chair_stopped  # never fed: a chair must not move on an input it has not seen
        stream = _Stream(user, "user_input",
                         lambda s: p.UserInput(t=0.0, sender="rig", session=1, seq=s, hip=[0.9, 0.0], hip_vel=[0.0, 0.0]),
                         rate_hz=100.0)
        _event_after(rt, "chair_moving", 0.0)
        assert _until(lambda: rt.command[0] > 0.0)  # the NIP follows the user past the dead-band
        stream.stop()  # the user's device dies
        killed = rt.now()
        last = rt.last_user_input_t
        stopped = _event_after(rt, "chair_stopped", last)
        timeout = rt.config.user_timeout_s
        assert timeout < stopped.t - last <= timeout + LOOP_MARGIN_S, (stopped, last)
        assert stopped.t - killed <= 0.1, (stopped, killed)
        assert _until(lambda: not rt.command.any())


def test_a_huge_seq_is_refused_and_a_restarted_user_device_drives_again(port: int, tmp_path: Path) -> None:
    with ChairRuntime(_config(tmp_path, user_input="network"), TransportConfig.loopback(CHAIR, listen_port=port)) as rt, \
            ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port)) as user:
        assert user.wait_for_chair(timeout_s=5.0)

        def device(session: int, first_seq: int) -> _Stream:
            return _Stream(user, "user_input", lambda s: p.UserInput(t=0.0, sender="rig", session=session,
                                                                      seq=first_seq + s, hip=[0.9, 0.0],
                                                                      hip_vel=[0.0, 0.0]), rate_hz=100.0)

        stream = device(session=11, first_seq=10_000)  # a device that has been running for a while
        _event_after(rt, "chair_moving", 0.0)
        wild = p.encode(p.UserInput(t=0.0, sender="rig", session=1, seq=0, hip=[0.9, 0.0], hip_vel=[0.0, 0.0]))
        user.session.put(user.key("user_input", "rig"), wild.replace(b'"seq":0', b'"seq":%d' % 2**62),
                         congestion_control=zenoh.CongestionControl.BLOCK)
        assert _until(lambda: rt.link.rejected["user_input"] == 1)  # refused by the schema, not remembered
        accepted = rt.safety.counters["user_accepted"]
        assert _until(lambda: rt.safety.counters["user_accepted"] > accepted + 5)
        stream.stop()  # the device process dies…
        stopped = _event_after(rt, "chair_stopped", rt.last_user_input_t)
        stream = device(session=12, first_seq=0)  # …and is restarted: a new session, seq from 1 again
        try:
            moving = _event_after(rt, "chair_moving", stopped.t)
            assert moving.t > stopped.t and rt.safety.counters.get("user_out_of_order", 0) == 0
        finally:
            stream.stop()


def test_a_chair_bound_to_its_user_device_takes_hip1_from_nobody_else(port: int, tmp_path: Path) -> None:
    config = _config(tmp_path, user_input="network", user_sender="rig")
    with ChairRuntime(config, TransportConfig.loopback(CHAIR, listen_port=port)) as rt, \
            ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port)) as other:
        assert other.wait_for_chair(timeout_s=5.0)

        def user(sender: str):
            return lambda s: p.UserInput(t=0.0, sender=sender, session=3, seq=s, hip=[0.9, 0.0], hip_vel=[0.0, 0.0])

        intruder = _Stream(other, "user_input", user("intruder"), rate_hz=100.0)
        try:
            assert _until(lambda: rt.safety.counters["user_rejected"] > 10)
            assert rt.health().chair_stopped and "no user input yet" in rt.health().reason
            assert "user_accepted" not in rt.safety.counters
        finally:
            intruder.stop()
        device = _Stream(other, "user_input", user("rig"), rate_hz=100.0)
        try:
            _event_after(rt, "chair_moving", 0.0)
        finally:
            device.stop()
    with pytest.raises(InputError, match="user_input='network'"):
        _config(tmp_path, user_sender="rig")


def test_an_explicit_release_lets_go_of_hip2_at_once_and_only_for_the_controller(runtime: ChairRuntime,
                                                                                 console: ConsoleLink) -> None:
    took = runtime.now()
    assert _ask(console, "takeover", p.TakeOverRequest(sender="ot1")).ok
    stream = _Stream(console, "assistant_input", _assist)
    engaged = _event_after(runtime, "assistant_engaged", took)  # ot1's first input, not an earlier engagement
    try:
        assert engaged.controller == "ot1", engaged
        refused = _ask(console, "release", p.ReleaseRequest(sender="intruder"))
        assert not refused.ok and "not in control" in refused.reason and runtime.status().controller == "ot1"
        asked = runtime.now()
        reply = _ask(console, "release", p.ReleaseRequest(sender="ot1"))
        assert reply.ok, reply
        released = _event_after(runtime, "assistant_released", max(asked, engaged.t))
        assert released.t - asked < runtime.config.assistant_timeout_s  # not the watchdog: the request
        assert runtime.status().controller == ""
        time.sleep(0.1)
        assert runtime.health().assistant_released  # its inputs no longer drive HIP2
    finally:
        stream.stop()


def test_estop_latches_until_an_explicit_reset(runtime: ChairRuntime, console: ConsoleLink) -> None:
    assert _until(lambda: runtime.health().estop, send=lambda: console.publish("estop", p.EStop(sender="ot1", reason="test")))
    assert runtime.health().chair_stopped and "e-stop by ot1: test" in runtime.health().reason
    assert _until(lambda: not runtime.command.any())
    time.sleep(0.1)
    assert runtime.health().estop  # latched
    assert _until(lambda: not runtime.health().estop,
                  send=lambda: console.publish("estop", p.EStop(sender="ot1", engaged=False)))


def test_10000_malformed_messages_on_every_command_key_leave_the_chair_running(runtime: ChairRuntime,
                                                                              console: ConsoleLink) -> None:
    rng = np.random.default_rng(7)
    good = {"assistant_input": _assist(1), "estop": p.EStop(sender="ot1", engaged=False),
            "user_input": p.UserInput(t=0.0, sender="ot1", session=1, seq=1, hip=[0.0, 0.0], hip_vel=[0.0, 0.0])}
    for name, msg in good.items():  # the chair's subscribers are known before the flood
        assert _until(lambda: runtime.link.received[name] > 0, send=lambda: console.publish(name, msg))
    valid = json.loads(p.encode(good["assistant_input"]))
    n = 10_000
    for name in good:
        k = console.key(name, "ot1")
        for i in range(n):
            if i % 3 == 0:
                payload = rng.integers(0, 256, 1 + i % 50, dtype=np.uint8).tobytes()
            elif i % 3 == 1:  # out of range / non-finite values
                payload = json.dumps(dict(valid, data=dict(valid["data"], hip=[[2.0, 1e999, -3.0][i % 3], 0.0]))).encode()
            else:  # right envelope, wrong schema for the key, or truncated
                payload = p.encode(p.StatusRequest()) if i % 2 else p.encode(good["estop"])[:-3]
            console.session.put(k, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    seq0, ticks0 = runtime.state_seq, runtime.haptic_stats.ticks
    for name, msg in good.items():  # a good message after the flood: once it lands, so has the flood
        before = runtime.link.received[name]
        assert _until(lambda: runtime.link.received[name] > before, timeout_s=20.0,
                      send=lambda: console.publish(name, msg))
    counters = runtime.health().counters
    for name in good:  # each refused, or dropped unread when the flood outran the key's intake
        dropped = runtime.link.dropped.get(name, 0)
        assert runtime.link.rejected[name] + dropped == n, (name, runtime.link.last_rejection.get(name))
        assert counters[f"rejected_{name}"] + counters.get(f"dropped_{name}", 0) == n
    assert runtime.running
    assert _until(lambda: runtime.state_seq > seq0 + 5 and runtime.haptic_stats.ticks > ticks0 + 100)
    assert not runtime.health().estop


def test_without_credentials_a_session_cannot_move_the_chair(port: int, tmp_path: Path) -> None:
    transport = TransportConfig.loopback(CHAIR, listen_port=port, users=USERS)
    with ChairRuntime(_config(tmp_path), transport) as rt:
        def console(user: str | None, password: str | None) -> ConsoleLink:
            return ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port, user=user, password=password))

        with console(None, None) as anon:
            assert not anon.wait_for_chair(timeout_s=1.0)
            with pytest.raises(QueryTimeout):
                anon.query("takeover", p.TakeOverRequest(sender="anon"), timeout_s=0.3)
            for seq in range(1, 30):
                anon.publish("assistant_input", _assist(seq, "anon"))
                anon.publish("estop", p.EStop(sender="anon"))
        with console("rs1", "view-pw") as viewer:  # watches, cannot command
            assert viewer.wait_for_chair(timeout_s=5.0)
            assert _ask(viewer, "status", p.StatusRequest(sender="rs1")).controller == SIM_ASSISTANT
            with pytest.raises(QueryTimeout):
                viewer.query("takeover", p.TakeOverRequest(sender="rs1"), timeout_s=0.3)
            for seq in range(1, 30):
                viewer.publish("estop", p.EStop(sender="rs1"))
        time.sleep(0.2)
        assert rt.status().controller == SIM_ASSISTANT and not rt.health().estop
        assert rt.link.received["assistant_input"] == 0 and rt.link.received["estop"] == 0
        with console("ot1", "assist-pw") as assistant:
            assert assistant.wait_for_chair(timeout_s=5.0)
            assert _ask(assistant, "takeover", p.TakeOverRequest(sender="ot1")).controller == "ot1"
            assert _until(lambda: rt.safety.counters["assistant_accepted"] > 0 and rt.link.received["assistant_input"] > 0,
                          send=lambda: assistant.publish("assistant_input", _assist(rt.link.received["assistant_input"] + 100)))


def test_a_second_assistant_account_cannot_move_the_chair_or_change_it_while_another_is_in_control(
        port: int, tmp_path: Path) -> None:
    """The issue's attack: two assistant accounts; ot2 tries everything while ot1 drives."""
    users = {"ot1": ("pw1", "assistant"), "ot2": ("pw2", "assistant")}
    transport = TransportConfig.loopback(CHAIR, listen_port=port, users=users)

    def account(user: str, password: str) -> ConsoleLink:
        return ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port, user=user, password=password))

    with ChairRuntime(_config(tmp_path), transport) as rt, account("ot1", "pw1") as ot1, \
            account("ot2", "pw2") as ot2:
        # subscribed now, long before the forced take-over: a subscription declared just before
        # a put can miss it while the declaration is still on its way (under load, it did)
        transitions: list[p.SafetyTransition] = []
        ot1.subscribe("safety", transitions.append)
        assert ot1.wait_for_chair(timeout_s=5.0) and ot2.wait_for_chair(timeout_s=5.0)
        assert _ask(ot1, "takeover", p.TakeOverRequest(sender="ot1")).controller == "ot1"
        stream = _Stream(ot1, "assistant_input", lambda s: _assist(s, "ot1", hip=(0.6, 0.3)))
        try:
            assert _until(lambda: rt.safety.counters["assistant_accepted"] > 5)
            attack = (-0.9, -0.98)
            # control and what the chair does: refused, whatever ot2 asks for
            refused = _ask(ot2, "takeover", p.TakeOverRequest(sender="ot2"))
            assert not refused.ok and refused.controller == "ot1" and "forcing" in refused.reason
            for name, request in (
                    ("mode", p.ModeRequest(sender="ot2", assist=p.AssistSource.NONE, feedback=p.Feedback.NONE)),
                    ("recording", p.RecordingRequest(sender="ot2", action="start")),
                    ("train", p.TrainRequest(sender="ot2", recording="last")),
                    ("initial_pose", p.InitialPoseRequest(sender="ot2", pose=[1.0, 1.0, 0.0])),
                    ("release", p.ReleaseRequest(sender="ot2"))):
                reply = _ask(ot2, name, request)
                assert not reply.ok and "ot1" in reply.reason, (name, reply)
            status = rt.status()
            assert status.controller == "ot1" and status.assist is p.AssistSource.HUMAN and not status.recording
            # HIP2: as itself it is not the controller; as ot1 its link refuses, the ACL drops ot1's
            # key, and ot1 in the body of its own key is forged
            with pytest.raises(TransportError, match="not this link's user"):
                ot2.publish("assistant_input", _assist(1, "ot1", hip=attack))
            rejected = rt.safety.counters["assistant_rejected"]
            for seq in range(1, 20):
                for key_sender, body_sender in (("ot1", "ot1"), ("ot2", "ot1"), (None, "ot1")):
                    ot2.session.put(ot2.key("assistant_input", key_sender),
                                    p.encode(_assist(10**9 + seq, body_sender, hip=attack)),
                                    congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME)
            # ot2's own input last: once it is refused, everything ot2 sent before it has landed
            assert _until(lambda: rt.safety.counters["assistant_rejected"] > rejected,
                          send=lambda: ot2.publish("assistant_input", _assist(1, "ot2", hip=attack)))
            assert rt.link.forged["assistant_input"] == 19
            assert rt.health().counters["forged_assistant_input"] == 19
            accepted = rt.safety.counters["assistant_accepted"]
            assert _until(lambda: rt.safety.counters["assistant_accepted"] > accepted + 5)  # ot1 still drives
            assert rt.safety.counters.get("assistant_out_of_order", 0) == 0
            np.testing.assert_allclose(rt.remote_hip, [0.6, 0.3])
            assert _until(lambda: rt.haptic_state is not None and rt.haptic_state.hip2[0] > 0.3)
            # anyone may stop the chair; only the controller starts it again
            assert _until(lambda: rt.health().estop, send=lambda: ot2.publish("estop", p.EStop(sender="ot2")))
            assert _until(lambda: rt.safety.counters["estop_resets_refused"] > 0,
                          send=lambda: ot2.publish("estop", p.EStop(sender="ot2", engaged=False)))
            assert rt.health().estop
            assert _until(lambda: not rt.health().estop,
                          send=lambda: ot1.publish("estop", p.EStop(sender="ot1", engaged=False)))
            # the explicit override: forced, logged as a safety event, counted, and sent on the safety key
            forced = _ask(ot2, "takeover", p.TakeOverRequest(sender="ot2", force=True))
            assert forced.ok and forced.controller == "ot2" and "forced a take-over from ot1" in forced.reason
            assert [e.reason for e in rt.events if e.kind == "takeover_forced"] == ["ot2 forced a take-over from ot1"]
            assert rt.health().counters["takeovers_forced"] == 1
            assert _until(lambda: any(m.kind == "takeover_forced" and m.controller == "ot2" for m in transitions))
        finally:
            stream.stop()


# --- services ---------------------------------------------------------------------------------------


def test_map_mode_and_status_services(runtime: ChairRuntime, console: ConsoleLink) -> None:
    grid = _ask(console, "map", p.MapRequest()).to_grid()
    np.testing.assert_array_equal(grid.cells, runtime.grid.cells)
    assert grid.resolution == runtime.grid.resolution
    learned = p.ModeRequest(sender="ot1", assist=p.AssistSource.LEARNED, feedback=p.Feedback.HAPTIC)
    refused = _ask(console, "mode", learned)
    assert not refused.ok and "train" in refused.reason and refused.assist is p.AssistSource.HUMAN
    none = _ask(console, "mode", p.ModeRequest(sender="ot1", assist=p.AssistSource.NONE, feedback=p.Feedback.NONE))
    assert none.ok and none.assist is p.AssistSource.NONE and none.feedback is p.Feedback.NONE
    assert _until(lambda: runtime.haptic_mode is AssistSource.NONE)  # applied by the haptic process
    assert _until(lambda: not runtime.haptic_state.hip2.any())  # no assistant: HIP2 held at 0


def test_record_a_demonstration_train_and_switch_to_learned(runtime: ChairRuntime, console: ConsoleLink,
                                                            tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    started = _ask(console, "recording", p.RecordingRequest(sender="ot1", action="start", label="demo 1"))
    assert started.ok and started.recording
    time.sleep(1.5)
    stopped = _ask(console, "recording", p.RecordingRequest(sender="ot1", action="stop"))
    assert stopped.ok and not stopped.recording and runtime.last_recording.is_file()
    assert not _ask(console, "train", p.TrainRequest(sender="ot1", recording="../../etc/passwd")).ok
    # 1.5 s holds no completed lap: refused, as `tandem train` refuses it, in one status line
    assert _ask(console, "train", p.TrainRequest(sender="ot1", recording="last")).ok
    assert not runtime.wait_trained(timeout_s=20.0)
    refused = _ask(console, "status", p.StatusRequest()).reason
    assert refused == f"training failed: {runtime.last_recording}: no completed lap in the session; " \
                      "a demonstration uses lap windows"
    # an unassisted session: the status carries the very message `tandem train` prints
    tiny_session(tmp_path / "none.mcap", seed=2, assist="none")
    assert _ask(console, "train", p.TrainRequest(sender="ot1", recording="none.mcap")).ok
    assert not runtime.wait_trained(timeout_s=20.0)
    assert main(["train", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "none.npz")]) == 2
    cli_refusal = capsys.readouterr().err.strip().splitlines()[-1].removeprefix("tandem train: error: ")
    assert "assist is 'none'" in cli_refusal
    assert _ask(console, "status", p.StatusRequest()).reason == f"training failed: {cli_refusal}"
    # a demonstration with two assisted laps, dropped into the chair's recordings
    tiny_session(tmp_path / "demo.mcap", seed=0)
    assert _ask(console, "train", p.TrainRequest(sender="ot1", recording="demo.mcap")).ok
    assert runtime.wait_trained(timeout_s=60.0), runtime.training_status
    saved = tmp_path / "demo.model.npz"
    assert _ask(console, "status", p.StatusRequest()).reason == (
        f"trained on {N_LAP_SAMPLES} samples of 2 assisted lap(s) of demo.mcap; model saved to {saved}; "
        "assist learned is available")
    assert load_model(saved).gp.X_train_.shape[0] == N_LAP_SAMPLES
    learned = _ask(console, "mode", p.ModeRequest(sender="ot1", assist=p.AssistSource.LEARNED, feedback=p.Feedback.HAPTIC))
    assert learned.ok and learned.assist is p.AssistSource.LEARNED
    assert _until(lambda: runtime.haptic_mode is AssistSource.LEARNED)


def test_localisation_runs_on_its_own_thread_and_a_slow_update_never_holds_the_chair_loop(port: int,
                                                                                         tmp_path: Path) -> None:
    """AMCL (5–30 ms an update) must not sit in the 40 Hz I/O step: it runs on ``tandem-localise``
    and takes the newest scan, so an update slower than the scans skips scans, never queues them."""
    with ChairRuntime(_config(tmp_path), TransportConfig.loopback(CHAIR, listen_port=port)) as rt:
        class SlowLocaliser:
            def __init__(self) -> None:
                self.threads: set[str] = set()
                self.updates = 0

            def update(self, t, scan, *, odom_pose, imu_yaw_rate):
                self.threads.add(threading.current_thread().name)
                self.updates += 1
                time.sleep(0.35)  # over three scans' worth
                return np.asarray(odom_pose, dtype=float)

            estimate = None  # no AMCL estimate to judge: the health says lost
            health = p.LocalisationHealth.LOST

            def display_particles(self):
                return None

            def set_initial_pose(self, *_):
                pass

        slow = rt.localiser = SlowLocaliser()
        steps0 = rt.control_stats.ticks
        time.sleep(1.5)
        assert slow.threads == {"tandem-localise"}
        assert 1 <= slow.updates <= 6  # the newest scan each time: ~15 scans arrived meanwhile
        assert rt.control_stats.ticks - steps0 > 30  # the I/O loop went on at its rate (~60 in 1.5 s)
        assert rt.estimate is not None and rt.running
