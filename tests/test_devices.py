"""HIP devices: axis mapping, recorded evdev streams, identity binding, network drivers, publishing.

/dev/uinput is absent on this machine, so the evdev adapter is tested with recorded event streams:
real ``evdev.InputEvent`` objects from a fake device that has ``read_loop``/``absinfo`` and the
identity fields of ``evdev.InputDevice``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import pytest
from evdev import AbsInfo, InputEvent, ecodes

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.devices import (
    AxisMap,
    BrowserPad,
    DeviceIdentity,
    DeviceMatch,
    EvdevHip,
    EvdevMapping,
    EvdevSpec,
    HipDevice,
    HipPublisher,
    HipReading,
    NetworkHip,
    bind_roles,
    load_device_file,
    normalise_axis,
    open_evdev_devices,
)
from tandem.chair_runtime.transport import ChairLink, ConsoleLink, Inbox, TransportConfig, free_tcp_port
from tandem.common.errors import InputError
from tests.helpers import EvdevInfo, until as _until

CHAIR = f"dev-{os.getpid()}"


@dataclass
class FakePad:
    """An Xbox-style pad as evdev shows it: sticks from −100 to 100 (a small range keeps the
    hand-worked numbers exact), identity fields, and a recorded event stream."""

    phys: str
    events: list[InputEvent] = field(default_factory=list)
    name: str = "Microsoft X-Box 360 pad"
    uniq: str = ""
    info: EvdevInfo = field(default_factory=EvdevInfo)
    closed: bool = False

    def absinfo(self, code: int) -> AbsInfo:
        if code not in (ecodes.ABS_X, ecodes.ABS_Y, ecodes.ABS_RX, ecodes.ABS_RY):
            raise OSError(22, "Invalid argument")
        return AbsInfo(value=0, min=-100, max=100, fuzz=0, flat=0, resolution=0)

    def read_loop(self):
        yield from self.events

    def close(self) -> None:
        self.closed = True


def frame(t: float, **axes: int) -> list[InputEvent]:
    """One kernel frame: ABS events then SYN_REPORT, all stamped t."""
    sec, usec = int(t), round((t - int(t)) * 1e6)
    out = [InputEvent(sec, usec, ecodes.EV_ABS, ecodes.ecodes[name], value) for name, value in axes.items()]
    return out + [InputEvent(sec, usec, ecodes.EV_SYN, ecodes.SYN_REPORT, 0)]


def test_normalise_axis_centres_scales_applies_the_rescaled_deadzone_and_inverts():
    np.testing.assert_allclose(normalise_axis([0, 127.5, 255], 0, 255), [-1.0, 0.0, 1.0])
    # u = 0.55 with a 0.1 deadzone → (0.55 − 0.1) / 0.9 = 0.5; inside the deadzone → 0
    raw_055 = 127.5 + 0.55 * 127.5
    np.testing.assert_allclose(normalise_axis([raw_055, 127.5 + 0.05 * 127.5], 0, 255, deadzone=0.1), [0.5, 0.0])
    assert normalise_axis(255, 0, 255, deadzone=0.1, invert=True) == -1.0
    with pytest.raises(InputError, match="max > min"):
        normalise_axis(0, 5, 5)


def test_recorded_gamepad_stream_follows_rep103_and_differences_event_times():
    clock = [10.0]
    pad = FakePad("usb-1/input0")
    dev = EvdevHip(pad, EvdevMapping(deadzone=0.0), clock=lambda: clock[0])
    assert isinstance(dev, HipDevice) and not dev.can_render_force
    np.testing.assert_array_equal(dev.read().pos, [0.0, 0.0])  # the axes' value at open
    for ev in frame(10.00, ABS_Y=0, ABS_X=0) + frame(10.02, ABS_Y=-50) + frame(10.04, ABS_Y=-100, ABS_X=-40):
        dev.feed(ev)
    clock[0] = 10.04
    r = dev.read()
    # stick pushed fully forward (ABS_Y = min) → +linear; pushed left (ABS_X < 0) → +angular (turn left)
    np.testing.assert_allclose(r.pos, [1.0, 0.4])
    np.testing.assert_allclose(r.vel, [(1.0 - 0.5) / 0.02, 0.4 / 0.02])
    assert r.t == pytest.approx(10.04)
    clock[0] = 10.2  # no event for 160 ms: the stick is held still
    np.testing.assert_allclose(dev.read().vel, [0.0, 0.0])
    for ev in frame(10.3, ABS_X=100):
        dev.feed(ev)
    np.testing.assert_allclose(dev.read().pos, [1.0, -1.0])  # right → −angular


def test_a_partial_frame_waits_for_syn_report_and_syn_dropped_discards_it():
    dev = EvdevHip(FakePad("usb-1/input0"), EvdevMapping(deadzone=0.0), clock=lambda: 1.0)
    dev.feed(InputEvent(1, 0, ecodes.EV_ABS, ecodes.ABS_Y, -100))
    np.testing.assert_array_equal(dev.read().pos, [0.0, 0.0])
    dev.feed(InputEvent(1, 0, ecodes.EV_SYN, ecodes.SYN_DROPPED, 0))
    dev.feed(InputEvent(1, 10, ecodes.EV_SYN, ecodes.SYN_REPORT, 0))
    np.testing.assert_array_equal(dev.read().pos, [0.0, 0.0])
    assert dev.dropped_frames == 1


def test_the_reader_thread_applies_the_stream_and_reports_an_unplugged_device_as_no_input():
    pad = FakePad("usb-1/input0", events=frame(5.0, ABS_Y=-50) + frame(5.01, ABS_X=50))
    seen: list[HipReading | None] = []
    dev = EvdevHip(pad, EvdevMapping(deadzone=0.0), clock=lambda: 5.01)
    original = dev.feed
    dev.feed = lambda ev: (original(ev), seen.append(dev.read()))  # type: ignore[method-assign]
    dev.start()
    assert _until(lambda: bool(dev.lost))
    dev.close()
    assert pad.closed and dev.frames == 2
    np.testing.assert_allclose(seen[-1].pos, [0.5, -0.5])
    assert dev.read() is None and "event stream ended" in dev.lost  # the chair's watchdog takes over


def test_configured_axes_select_the_right_stick():
    mapping = EvdevMapping(linear=AxisMap(ecodes.ABS_RY, invert=True), angular=AxisMap(ecodes.ABS_RX), deadzone=0.0)
    dev = EvdevHip(FakePad("usb-1/input0"), mapping, clock=lambda: 1.0)
    for ev in frame(1.0, ABS_Y=-100, ABS_RY=-20, ABS_RX=60):  # left stick ignored
        dev.feed(ev)
    np.testing.assert_allclose(dev.read().pos, [0.2, 0.6])
    with pytest.raises(InputError, match="no absolute axis"):
        EvdevHip(FakePad("x"), EvdevMapping(linear=AxisMap(ecodes.ABS_Z)))


# --- binding by identity --------------------------------------------------------------------------

DEVICE_FILE = """\
devices:
  user:
    kind: evdev
    match: {phys: "usb-0000:00:14.0-1/input0", vendor_product: "045e:028e"}
    deadzone: 0.0
  assistant:
    kind: evdev
    match: {phys: "usb-0000:00:14.0-2/input0"}
    linear: {axis: ABS_Y, invert: true}
    angular: {axis: ABS_X, invert: true}
    deadzone: 0.0
"""


def test_swapped_enumeration_order_does_not_swap_roles(tmp_path):
    f = tmp_path / "rig.yaml"
    f.write_text(DEVICE_FILE)
    specs = load_device_file(f)
    assert isinstance(specs["user"], EvdevSpec) and specs["user"].mapping.deadzone == 0.0

    def rig():  # two identical pads (same vendor:product, name, no serial): only the port differs
        user = FakePad("usb-0000:00:14.0-1/input0", events=frame(1.0, ABS_Y=-100))  # user pushes forward
        helper = FakePad("usb-0000:00:14.0-2/input0", events=frame(1.0, ABS_X=-100))  # assistant turns left
        return user, helper

    for order in ((0, 1), (1, 0)):  # /dev/input/event3, event4 — or the other way after a replug
        pads = rig()
        nodes = {f"/dev/input/event{3 + i}": pads[j] for i, j in enumerate(order)}
        devs = open_evdev_devices(specs, paths=lambda: list(nodes), opener=nodes.__getitem__)
        try:
            assert _until(lambda: all(d.lost for d in devs.values()))
            assert devs["user"].device is pads[0] and devs["assistant"].device is pads[1]
            assert devs["user"].frames == devs["assistant"].frames == 1
        finally:
            for d in devs.values():
                d.close()


def test_binding_refuses_missing_ambiguous_and_shared_devices():
    a, b = FakePad("usb-1/input0"), FakePad("usb-2/input0")
    by_name = {"user": EvdevSpec(DeviceMatch(name="Microsoft X-Box 360 pad"))}
    with pytest.raises(InputError, match="2 devices match.*add phys or uniq"):
        bind_roles(by_name, [a, b])
    with pytest.raises(InputError, match="no input device matches.*present: evdev:045e:028e:usb-1/input0"):
        bind_roles({"user": EvdevSpec(DeviceMatch(uniq="SN123"))}, [a])
    both = {"user": EvdevSpec(DeviceMatch(phys="usb-1/input0")), "assistant": EvdevSpec(DeviceMatch(vendor_product="045E:028E"))}
    with pytest.raises(InputError, match="2 devices match"):
        bind_roles(both, [a, b])
    same = {"user": EvdevSpec(DeviceMatch(phys="usb-1/input0")), "assistant": EvdevSpec(DeviceMatch(name="Microsoft X-Box 360 pad"))}
    with pytest.raises(InputError, match="same input device"):
        bind_roles(same, [a])
    ident = DeviceIdentity.of(FakePad("usb-3/input0", uniq="SN9"))
    assert ident.identifier == "evdev:045e:028e:SN9:Microsoft X-Box 360 pad"  # the serial wins over the port


@pytest.mark.parametrize("text, message", [
    ("devices: {driver: {kind: browser}}", r"devices\.driver: unknown role"),
    ("devices: {user: {kind: evdev, match: {phys: a}, linear: {axis: ABS_WHEELS}}}", r"devices\.user\.linear\.axis: unknown axis"),
    ("devices: {user: {kind: evdev, match: {port: a}}}", r"devices\.user\.match: expected some of"),
    ("devices: {user: {kind: network}}", r"devices\.user\.sender"),
    ("devices: {user: {kind: network, sender: a}, assistant: {kind: network, sender: a}}", "different senders"),
    ("user: {kind: browser}", "exactly one top-level key, devices"),
])
def test_bad_device_files_name_the_field(tmp_path, text, message):
    f = tmp_path / "rig.yaml"
    f.write_text(text)
    with pytest.raises(InputError, match=message):
        load_device_file(f)


# --- browser pad ------------------------------------------------------------------------------------


def test_browser_pad_stamps_differences_and_releases():
    t = [0.0]
    pad = BrowserPad(clock=lambda: t[0])
    assert isinstance(pad, HipDevice) and pad.read() is None
    pad.on_move(np.array([0.2, -0.1]))
    t[0] = 0.02
    pad.on_move(np.array([0.4, 0.1]))
    r = pad.read()
    np.testing.assert_allclose(r.pos, [0.4, 0.1])
    np.testing.assert_allclose(r.vel, [10.0, 10.0])
    pad.on_move(None)
    assert pad.read() is None


# --- over Zenoh -------------------------------------------------------------------------------------


@pytest.fixture
def links():
    port = free_tcp_port()
    chair = ChairLink(TransportConfig.loopback(CHAIR, listen_port=port)).open()
    console = ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port)).open()
    try:
        assert console.wait_for_chair(timeout_s=5.0)
        yield chair, console
    finally:
        console.close()
        chair.close()


def test_a_foreign_driver_json_payload_is_a_network_device_bound_by_sender(links):
    chair, console = links
    now = [100.0]
    dev = NetworkHip(chair.session, CHAIR, "assistant", sender="falcon-1", timeout_s=0.1, clock=lambda: now[0])
    assert isinstance(dev, HipDevice) and dev.read() is None
    k = f"tandem/{CHAIR}/cmd/assistant_input/falcon-1"  # the sender is the key's last chunk

    def driver(sender: str, seq: int, hip: str) -> bytes:  # what a C or Rust driver writes by hand
        return ('{"schema":"tandem.AssistantInput","version":1,"data":{"t":1.5,"sender":"%s","session":5,"seq":%d,'
                '"hip":%s,"hip_vel":[0.0,-2.0]}}' % (sender, seq, hip)).encode()

    try:
        assert _until(lambda: dev.received > 0, send=lambda: console.session.put(k, driver("falcon-1", 7, "[0.25,-0.5]")))
        console.session.put(k.replace("falcon-1", "falcon-2"), driver("falcon-2", 8, "[0.9,0.9]"))  # another device: not bound
        console.session.put(k.replace("falcon-1", "falcon-2"), driver("falcon-1", 9, "[0.9,0.9]"))  # a body that lies
        console.session.put(k, driver("falcon-1", 8, "[1.5,0.0]"))  # outside [-1, 1]²
        console.session.put(k, driver("falcon-1", 3, "[0.9,0.9]"))  # older seq: a reorder
        assert _until(lambda: dev.rejected["other_sender"] == 2 and dev.rejected["invalid"] and dev.rejected["old_seq"])
        assert dev.received == 1
        r = dev.read()
        np.testing.assert_allclose(r.pos, [0.25, -0.5])
        np.testing.assert_allclose(r.vel, [0.0, -2.0])
        now[0] += 0.11  # driver silent past the timeout → no input
        assert dev.read() is None
    finally:
        dev.close()


class _ForceDevice:
    """A haptic device that renders force: records what it is given."""

    identifier = "test:force"
    can_render_force = True

    def __init__(self) -> None:
        self.forces: list[np.ndarray] = []

    def read(self) -> HipReading:
        return HipReading(np.array([0.5, -0.25]), np.array([0.1, 0.0]), 0.0)

    def render(self, force) -> None:
        self.forces.append(np.asarray(force))


def test_publisher_sends_the_device_as_its_role_and_feeds_force_back(links):
    chair, console = links
    user_in, assistant_in = Inbox(), Inbox()
    chair.subscribe("user_input", user_in)
    chair.subscribe("assistant_input", assistant_in)
    pad = BrowserPad()
    as_user = HipPublisher(console, pad, "user", sender="gamepad-1")
    assert as_user.step() is False  # released pad: nothing on the wire
    pad.on_move([0.3, 0.6])
    assert _until(lambda: len(user_in) > 0, send=as_user.step)
    msg = user_in.get(timeout_s=1.0)
    # The first puts may go out before zenoh has routed the subscription: the sequence says how many.
    assert isinstance(msg, p.UserInput) and msg.hip == [0.3, 0.6] and msg.sender == "gamepad-1" and msg.seq >= 1
    as_user.step()
    assert user_in.get(timeout_s=1.0).seq == msg.seq + 1

    force_dev = _ForceDevice()
    as_assistant = HipPublisher(console, force_dev, "assistant", sender="falcon-1", rate_hz=1000.0)
    state = p.ChairState(t=1.0, seq=1, pose=[0, 0, 0], pose_cov=[0.0] * 9, hip1=[0, 0], hip2=[0.5, -0.25],
                         nip=[0, 0], f_h1n=[0, 0], f_h2n=[0, 0], f_on=[0, 0], f_d1=[0.1, 0.2], f_d2=[-1.5, 0.75],
                         command=[0, 0], velocity=[0, 0], assist=p.AssistSource.HUMAN, feedback=p.Feedback.HAPTIC)
    with as_assistant:
        assert _until(lambda: bool(force_dev.forces) and len(assistant_in) > 0, send=lambda: chair.publish("state", state))
    np.testing.assert_allclose(force_dev.forces[-1], [-1.5, 0.75])  # F_d2 for the assistant's hand
    got = assistant_in.get(timeout_s=1.0)
    assert got.hip == [0.5, -0.25] and got.hip_vel == [0.1, 0.0]
    with pytest.raises(InputError, match=r"rate_hz must be in \(0, 1000\]"):
        HipPublisher(console, pad, "user", sender="x", rate_hz=2000.0)


def test_a_gamepad_drives_a_running_chair_as_the_user(tmp_path):
    """The recorded gamepad → HipPublisher → Zenoh → ChairRuntime(user_input="network")."""
    from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
    from tandem.chair_runtime.session import SessionConfig

    port = free_tcp_port()
    dev = EvdevHip(FakePad("usb-1/input0"), EvdevMapping(deadzone=0.0))
    for ev in frame(1.0, ABS_Y=-80):  # 0.8 forward, held
        dev.feed(ev)
    config = RuntimeConfig(session=SessionConfig(laps=1000, assist="none"), camera=False, localise=False,
                           recordings_dir=tmp_path, user_input="network")
    states = Inbox()
    with ChairRuntime(config, TransportConfig.loopback(CHAIR, listen_port=port)) as rt, \
            ConsoleLink(TransportConfig.loopback(CHAIR, connect_port=port)) as console:
        console.subscribe("state", states)
        assert console.wait_for_chair(timeout_s=5.0)
        with HipPublisher(console, dev, "user", sender="gamepad-user", rate_hz=200.0):
            def driving() -> bool:
                s = states.get(timeout_s=0.2)
                return s is not None and s.hip1[0] > 0.5 and not s.health.chair_stopped and s.command[0] > 0.0

            assert _until(driving, timeout_s=8.0)
        assert rt.last_user_input_t > 0.0
