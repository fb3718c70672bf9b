"""A gamepad as the user or the assistant in `tandem demo` (issue #9).

Each live test runs twice: with a virtual gamepad made by ``evdev.UInput`` (a real kernel input
device, found and opened the way the demo does; skipped where ``/dev/uinput`` is missing or not
writable — this CI machine's kernel has no uinput), and with a recorded event stream: the same
``InputEvent`` frames a pad sends, fed through ``EvdevHip.run`` from a fake device node. Both go
through ``open_gamepad`` → ``DeviceRig`` → ``demo_chair`` (the demo's wiring without the browser)
and are checked in the chair state over Zenoh loopback.
"""

from __future__ import annotations

import os
import queue
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import pytest
from evdev import AbsInfo, InputEvent, ecodes

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.devices import DeviceRig, EvdevSpec, DeviceMatch, ReleasedAtCentre, open_evdev_devices, open_gamepad
from tandem.chair_runtime.runtime import RuntimeConfig
from tandem.chair_runtime.session import SessionConfig
from tandem.chair_runtime.transport import ConsoleLink, Latest
from tandem.common.errors import InputError
from tandem.console.cli import main
from tests.helpers import EvdevInfo, until
from tandem.webui.live_sim import demo_chair

CHAIR = f"demo-dev-{os.getpid()}"
PAD_NAME = f"Tandem test pad {os.getpid()}"  # unique: never a real gamepad on a developer's machine
LO, HI = -32768, 32767  # an Xbox-style stick's range


@dataclass
class RecordedPad:
    """A gamepad node replaying a recorded stream: identity, capabilities and axis limits as
    ``evdev.InputDevice`` reports them, and ``read_loop`` yielding the frames ``move`` queues."""

    name: str = PAD_NAME
    phys: str = "usb-0000:00:14.0-1/input0"
    uniq: str = ""
    info: EvdevInfo = field(default_factory=EvdevInfo)
    stream: queue.Queue = field(default_factory=queue.Queue)

    def capabilities(self, absinfo: bool = True) -> dict[int, list[int]]:
        return {ecodes.EV_ABS: [ecodes.ABS_X, ecodes.ABS_Y], ecodes.EV_KEY: [ecodes.BTN_SOUTH, ecodes.BTN_EAST]}

    def absinfo(self, code: int) -> AbsInfo:
        return AbsInfo(value=0, min=LO, max=HI, fuzz=16, flat=128, resolution=0)

    def read_loop(self) -> Iterator[InputEvent]:
        while (event := self.stream.get()) is not None:
            yield event

    def move(self, x: int, y: int) -> None:
        """One kernel frame (ABS_X, ABS_Y, SYN_REPORT) stamped now."""
        now = time.time()
        sec, usec = int(now), int((now % 1.0) * 1e6)
        for type_, code, value in ((ecodes.EV_ABS, ecodes.ABS_X, x), (ecodes.EV_ABS, ecodes.ABS_Y, y),
                                   (ecodes.EV_SYN, ecodes.SYN_REPORT, 0)):
            self.stream.put(InputEvent(sec, usec, type_, code, value))

    def unplug(self) -> None:
        self.stream.put(None)

    def close(self) -> None:
        self.unplug()


@dataclass
class Keyboard:
    """A non-gamepad node: keys, no axes."""

    name: str = "AT Translated Set 2 keyboard"
    phys: str = "isa0060/serio0/input0"
    uniq: str = ""
    info: EvdevInfo = field(default_factory=lambda: EvdevInfo(bustype=17, vendor=1, product=1))
    closed: bool = False

    def capabilities(self, absinfo: bool = True) -> dict[int, list[int]]:
        return {ecodes.EV_KEY: [ecodes.KEY_A, ecodes.KEY_ENTER]}

    def close(self) -> None:
        self.closed = True


class UInputPad:
    """A virtual gamepad in the kernel (``/dev/uinput``): the demo finds it under /dev/input."""

    def __init__(self) -> None:
        from evdev import UInput

        stick = AbsInfo(value=0, min=LO, max=HI, fuzz=16, flat=128, resolution=0)
        self.ui = UInput({ecodes.EV_ABS: [(ecodes.ABS_X, stick), (ecodes.ABS_Y, stick)],
                          ecodes.EV_KEY: [ecodes.BTN_SOUTH, ecodes.BTN_EAST]},
                         name=PAD_NAME, vendor=0x045E, product=0x028E, phys="tandem-test/input0")

    def move(self, x: int, y: int) -> None:
        self.ui.write(ecodes.EV_ABS, ecodes.ABS_X, x)
        self.ui.write(ecodes.EV_ABS, ecodes.ABS_Y, y)
        self.ui.syn()

    def unplug(self) -> None:
        self.ui.close()


def _uinput_pad() -> UInputPad:
    from evdev import UInputError

    try:
        return UInputPad()
    except (UInputError, OSError) as exc:
        pytest.skip(f"no usable /dev/uinput here ({exc}); "
                    "the recorded-stream variant covers the path")


def _open(kind: str, pad) -> object:
    """The gamepad as the demo's --gamepad opens it: the first one with our name, by node order."""
    if kind == "recorded":
        nodes = {"/dev/input/event2": Keyboard(), "/dev/input/event5": pad}
        return open_gamepad("tandem test pad", paths=lambda: list(nodes), opener=nodes.__getitem__)
    found: list[object] = []

    def appeared() -> bool:  # udev makes the node a moment after UI_DEV_CREATE
        try:
            found.append(open_gamepad(PAD_NAME))
        except InputError:
            return False
        return True

    assert until(appeared, timeout_s=5.0), f"{PAD_NAME} never showed under /dev/input"
    return found[0]


@pytest.fixture(params=["uinput", "recorded"])
def pad(request) -> Iterator[tuple[str, RecordedPad | UInputPad]]:
    made = _uinput_pad() if request.param == "uinput" else RecordedPad()
    try:
        yield request.param, made
    finally:
        if request.param == "uinput":
            made.ui.close()


def _config(tmp_path, assist: str) -> RuntimeConfig:
    return RuntimeConfig(session=SessionConfig(laps=1000, assist=assist), camera=False, localise=False,
                         recordings_dir=tmp_path)


def _state_where(states: Latest[p.ChairState], check, timeout_s: float = 8.0) -> p.ChairState:
    """Wait for a chair state satisfying ``check``; the last one seen in the failure message."""
    hit: list[p.ChairState] = []

    def ok() -> bool:
        s = states.wait(timeout_s=0.2, after=states.count)
        if s is not None and check(s):
            hit.append(s)
        return bool(hit)

    assert until(ok, timeout_s=timeout_s), f"no such state; last: {states.get()}"
    return hit[0]


def test_the_gamepad_is_the_demo_chairs_user(pad, tmp_path):
    kind, dev = pad
    rig = DeviceRig({"user": _open(kind, dev)})
    assert rig.drives_user
    with demo_chair(_config(tmp_path, "none"), chair_id=CHAIR, rig=rig) as demo, \
            ConsoleLink(demo.transport()) as console:
        assert demo.runtime.config.user_input == "network"  # HIP1 from the pad, not the simulated user
        states: Latest[p.ChairState] = Latest()
        console.subscribe("state", states)
        centred = _state_where(states, lambda s: not s.health.chair_stopped)
        assert abs(centred.hip1[0]) < 0.05 and abs(centred.command[0]) < 0.05  # a centred stick: stay

        dev.move(0, LO)  # stick fully forward (ABS_Y is negative forward on a pad)
        forward = _state_where(states, lambda s: s.hip1[0] > 0.5 and s.command[0] > 0.0)
        assert not forward.health.chair_stopped and abs(forward.hip1[1]) < 0.1
        dev.move(LO, 0)  # fully left: +angular (REP-103)
        _state_where(states, lambda s: s.hip1[1] > 0.5 and s.hip1[0] < 0.5)
        assert demo.runtime.last_user_input_t > 0.0

        dev.unplug()  # the reader ends, publishing stops: the 80 ms user watchdog stops the chair
        stopped = _state_where(states, lambda s: s.health.chair_stopped)
        assert "user input stale" in stopped.health.reason
    assert not rig.publishers and not rig.local


def test_the_gamepad_takes_over_as_the_assistant_and_is_released_at_centre(pad, tmp_path):
    kind, dev = pad
    rig = DeviceRig({"assistant": _open(kind, dev)})
    assert not rig.drives_user and isinstance(rig.local["assistant"], ReleasedAtCentre)
    with demo_chair(_config(tmp_path, "human"), chair_id=CHAIR, rig=rig) as demo, \
            ConsoleLink(demo.transport()) as console:
        assert demo.runtime.config.user_input == "sim"  # the simulated user still drives
        states: Latest[p.ChairState] = Latest()
        console.subscribe("state", states)
        # took over from the simulated assistant at start; a centred stick is a released hand
        idle = _state_where(states, lambda s: s.health.controller == "gamepad-assistant")
        assert idle.health.assistant_released and not idle.health.chair_stopped

        dev.move(HI, LO)  # forward and right
        # both axes of the device move at once: wait for the state where both are past 0.3
        held = _state_where(states, lambda s: not s.health.assistant_released and s.hip2[0] > 0.3 and s.hip2[1] < -0.3)
        assert held.health.controller == "gamepad-assistant"

        dev.move(0, 0)  # let go: the stick springs back, the chair releases HIP2 after 150 ms
        released = _state_where(states, lambda s: s.health.assistant_released)
        assert "gamepad-assistant input stale" in released.health.reason
        dev.move(0, HI)  # moving again re-engages (no second take-over needed)
        _state_where(states, lambda s: not s.health.assistant_released and s.hip2[0] < -0.3)


def _cli_error(argv: list[str], capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_demo_device_errors_are_one_line_and_exit_2(tmp_path, capsys):
    err = _cli_error(["demo", "--gamepad", "user", "--gamepad-name", f"no such pad {os.getpid()}"], capsys)
    assert "no gamepad with" in err and "no such pad" in err
    assert "/nope.yaml: cannot read" in _cli_error(["demo", "--devices", str(tmp_path / "nope.yaml")], capsys)
    bad = tmp_path / "rig.yaml"
    bad.write_text("devices: {driver: {kind: evdev, match: {phys: a}}}\n")
    assert "devices.driver: unknown role" in _cli_error(["demo", "--devices", str(bad)], capsys)
    bad.write_text("devices: {user: {kind: browser}}\n")
    assert "devices.user: kind browser" in _cli_error(["demo", "--devices", str(bad)], capsys)
    bad.write_text("devices: {user: {kind: evdev, match: {uniq: SN-none-like-this}}}\n")
    assert "devices.user: no input device matches" in _cli_error(["demo", "--devices", str(bad)], capsys)
    assert "--gamepad-name needs --gamepad" in _cli_error(["demo", "--gamepad-name", "x"], capsys)
    with pytest.raises(SystemExit) as exit_:  # argparse: a role that does not exist
        main(["demo", "--gamepad", "driver"])
    assert exit_.value.code == 2 and "invalid choice: 'driver'" in capsys.readouterr().err


def test_unreadable_nodes_are_named_with_the_fix():
    nodes = {"/dev/input/event3": PermissionError(13, "Permission denied"), "/dev/input/event4": Keyboard()}

    def opener(path: str):
        node = nodes[path]
        if isinstance(node, Exception):
            raise node
        return node

    with pytest.raises(InputError, match=r"no permission to read /dev/input/event3 \(add yourself to group input"):
        open_gamepad(paths=lambda: list(nodes), opener=opener)
    assert nodes["/dev/input/event4"].closed  # the keyboard was opened, looked at and closed
    spec = {"user": EvdevSpec(DeviceMatch(phys="usb-1/input0"))}
    with pytest.raises(InputError, match=r"devices\.user: no input device matches.*no permission to read /dev/input/event3"):
        open_evdev_devices(spec, paths=lambda: list(nodes), opener=opener)
    with pytest.raises(InputError, match=r"no /dev/input/event\* nodes"):
        open_gamepad(paths=lambda: [])


def test_a_network_assistant_in_the_device_file_is_taken_over_for_by_sender(tmp_path):
    from tandem.chair_runtime.devices import load_device_file

    f = tmp_path / "rig.yaml"
    f.write_text("devices:\n  assistant: {kind: network, sender: falcon-1}\n")
    rig = DeviceRig.from_specs(load_device_file(f))
    assert rig.remote == {"assistant": "falcon-1"} and not rig.local and not rig.drives_user
    with demo_chair(_config(tmp_path, "human"), chair_id=CHAIR, rig=rig) as demo, \
            ConsoleLink(demo.transport()) as console:
        states: Latest[p.ChairState] = Latest()
        console.subscribe("state", states)
        _state_where(states, lambda s: s.health.controller == "falcon-1")
