"""The full chair runtime driving a ROS 2 chair through a fake zenoh-bridge-ros2dds on loopback.

The "bridge" is a Zenoh session playing the chair's ROS side: a differential-drive chair that
integrates the last cmd_vel it received and publishes, as rosbags CDR on the bridge's keys,
nav_msgs/Odometry and sensor_msgs/Imu at 50 Hz and two sensor_msgs/LaserScan at 10 Hz each. The
user is a HIP published over the network (``HipPublisher`` at 100 Hz), as on a real chair. Times
that matter are measured where they matter: when the Twist reaches the bridge.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.devices import BrowserPad, HipPublisher
from tandem.chair_runtime.ros2 import Ros2ChairIO, Ros2Topics, command_to_twist
from tandem.chair_runtime.recording import read_session
from tandem.chair_runtime.periodic import run_periodic
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig, SafetyEvent
from tandem.chair_runtime.session import SessionConfig
from tandem.chair_runtime.sim.chair import integrate_arc
from tandem.chair_runtime.transport import ConsoleLink, Latest, TransportConfig, free_tcp_port
from tandem.common.errors import InputError
from tandem.console.cli import main
from tests.helpers import ask, until
from tests.test_ros2 import MOUNTS, NS, TS, _session, beam_at, imu_cdr, odom_cdr, scan_cdr

CHAIR = f"ros2-rt-{os.getpid()}"
TOPICS = Ros2Topics(namespace=f"/{NS}", scans=("scan_front", "scan_back"), mounts=MOUNTS, v_max=1.2, w_max=0.8)
BRIDGE_DT = 0.02  # odometry and IMU at 50 Hz; each laser every 5th step (10 Hz), staggered
STALE_MARGIN_S = 0.15  # the stop decision after stale_after_s: loop periods and loopback delivery
DELIVERY_S = 0.3  # a Twist sent → at the bridge, on a shared two-core machine (load > 8 seen): ~25 ms idle


class FakeBridge:
    """zenoh-bridge-ros2dds with a chair behind it: CDR sensors out, cmd_vel in.

    ``on[topic] = False`` silences odometry or a laser (a driver that died); every Twist is kept with its
    arrival time, every odometry pose published is kept to compare with the chair's state."""

    def __init__(self, session) -> None:
        self.session = session
        self.pose = np.zeros(3)
        self.twist = (0.0, 0.0)
        self.twists: list[tuple[float, float, float]] = []  # (monotonic arrival, v, ω)
        self.poses: list[np.ndarray] = []
        self.on = {"odom": True, "scan_front": True, "scan_back": True}
        self.last_put: dict[str, float] = {}
        self._k = 0
        self._sub = session.declare_subscriber(f"{NS}/cmd_vel", self._on_twist)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=run_periodic, args=(BRIDGE_DT, self._step, self._stop), daemon=True)
        self._thread.start()

    def _on_twist(self, sample) -> None:
        msg = TS.deserialize_cdr(sample.payload.to_bytes(), "geometry_msgs/msg/Twist")
        self.twist = (float(msg.linear.x), float(msg.angular.z))
        self.twists.append((time.monotonic(), *self.twist))

    def put(self, topic: str, payload: bytes) -> None:
        self.session.put(f"{NS}/{topic}", payload)
        self.last_put[topic] = time.monotonic()

    def _step(self, _: float) -> None:
        self._k += 1
        t = 1000.0 + self._k * BRIDGE_DT  # the chair's ROS clock: not the runtime's
        v, w = self.twist
        self.pose = integrate_arc(self.pose, v, w, BRIDGE_DT)
        if self.on["odom"]:
            self.poses.append(self.pose.copy())
            self.put("odom", odom_cdr(t, *self.pose, v=v, w=w))
        self.put("imu", imu_cdr(t, w, yaw=None))
        for topic, phase, wall in (("scan_front", 0, 3.0), ("scan_back", 2, 2.0)):
            if self.on[topic] and self._k % 5 == phase:  # a wall 3 m ahead, something 2 m behind
                frame = "laser_front" if topic == "scan_front" else "laser_back"
                self.put(topic, scan_cdr(frame, t, beam_at({0: wall})))

    def twists_since(self, t: float) -> list[tuple[float, float, float]]:
        return [tw for tw in list(self.twists) if tw[0] > t]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sub.undeclare()


@dataclass
class Rig:
    bridge: FakeBridge
    runtime: ChairRuntime
    pad: BrowserPad
    state: Latest[p.ChairState]
    scan: Latest[p.CombinedScan]
    console: ConsoleLink


def _config(tmp_path: Path) -> RuntimeConfig:
    """A user watchdog of 0.25 s: on this loaded shared machine a 100 Hz publisher misses the
    default 80 ms now and then, and these tests are about the bridge's inputs, not the user's."""
    return RuntimeConfig(session=SessionConfig(laps=1000, assist="human"), camera=False, localise=False,
                         recordings_dir=tmp_path, user_input="network", user_timeout_s=0.25)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    bridge_ep, port = f"tcp/127.0.0.1:{free_tcp_port()}", free_tcp_port()
    transport = TransportConfig.loopback(CHAIR, listen_port=port)
    with _session(listen=[bridge_ep]) as bridge_session, _session(connect=[bridge_ep]) as io_session:
        bridge = FakeBridge(bridge_session)
        try:
            with Ros2ChairIO(io_session, TOPICS) as io, ChairRuntime(_config(tmp_path), transport, chair_io=io) as rt, \
                    ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port)) as user:
                assert user.wait_for_chair(timeout_s=5.0)
                state, scan = Latest[p.ChairState](), Latest[p.CombinedScan]()
                user.subscribe("state", state)
                user.subscribe("scan", scan)
                pad = BrowserPad("test-pad")
                with HipPublisher(user, pad, "user", sender="rig", rate_hz=100.0):
                    yield Rig(bridge, rt, pad, state, scan, user)
        finally:
            bridge.close()


def _push(rig: Rig, hip: tuple[float, float]) -> None:
    """Hold the pad at ``hip`` until the chair drives at a third of v_max or more (and turns, if asked)."""
    rig.pad.on_move(hip)
    turning = abs(hip[1]) >= TOPICS.deadband
    assert until(lambda: rig.bridge.twist[0] > 0.3 * TOPICS.v_max and (not turning or abs(rig.bridge.twist[1]) > 0.2),
                 timeout_s=10.0), rig.bridge.twists[-5:]


def _check_negotiated_twist(rig: Rig, moving: Callable[[p.ChairState], bool]) -> p.ChairState:
    """A state whose command passes ``moving``: that command is a Twist the bridge received, and is
    the NIP after deadband and scaling. The Twist was computed at most a control period or so before
    the state's NIP, and the NIP moves (for a steady push it surges, ~0.07 per 50 ms), so it must
    lie within the deadbanded, scaled NIPs of the last three states."""
    states: list[p.ChairState] = []

    def seen() -> bool:
        states.append(rig.state.wait(timeout_s=1.0, after=rig.state.count))
        return len(states) >= 3 and moving(states[-1])

    assert until(seen, timeout_s=10.0), states[-3:]
    state = states[-1]
    assert until(lambda: any(tw[1:] == tuple(state.command) for tw in rig.bridge.twists[-40:]), timeout_s=1.0)
    options = np.array([command_to_twist(s.nip, v_max=TOPICS.v_max, w_max=TOPICS.w_max) for s in states[-3:]])
    lo, hi = options.min(axis=0) - 0.01, options.max(axis=0) + 0.01
    assert np.all(lo <= state.command) and np.all(state.command <= hi), (state.command, options)
    return state


def _twist_rate(bridge: FakeBridge, window_s: float = 2.0) -> tuple[float, float]:
    """Twists per second over the last ``window_s`` at the bridge, and the p99 interval (s)."""
    t = np.array([tw[0] for tw in bridge.twists])
    t = t[t > t[-1] - window_s]
    return (len(t) - 1) / (t[-1] - t[0]), float(np.percentile(np.diff(t), 99))


def test_a_network_user_drives_the_ros2_chair_with_the_negotiated_twist(rig: Rig) -> None:
    bridge = rig.bridge
    assert until(lambda: rig.state.get() is not None and len(bridge.twists) > 10)
    assert all(tw[1:] == (0.0, 0.0) for tw in bridge.twists)  # nobody at the pad yet: the chair holds still
    assert rig.state.get().health.chair_stopped and "no user input yet" in rig.state.get().health.reason
    _push(rig, (0.9, 0.1))
    state = _check_negotiated_twist(rig, lambda s: s.command[0] > 0.3 * TOPICS.v_max)
    assert state.command[1] == 0.0  # ω = 0.1 is inside the 0.3 deadband
    _push(rig, (0.9, 0.7))  # a left turn past the deadband
    state = _check_negotiated_twist(
        rig, lambda s: s.command[0] > 0.3 * TOPICS.v_max and s.command[1] > 0.3 * TOPICS.w_max)
    # the state's pose is the bridged odometry, verbatim (no map, no localiser on this chair)
    assert bridge.pose[0] > 0.05  # the chair has moved under the Twists
    assert min(np.abs(np.asarray(bridge.poses) - state.pose).max(axis=1)) < 1e-9
    assert any(tw[1:] == tuple(state.velocity) for tw in bridge.twists)  # odometry's twist: the fake echoes cmd_vel
    assert state.health.counters["pose_is_ground_truth"] == 0
    # the console sees both lasers merged in base_link: the wall ahead and the thing behind
    scan = rig.scan.get().to_scan()
    assert scan.frame == "base_link"
    hits = scan.angles[np.isfinite(scan.ranges)]
    assert np.any(np.abs(hits) < 0.2) and np.any(np.abs(np.abs(hits) - math.pi) < 0.2), hits
    rate, p99 = _twist_rate(bridge)
    print(f"cmd_vel at the bridge: {rate:.1f} Hz, p99 interval {p99 * 1e3:.0f} ms")
    assert rate > 25.0  # 40 Hz nominal; a loaded shared machine skips some periods


def test_a_garbled_payload_is_refused_and_counted_and_the_chair_goes_on(rig: Rig) -> None:
    rt, bridge = rig.runtime, rig.bridge
    _push(rig, (0.9, 0.0))
    for topic in ("scan_front", "odom", "imu"):
        bridge.put(topic, b"\x00\x01\x00\x00garbled CDR")
    key = lambda t: f"ros2_rejected_{t}"  # noqa: E731
    assert until(lambda: all(rig.state.get().health.counters[key(t)] == 1 for t in ("scan_front", "odom", "imu")))
    n = len(bridge.twists)
    assert until(lambda: len(bridge.twists) > n + 10)
    assert rt.running and until(lambda: not rt.health().chair_stopped and bridge.twists[-1][1] > 0.3)
    assert rt.health().counters["ros2_received_odom"] > 10 and "CDR" in rt.chair_io.last_rejection["odom"]


def _stop_event(rt: ChairRuntime, why: str, after: float) -> SafetyEvent | None:
    """The first chair_stopped event for ``why`` after monotonic time ``after``."""
    after_rt = after - (time.monotonic() - rt.now())
    return next((e for e in list(rt.events) if e.kind == "chair_stopped" and why in e.reason and e.t > after_rt), None)


@pytest.mark.parametrize("silent", ["odom", "scan_back"])
def test_stale_odometry_or_laser_sends_zero_twist_within_the_timeout(rig: Rig, silent: str) -> None:
    rt, bridge = rig.runtime, rig.bridge
    _push(rig, (0.9, 0.0))
    off = time.monotonic()
    bridge.on[silent] = False
    why = f"ros2 {silent} stale"
    assert until(lambda: _stop_event(rt, why, off) is not None, timeout_s=3.0), list(rt.events)
    stopped_at = _stop_event(rt, why, off).t + (time.monotonic() - rt.now())  # the runtime's clock → monotonic
    last = bridge.last_put[silent]  # the stream's last message (just before ``off``, or just after)
    assert TOPICS.stale_after_s < stopped_at - last <= TOPICS.stale_after_s + STALE_MARGIN_S, stopped_at - last
    assert any(tw[1] > 0.3 for tw in bridge.twists_since(off) if tw[0] < stopped_at)  # drove until then
    assert until(lambda: any(tw[1:] == (0.0, 0.0) for tw in bridge.twists_since(stopped_at)))
    first_zero = next(tw[0] for tw in bridge.twists_since(stopped_at) if tw[1:] == (0.0, 0.0))
    assert first_zero - stopped_at <= DELIVERY_S  # the next Twist (40 Hz) is zero
    print(f"{silent} silent → stopped {(stopped_at - last) * 1e3:.0f} ms after its last message, "
          f"zero Twist at the bridge {(first_zero - last) * 1e3:.0f} ms after it")
    health = rt.health()
    assert health.chair_stopped and why in health.reason, health.reason
    assert until(lambda: why in rig.state.get().health.reason)  # the console is told why
    time.sleep(0.2)
    assert all(tw[1:] == (0.0, 0.0) for tw in bridge.twists_since(first_zero))  # and it stays stopped
    bridge.on[silent] = True
    assert until(lambda: bridge.twists[-1][1] > 0.3 and not rt.health().chair_stopped)  # back: the user drives again


def test_stopping_the_runtime_sends_a_zero_twist_last(rig: Rig) -> None:
    _push(rig, (0.9, 0.0))
    rig.runtime.close()
    assert until(lambda: rig.bridge.twists[-1][1:] == (0.0, 0.0))
    n = len(rig.bridge.twists)
    time.sleep(0.2)
    assert len(rig.bridge.twists) == n  # nothing after the stop


def test_a_recording_on_the_ros2_chair_keeps_odometry_and_each_scan_once_and_has_no_lap_to_train_on(rig: Rig) -> None:
    _push(rig, (0.9, 0.0))
    assert ask(rig.console, "recording", p.RecordingRequest(sender="ot1", action="start", label="ros2")).ok
    time.sleep(1.5)
    assert ask(rig.console, "recording", p.RecordingRequest(sender="ot1", action="stop")).ok
    log = read_session(rig.runtime.last_recording)
    stamps = np.array([s.stamp for s in log.scans])
    assert len(stamps) >= 8 and np.all(np.diff(stamps) > 0)  # 10 Hz merged scans, none logged twice
    assert stamps[0] > 1000.0 and np.all(log.chair["t"] > 1000.0)  # the chair's ROS clock, as its scans
    poses = np.asarray(rig.bridge.poses)
    assert all(np.abs(poses - pose).max(axis=1).min() < 1e-9 for pose in log.chair["pose"])  # odometry poses
    # a real chair has no lap counter, so its recordings hold no lap window: training refuses
    # them as `tandem train` does (the demonstration is the assisted laps)
    assert not log.laps
    assert ask(rig.console, "train", p.TrainRequest(sender="ot1", recording="last")).ok
    assert not rig.runtime.wait_trained(timeout_s=20.0)
    assert rig.runtime.training_status.startswith("training failed: ")
    assert "no completed lap" in rig.runtime.training_status


def test_a_real_chair_refuses_the_simulated_user(tmp_path: Path) -> None:
    class NoIO:  # never touched: the configuration is refused first
        pass

    with pytest.raises(InputError, match="HIP1 from the network"):
        ChairRuntime(RuntimeConfig(camera=False, localise=False, recordings_dir=tmp_path),
                     TransportConfig.loopback(CHAIR), chair_io=NoIO())  # type: ignore[arg-type]


# --- `tandem chair --ros2` / `--ros2-check` ---------------------------------------------------------


@pytest.fixture
def bridge_only() -> Iterator[tuple[FakeBridge, str]]:
    """A fake bridge on its own endpoint, and the chair's topics file, for the CLI."""
    bridge_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with _session(listen=[bridge_ep]) as session:
        bridge = FakeBridge(session)
        try:
            yield bridge, bridge_ep
        finally:
            bridge.close()


def _topics_file(tmp_path: Path) -> Path:
    f = tmp_path / "chair1.yaml"
    f.write_text("scans: [scan_front, scan_back]\nv_max: 1.2\nw_max: 0.8\nmounts:\n"
                 + "".join(f"  {frame}: [{x}, {y}, {yaw}]\n" for frame, (x, y, yaw) in MOUNTS.items()))
    return f


def test_tandem_chair_ros2_drives_from_a_network_user_and_ends_on_zero(bridge_only, tmp_path: Path, capsys) -> None:
    bridge, bridge_ep = bridge_only
    port, chair = free_tcp_port(), f"{CHAIR}-cli"
    argv = ["chair", "--ros2", "--namespace", f"/{NS}", "--ros2-config", str(_topics_file(tmp_path)), "--bridge",
            bridge_ep, "--listen", f"tcp/127.0.0.1:{port}", "--chair-id", chair, "--duration", "5",
            "--recordings", str(tmp_path)]
    code: list[int] = []
    cli = threading.Thread(target=lambda: code.append(main(argv)), daemon=True)
    cli.start()
    assert until(lambda: bool(bridge.twists), timeout_s=10.0)  # the runtime runs: its loops send cmd_vel
    assert all(tw[1:] == (0.0, 0.0) for tw in bridge.twists)  # nobody at the pad yet
    with ConsoleLink(TransportConfig.loopback(chair, connect_port=port)) as user:
        assert user.wait_for_chair(timeout_s=5.0)
        pad = BrowserPad("cli-pad")
        pad.on_move((0.9, 0.0))
        with HipPublisher(user, pad, "user", sender="rig", rate_hz=100.0):
            assert until(lambda: bridge.twist[0] > 0.3 * TOPICS.v_max, timeout_s=5.0), bridge.twists[-3:]
    cli.join(10.0)
    assert code == [0]
    assert bridge.twists[-1][1:] == (0.0, 0.0)  # the user left, then the chair stopped: zero last
    out = capsys.readouterr().out
    assert f"driving the ROS 2 chair via {bridge_ep}" in out and f"{NS}/scan_front" in out and "0 refused" in out


def test_tandem_chair_ros2_check_reads_the_chair_and_holds_cmd_vel_at_zero(bridge_only, tmp_path: Path,
                                                                            capsys) -> None:
    bridge, bridge_ep = bridge_only
    assert main(["chair", "--ros2-check", "--namespace", f"/{NS}", "--ros2-config", str(_topics_file(tmp_path)),
                 "--bridge", bridge_ep, "--duration", "1.5"]) == 0
    assert bridge.twists and all(tw[1:] == (0.0, 0.0) for tw in bridge.twists)
    out = capsys.readouterr().out
    assert "check only" in out and "odom:" in out


def test_tandem_chair_ros2_refuses_the_simulated_user_and_the_bridges_own_port(capsys) -> None:
    assert main(["chair", "--ros2", "--user-input", "sim"]) == 2
    assert "takes HIP1 from the network" in capsys.readouterr().err
    assert main(["chair", "--ros2", "--bridge", "tcp/127.0.0.1:7447"]) == 2  # the chair's default listen
    assert "--listen with another port" in capsys.readouterr().err
    assert main(["chair", "--sim", "--ros2"]) == 2
    assert "pass --sim (the simulated lab) or --ros2" in capsys.readouterr().err
