"""The live chair runs the code the study measures: the runtime, stepped in lockstep on an injected
clock, records the same session as ``tandem sim`` with the same seed and options — bit for bit.

Both drive :class:`~chair_runtime.control.ControlStep` on the simulated lab through the
``ChairIO`` seam; only the schedulers differ (simulated time vs. the runtime's loops), and here the
runtime's loops are replaced by :meth:`ChairRuntime.step` in the simulator's order.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.control import PHYSICS_DT
from tandem.chair_runtime.modes import AssistSource, Feedback
from tandem.chair_runtime.policy.features import FeatureOptions
from tandem.chair_runtime.policy.training import demonstration, train_policy
from tandem.chair_runtime.recording import SessionLog, read_session
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.chair_runtime.transport import TransportConfig, free_tcp_port

HAPTICS = ("t", "hip1", "hip2", "nip", "nip_vel", "f_h1n", "f_h2n", "command", "user_intent", "assistant_intent",
           "limit_scale", "hip2_source")
CHAIR = ("t", "pose", "odom_pose", "velocity", "imu_yaw_rate", "collisions", "clearance_m")


class ManualClock:
    """The runtime's clock, advanced by the test one I/O period per step."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _lockstep(config: SessionConfig, tmp_path: Path, *, policy=None, localise: bool) -> SessionLog:
    clock = ManualClock()
    start = replace(config, assist="human") if policy is not None else config  # a chair starts unassisted or human
    rc = RuntimeConfig(session=start, camera=False, localise=localise, recordings_dir=tmp_path / "live")
    transport = TransportConfig.loopback(f"lockstep-{os.getpid()}", listen_port=free_tcp_port())
    with ChairRuntime(rc, transport, clock=clock, lockstep=True) as rt:
        if policy is not None:
            rt.policy = policy
            assert rt.set_mode(AssistSource.LEARNED, Feedback(config.feedback)).ok
        assert rt.start_recording("lockstep").ok
        while rt.laps < config.laps and clock.t < 100.0 + config.max_lap_time_s:
            rt.step()
            clock.t += PHYSICS_DT
        assert rt.stop_recording().ok
        assert rt.health().counters.get("loop_errors_chair", 0) == 0
        path = rt.last_recording
    return read_session(path)


def _assert_same(live: SessionLog, sim: SessionLog) -> None:
    assert len(sim.laps) == 1 and [(e.t, e.lap_time_s, e.collisions) for e in live.laps] == \
        [(e.t, e.lap_time_s, e.collisions) for e in sim.laps]
    for name in HAPTICS:
        np.testing.assert_array_equal(live.haptics[name], sim.haptics[name], err_msg=f"haptics.{name}")
    for name in CHAIR:
        np.testing.assert_array_equal(live.chair[name], sim.chair[name], err_msg=f"chair.{name}")
    assert [s.stamp for s in live.scans] == [s.stamp for s in sim.scans]
    for a, b in zip(live.scans, sim.scans):
        np.testing.assert_array_equal(a.ranges, b.ranges)
    for topic, (t, poses) in sim.poses.items():
        lt, lposes = live.poses[topic]
        np.testing.assert_array_equal(lt, t, err_msg=topic)
        np.testing.assert_array_equal(lposes, poses, err_msg=topic)


@pytest.mark.slow
def test_live_runtime_in_lockstep_records_the_same_session_as_tandem_sim(tmp_path: Path) -> None:
    config = SessionConfig(laps=1, assist="human", subject=2, seed=3, localise="known")
    run_session(config, out=tmp_path / "sim.mcap")
    sim = read_session(tmp_path / "sim.mcap")
    live = _lockstep(config, tmp_path, localise=True)
    assert "/amcl_pose" in live.poses or any("amcl" in k for k in live.poses)
    _assert_same(live, sim)


@pytest.mark.slow
@pytest.mark.parametrize("supervised", [False, True], ids=["alone", "supervised"])
def test_lockstep_equivalence_holds_for_the_learned_policy(tmp_path: Path, supervised: bool) -> None:
    """Supervised, the live chair's simulated assistant takes over exactly where the study's does."""
    demo = SessionConfig(laps=1, assist="human", subject=0, seed=1)
    run_session(demo, out=tmp_path / "demo.mcap")
    demo_set = demonstration([read_session(tmp_path / "demo.mcap")], FeatureOptions(), every=4)
    policy_sim, policy_live = train_policy(demo_set, n_starts=1), train_policy(demo_set, n_starts=1)
    config = SessionConfig(laps=1, assist="learned", subject=0, seed=2, feedback="none", supervised=supervised)
    run_session(config, out=tmp_path / "sim.mcap", policy=policy_sim)
    sim = read_session(tmp_path / "sim.mcap")
    live = _lockstep(config, tmp_path, policy=policy_live, localise=False)
    _assert_same(live, sim)
    assert np.abs(sim.haptics["hip2"]).max() > 0.05  # the policy did drive HIP₂
    sources = set(sim.haptics["hip2_source"])
    assert sources == ({"supervised", "taken_over"} if supervised else {"policy"})


@pytest.mark.slow
def test_lockstep_equivalence_holds_with_the_safety_layer_acting(tmp_path: Path) -> None:
    """The layer is part of the one control step: the live chair limits exactly as the study does."""
    config = SessionConfig(laps=1, assist="none", subject=8, seed=7, safety_layer=True)
    run_session(config, out=tmp_path / "sim.mcap")
    sim = read_session(tmp_path / "sim.mcap")
    assert (sim.haptics["limit_scale"] < 1.0).mean() > 0.01  # this lap drives the layer (1.6 % of ticks)
    live = _lockstep(config, tmp_path, localise=False)
    assert live.info.safety_layer
    _assert_same(live, sim)


def test_the_initial_pose_service_moves_a_running_localiser(tmp_path: Path) -> None:
    """The state said ``localised: true`` while ``initial_pose`` always refused ("no localiser
    running"). A console's pose estimate now reaches AMCL through the chair loop."""
    from tandem.chair_runtime import protocol as p
    from tandem.chair_runtime.transport import ConsoleLink
    from tests.helpers import ask

    clock = ManualClock()
    port = free_tcp_port()
    rc = RuntimeConfig(session=SessionConfig(laps=1, seed=4), camera=False, localise=True,
                       recordings_dir=tmp_path)
    with ChairRuntime(rc, TransportConfig.loopback(f"pose-{os.getpid()}", listen_port=port), clock=clock,
                      lockstep=True) as rt, \
            ConsoleLink(TransportConfig.loopback(f"pose-{os.getpid()}", connect_port=port)) as console:
        for _ in range(40):
            rt.step()
            clock.t += PHYSICS_DT
        assert rt.health().localised
        truth = rt.chair_io.reading().pose
        wrong = truth + np.array([1.0, 0.5, 0.0])  # a pose on the floor, where the chair is not
        reply = ask(console, "initial_pose", p.InitialPoseRequest(sender="ot1", pose=wrong.tolist(), std_xy=0.05,
                                                                  std_yaw=0.02))
        assert reply.ok, reply.reason
        for _ in range(4):  # the next scan applies it
            rt.step()
            clock.t += PHYSICS_DT
        assert np.linalg.norm(rt.estimate[:2] - wrong[:2]) < 0.3, "the estimate ignored the operator's pose"
