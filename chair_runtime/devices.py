"""Input devices for each agent's haptic interaction point (HIP), bound to roles by identity.

Every device gives the same thing: a HIP position in [−1, 1]² in (linear, angular) order with
REP-103 signs (forward = +linear, left = +angular), its velocity and the sample time, and — if it
can — renders a force back to the hand (F_d1 for the user, F_d2 for the assistant, SPEC §2.3).

Adapters:

- :class:`BrowserPad` — the console's joystick pad (``webui.panels.JoystickPad``): pass
  ``pad_device.on_move`` as the pad's ``on_move`` callback;
- :class:`EvdevHip` — a Linux joystick or gamepad through ``evdev``, axes chosen by code with a
  deadzone and inversion per axis;
- :class:`NetworkHip` — a device driver in any language publishing ``UserInput`` /
  ``AssistantInput`` JSON on ``tandem/<chair_id>/cmd/{user,assistant}_input/<sender>``
  (docs/deployment.md documents the payload), accepted from one configured sender only.

:class:`HipPublisher` puts any device on the wire (≤ 1 kHz) as the user or the assistant and feeds
the chair's F_d back to devices that render force.

Roles come from a device file (:func:`load_device_file`) that names each device by a stable
identity — for evdev the USB serial (``uniq``), the port path (``phys``), vendor:product and name —
never by ``/dev/input/eventN``, whose order changes with plug-in order and reboots (two-joystick
rigs that bind by order swap user and assistant). :func:`open_gamepad` is the one-gamepad
shortcut, and :class:`DeviceRig` puts a file's devices on a chair as their roles.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
import yaml

from tandem.chair_runtime.periodic import run_periodic
from tandem.chair_runtime.safety import SequenceGuard
from tandem.chair_runtime.protocol import (AssistantInput, ChairState, ProtocolError, TakeOverRequest, UserInput, decode,
                                    identity_of, key)
from tandem.common.errors import InputError

Role = Literal["user", "assistant"]
ROLES: tuple[Role, ...] = ("user", "assistant")
MAX_RATE_HZ = 1000.0
INPUT_KEY: dict[Role, str] = {"user": "user_input", "assistant": "assistant_input"}
"""The protocol key each role's device publishes on."""


class HipReading(NamedTuple):
    """One device sample: position and velocity in (linear, angular) order, time in seconds."""

    pos: np.ndarray
    vel: np.ndarray
    t: float


@runtime_checkable
class HipDevice(Protocol):
    """What the runtime and the console need from any HIP device.

    ``read()`` is None while the device gives no input (pad released, device unplugged, network
    driver silent): the chair then releases the assistant's HIP2 or stops for a missing user, by
    its watchdogs. ``render(force)`` is a no-op for devices with ``can_render_force`` False.
    """

    @property
    def identifier(self) -> str: ...

    @property
    def can_render_force(self) -> bool: ...

    def read(self) -> HipReading | None: ...

    def render(self, force: npt.ArrayLike) -> None: ...


def _vec2(value: npt.ArrayLike, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise InputError(f"{what}: expected two finite numbers, got {value!r}")
    return v


class _Sampled:
    """Latest position with a backward-difference velocity; zero velocity once the input is still.

    Event devices report changes only, so the last difference would otherwise persist after the
    hand stopped: after ``hold_s`` with no new sample the velocity reads zero."""

    def __init__(self, hold_s: float) -> None:
        self.hold_s = hold_s
        self._lock = threading.Lock()
        self._pos: np.ndarray | None = None
        self._vel = np.zeros(2)
        self._t = -math.inf

    def update(self, pos: np.ndarray | None, t: float) -> None:
        with self._lock:
            if pos is None:
                self._pos, self._vel = None, np.zeros(2)
            else:
                dt = t - self._t
                self._vel = (pos - self._pos) / dt if self._pos is not None and dt > 0.0 else np.zeros(2)
                self._pos = pos
            self._t = t

    def read(self, now: float) -> HipReading | None:
        with self._lock:
            if self._pos is None:
                return None
            vel = self._vel if now - self._t <= self.hold_s else np.zeros(2)
            return HipReading(self._pos.copy(), vel.copy(), self._t)


# --- the browser pad ----------------------------------------------------------------------------


class BrowserPad:
    """The console's on-screen pad as a device: ``JoystickPad(server, pad.on_move, …)``.

    The pad already maps screen offsets to REP-103 (linear, angular) HIPs (``hip_from_pad``); this
    adds the timestamps and velocity every other device has. It cannot render force."""

    can_render_force = False

    def __init__(self, identifier: str = "browser", *, clock: Callable[[], float] = time.monotonic,
                 hold_s: float = 0.05) -> None:
        self._identifier = identifier
        self._clock = clock
        self._sampled = _Sampled(hold_s)

    @property
    def identifier(self) -> str:
        return self._identifier

    def on_move(self, hip: npt.ArrayLike | None) -> None:
        """The pad's callback: a HIP while held, None once released."""
        pos = None if hip is None else np.clip(_vec2(hip, "browser pad"), -1.0, 1.0)
        self._sampled.update(pos, self._clock())

    def read(self) -> HipReading | None:
        return self._sampled.read(self._clock())

    def render(self, force: npt.ArrayLike) -> None:
        """A web page cannot push back on the hand."""


# --- evdev joysticks and gamepads ---------------------------------------------------------------


def _abs_code(value: object, where: str) -> int:
    """An axis code from a number or an evdev name such as ``ABS_Y``."""
    if isinstance(value, bool):
        raise InputError(f"{where}: axis must be an ABS_* name or a code, got {value!r}")
    if isinstance(value, int):
        return value
    if isinstance(value, str):
        from evdev import ecodes

        code = ecodes.ecodes.get(value.strip().upper())
        if code is not None and value.strip().upper().startswith("ABS_"):
            return int(code)
    raise InputError(f"{where}: unknown axis {value!r}; use an ABS_* name (ABS_X, ABS_RY, ABS_HAT0X, …) or a code")


@dataclass(frozen=True)
class AxisMap:
    """One evdev absolute axis feeding one HIP component."""

    code: int
    invert: bool = False


@dataclass(frozen=True)
class EvdevMapping:
    """Which axes make the HIP, and the deadzone (a fraction of the half-range, per axis).

    The default suits a gamepad's left stick: ABS_Y is negative pushed forward and ABS_X negative
    pushed left, so both are inverted to get forward = +linear and left = +angular (REP-103)."""

    linear: AxisMap = field(default_factory=lambda: AxisMap(1, invert=True))  # ABS_Y
    angular: AxisMap = field(default_factory=lambda: AxisMap(0, invert=True))  # ABS_X
    deadzone: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.deadzone) and 0.0 <= self.deadzone < 1.0):
            raise InputError(f"evdev mapping: deadzone must be in [0, 1), got {self.deadzone}")
        if self.linear.code == self.angular.code:
            raise InputError("evdev mapping: linear and angular must be different axes")


def normalise_axis(raw: npt.ArrayLike, lo: float, hi: float, *, deadzone: float = 0.0,
                   invert: bool = False) -> np.ndarray:
    """Raw axis values → [−1, 1]: centre and half-range from the axis limits, then a rescaled
    deadzone ``sign(u)·max(0, |u| − d)/(1 − d)`` (continuous at the deadzone edge and at ±1)."""
    if not hi > lo:
        raise InputError(f"evdev axis: need max > min, got [{lo}, {hi}]")
    u = (2.0 * np.asarray(raw, dtype=float) - (lo + hi)) / (hi - lo)
    u = np.sign(u) * np.maximum(np.abs(u) - deadzone, 0.0) / (1.0 - deadzone)
    return np.clip(-u if invert else u, -1.0, 1.0)


@dataclass(frozen=True)
class DeviceIdentity:
    """What identifies an input device across replugs and reboots (not its event-node number)."""

    name: str
    phys: str
    uniq: str
    vendor: int
    product: int

    @classmethod
    def of(cls, device: Any) -> DeviceIdentity:
        info = device.info
        return cls(name=str(device.name or ""), phys=str(device.phys or ""), uniq=str(device.uniq or ""),
                   vendor=int(info.vendor), product=int(info.product))

    @property
    def vendor_product(self) -> str:
        return f"{self.vendor:04x}:{self.product:04x}"

    @property
    def identifier(self) -> str:
        """``evdev:<vendor:product>:<serial, or port path>:<name>``."""
        return f"evdev:{self.vendor_product}:{self.uniq or self.phys}:{self.name}"


_MATCH_FIELDS = ("uniq", "phys", "vendor_product", "name")


@dataclass(frozen=True)
class DeviceMatch:
    """Fields a device must have, all of them: ``uniq`` (serial), ``phys`` (port path),
    ``vendor_product`` (``"046d:c21d"``), ``name``. Two identical gamepads without serials differ
    only by ``phys``: the USB port they are plugged into."""

    uniq: str | None = None
    phys: str | None = None
    vendor_product: str | None = None
    name: str | None = None

    def __post_init__(self) -> None:
        if all(getattr(self, f) is None for f in _MATCH_FIELDS):
            raise InputError(f"device match: give at least one of {', '.join(_MATCH_FIELDS)}")

    def matches(self, ident: DeviceIdentity) -> bool:
        return all(getattr(self, f) is None or getattr(self, f).lower() == str(getattr(ident, f)).lower()
                   for f in _MATCH_FIELDS)


class EvdevHip:
    """A joystick or gamepad as a HIP device, read from ``evdev`` events.

    ``device`` is an ``evdev.InputDevice`` or anything with its ``name``/``phys``/``uniq``/``info``,
    ``absinfo(code)`` and ``read_loop()``. Events are applied a frame at a time (at each
    ``SYN_REPORT``, as the kernel groups them), stamped with the events' own times; a ``SYN_DROPPED``
    discards the partial frame. When the event stream ends (unplugged) ``read()`` returns None."""

    can_render_force = False  # rumble (EV_FF) is not a force on the hand

    def __init__(self, device: Any, mapping: EvdevMapping | None = None, *,
                 clock: Callable[[], float] = time.time, hold_s: float = 0.05) -> None:
        from evdev import ecodes

        self.device = device
        self.mapping = mapping or EvdevMapping()
        self.identity = DeviceIdentity.of(device)
        self._clock = clock  # evdev stamps events with CLOCK_REALTIME by default: time.time
        self._ev_abs, self._ev_syn = ecodes.EV_ABS, ecodes.EV_SYN
        self._syn_report, self._syn_dropped = ecodes.SYN_REPORT, ecodes.SYN_DROPPED
        m = self.mapping
        self._codes = (m.linear.code, m.angular.code)
        self._invert = (m.linear.invert, m.angular.invert)
        limits, raw = [], []
        for code in self._codes:
            try:
                info = device.absinfo(code)
            except (OSError, KeyError, TypeError) as exc:
                raise InputError(f"evdev {self.identity.identifier}: no absolute axis {code}: {exc}") from None
            limits.append((float(info.min), float(info.max)))
            raw.append(float(info.value))
        self._limits = limits
        self._raw = np.array(raw)  # applied frame
        self._pending = self._raw.copy()  # frame being assembled
        self._sampled = _Sampled(hold_s)
        self._sampled.update(self._position(self._raw), clock())
        self._thread: threading.Thread | None = None
        self.events = 0
        self.frames = 0
        self.dropped_frames = 0
        self.lost = ""

    @property
    def identifier(self) -> str:
        return self.identity.identifier

    def _position(self, raw: np.ndarray) -> np.ndarray:
        return np.array([normalise_axis(raw[i], *self._limits[i], deadzone=self.mapping.deadzone,
                                        invert=self._invert[i]) for i in range(2)])

    def feed(self, event: Any) -> None:
        """Apply one ``InputEvent`` (the reader thread calls this; tests may call it directly)."""
        self.events += 1
        if event.type == self._ev_abs:
            for i, code in enumerate(self._codes):
                if event.code == code:
                    self._pending[i] = float(event.value)
        elif event.type == self._ev_syn:
            if event.code == self._syn_report:
                self.frames += 1
                if not np.array_equal(self._pending, self._raw):
                    self._raw = self._pending.copy()
                    self._sampled.update(self._position(self._raw), float(event.timestamp()))
            elif event.code == self._syn_dropped:
                self.dropped_frames += 1
                self._pending = self._raw.copy()

    def run(self, events: Iterable[Any]) -> None:
        """Apply a stream of events until it ends; its end (or an OSError) means the device is gone."""
        try:
            for event in events:
                self.feed(event)
        except OSError as exc:
            self.lost = f"{self.identifier}: {exc.strerror or exc}"
        else:
            self.lost = f"{self.identifier}: event stream ended"
        self._sampled.update(None, self._clock())

    def start(self) -> EvdevHip:
        """Read the device on a daemon thread (``read_loop`` blocks)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self.run, args=(self.device.read_loop(),),
                                            name=f"tandem-evdev-{self.identity.name[:20]}", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        """Close the device (which ends ``read_loop``) and wait for the reader."""
        close = getattr(self.device, "close", None)
        if close is not None:
            close()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def read(self) -> HipReading | None:
        return self._sampled.read(self._clock())

    def render(self, force: npt.ArrayLike) -> None:
        """Gamepads have no force output."""


# --- network devices ----------------------------------------------------------------------------


class NetworkHip:
    """A HIP published over Zenoh by an external driver, as ``UserInput``/``AssistantInput``.

    Bound by ``sender`` (the driver's stable id): samples from anyone else, out-of-order ``seq``
    and invalid payloads are counted and ignored. Silent for longer than ``timeout_s`` → None.
    Force goes the other way on ``tandem/<chair_id>/state`` (``f_d1`` / ``f_d2``), which a driver
    subscribes to itself, so here ``can_render_force`` is False."""

    can_render_force = False

    def __init__(self, session: Any, chair_id: str, role: Role, *, sender: str, timeout_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if role not in ROLES:
            raise InputError(f"network device: role must be user or assistant, got {role!r}")
        self.chair_id, self.role, self.sender = chair_id, role, sender
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._name = INPUT_KEY[role]
        self._lock = threading.Lock()
        self._last: tuple[np.ndarray, np.ndarray, float] | None = None
        self._order = SequenceGuard()  # per driver session: a restarted driver counts from 0 again
        self.received = 0
        self.rejected: dict[str, int] = {"invalid": 0, "other_sender": 0, "old_seq": 0}
        self._sub = session.declare_subscriber(key(self._name, chair_id), self._on_sample)

    @property
    def identifier(self) -> str:
        return f"zenoh:{self.chair_id}/{self.role}/{self.sender}"

    def _on_sample(self, sample: Any) -> None:  # zenoh thread: short, never raising
        try:
            sender = identity_of(self._name, self.chair_id, str(sample.key_expr))  # who: the key, not the body
            msg = decode(self._name, sample.payload.to_bytes())
        except ProtocolError:
            self.rejected["invalid"] += 1
            return
        with self._lock:
            if sender != self.sender or msg.sender != sender:
                self.rejected["other_sender"] += 1
            elif not self._order.accept(self.role, sender, msg.session, msg.seq):
                self.rejected["old_seq"] += 1
            else:
                self._last = (np.asarray(msg.hip, float), np.asarray(msg.hip_vel, float), self._clock())
                self.received += 1

    def read(self) -> HipReading | None:
        with self._lock:
            last = self._last
        if last is None or self._clock() - last[2] > self.timeout_s:
            return None
        return HipReading(last[0].copy(), last[1].copy(), last[2])

    def render(self, force: npt.ArrayLike) -> None:
        """The driver reads F_d from the chair's state itself."""

    def close(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            sub.undeclare()


# --- devices → the wire -------------------------------------------------------------------------


def _check_rate(rate_hz: float, where: str) -> None:
    if not (math.isfinite(rate_hz) and 0.0 < rate_hz <= MAX_RATE_HZ):
        raise InputError(f"{where}: rate_hz must be in (0, {MAX_RATE_HZ:g}], got {rate_hz}")


class HipPublisher:
    """Publish a device as the user (``cmd/user_input``) or assistant (``cmd/assistant_input``).

    ``link`` is an open :class:`~chair_runtime.transport.ConsoleLink` for the chair. Samples go out
    at ``rate_hz`` (≤ 1 kHz) while the device gives input, nothing while it gives none (the chair's
    watchdog then acts). A device that renders force gets the chair's F_d1 (user) or F_d2
    (assistant) from each state message. An assistant must also take over (``takeover`` query)."""

    def __init__(self, link: Any, device: HipDevice, role: Role, *, sender: str, rate_hz: float = 100.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if role not in ROLES:
            raise InputError(f"device publisher: role must be user or assistant, got {role!r}")
        _check_rate(rate_hz, "device publisher")
        self.link, self.device, self.role, self.sender = link, device, role, sender
        self.period_s = 1.0 / rate_hz
        self._clock = clock
        self._model = UserInput if role == "user" else AssistantInput
        self.session = secrets.randbits(53)  # drawn per publisher: the chair orders seq within it
        self._seq = 0
        self.sent = 0
        self.rendered = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if device.can_render_force:
            link.subscribe("state", self._on_state)

    def _on_state(self, state: ChairState) -> None:
        self.device.render(state.f_d1 if self.role == "user" else state.f_d2)
        self.rendered += 1

    def step(self, _: float = 0.0) -> bool:
        """Read the device once and publish it; False when it gave no input."""
        reading = self.device.read()
        if reading is None:
            return False
        pos = np.clip(reading.pos, -1.0, 1.0)
        self._seq += 1
        self.link.publish(INPUT_KEY[self.role], self._model(
            t=self._clock(), sender=self.sender, session=self.session, seq=self._seq, hip=[float(pos[0]), float(pos[1])],
            hip_vel=[float(reading.vel[0]), float(reading.vel[1])]))
        self.sent += 1
        return True

    def start(self) -> HipPublisher:
        if self._thread is None:
            self._thread = threading.Thread(target=run_periodic, args=(self.period_s, self.step, self._stop),
                                            name=f"tandem-hip-{self.role}", daemon=True)
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def __enter__(self) -> HipPublisher:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the device file: roles bound by identity ---------------------------------------------------


@dataclass(frozen=True)
class EvdevSpec:
    match: DeviceMatch
    mapping: EvdevMapping = field(default_factory=EvdevMapping)
    kind: Literal["evdev"] = "evdev"


@dataclass(frozen=True)
class NetworkSpec:
    sender: str
    timeout_s: float = 0.1
    kind: Literal["network"] = "network"


@dataclass(frozen=True)
class BrowserSpec:
    kind: Literal["browser"] = "browser"


DeviceSpec = EvdevSpec | NetworkSpec | BrowserSpec


def _axis(raw: object, default: AxisMap, where: str) -> AxisMap:
    if raw is None:
        return default
    if not isinstance(raw, dict) or not set(raw) <= {"axis", "invert"} or "axis" not in raw:
        raise InputError(f"{where}: expected {{axis: ABS_*, invert: true|false}}")
    return AxisMap(_abs_code(raw["axis"], f"{where}.axis"), invert=bool(raw.get("invert", False)))


def parse_device_specs(data: object, *, where: str = "devices") -> dict[Role, DeviceSpec]:
    """``{user: {...}, assistant: {...}}`` (either may be absent) → specs; see :func:`load_device_file`."""
    if not isinstance(data, dict) or not data:
        raise InputError(f"{where}: expected a mapping of role (user, assistant) to a device")
    specs: dict[Role, DeviceSpec] = {}
    for role, raw in data.items():
        at = f"{where}.{role}"
        if role not in ROLES:
            raise InputError(f"{at}: unknown role; use user or assistant")
        if not isinstance(raw, dict) or "kind" not in raw:
            raise InputError(f"{at}: expected a mapping with kind: evdev | network | browser")
        kind, allowed = raw["kind"], {"evdev": {"kind", "match", "linear", "angular", "deadzone"},
                                      "network": {"kind", "sender", "timeout_s"}, "browser": {"kind"}}
        if kind not in allowed:
            raise InputError(f"{at}.kind: {kind!r} is not evdev, network or browser")
        unknown = sorted(set(raw) - allowed[kind])
        if unknown:
            raise InputError(f"{at}: unknown key(s) {', '.join(map(str, unknown))} for kind {kind}")
        if kind == "evdev":
            match = raw.get("match")
            if not isinstance(match, dict) or not set(match) <= set(_MATCH_FIELDS):
                raise InputError(f"{at}.match: expected some of {', '.join(_MATCH_FIELDS)}")
            default = EvdevMapping()
            try:
                mapping = EvdevMapping(linear=_axis(raw.get("linear"), default.linear, f"{at}.linear"),
                                       angular=_axis(raw.get("angular"), default.angular, f"{at}.angular"),
                                       deadzone=float(raw.get("deadzone", default.deadzone)))
                spec: DeviceSpec = EvdevSpec(DeviceMatch(**{k: str(v) for k, v in match.items()}), mapping)
            except (InputError, ValueError, TypeError) as exc:
                raise InputError(f"{at}: {exc}") from None
        elif kind == "network":
            if not isinstance(raw.get("sender"), str) or not raw["sender"]:
                raise InputError(f"{at}.sender: the driver's sender id is required")
            spec = NetworkSpec(raw["sender"], float(raw.get("timeout_s", 0.1)))
        else:
            spec = BrowserSpec()
        specs[role] = spec
    if len({s.sender for s in specs.values() if isinstance(s, NetworkSpec)}) < sum(
            isinstance(s, NetworkSpec) for s in specs.values()):
        raise InputError(f"{where}: user and assistant network devices need different senders")
    return specs


def load_device_file(path: str | Path) -> dict[Role, DeviceSpec]:
    """Read a device file (YAML), e.g.::

        devices:
          user:      {kind: evdev, match: {phys: "usb-0000:00:14.0-1/input0"}, deadzone: 0.05,
                      linear: {axis: ABS_Y, invert: true}, angular: {axis: ABS_X, invert: true}}
          assistant: {kind: network, sender: falcon-1}
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML: {' '.join(str(exc).split())[:160]}") from None
    if not isinstance(data, dict) or set(data) != {"devices"}:
        raise InputError(f"{path}: expected exactly one top-level key, devices")
    return parse_device_specs(data["devices"], where=f"{path}: devices")


def bind_roles(specs: Mapping[Role, DeviceSpec], devices: Sequence[Any]) -> dict[Role, Any]:
    """Each evdev role → the one device matching its identity, whatever order ``devices`` is in.

    No match, two matches, or one device matched by both roles is an error: guessing would risk
    giving the assistant's stick to the user."""
    idents = [DeviceIdentity.of(d) for d in devices]
    bound: dict[Role, Any] = {}
    for role, spec in specs.items():
        if not isinstance(spec, EvdevSpec):
            continue
        hits = [i for i, ident in enumerate(idents) if spec.match.matches(ident)]
        if not hits:
            seen = "; ".join(i.identifier for i in idents) or "none"
            raise InputError(f"devices.{role}: no input device matches {spec.match}; present: {seen}")
        if len(hits) > 1:
            raise InputError(f"devices.{role}: {len(hits)} devices match {spec.match} "
                             f"({', '.join(idents[i].identifier for i in hits)}); add phys or uniq")
        bound[role] = devices[hits[0]]
    chosen = [id(d) for d in bound.values()]
    if len(set(chosen)) < len(chosen):
        raise InputError("devices: user and assistant match the same input device")
    return bound


def input_nodes(directory: str | Path = "/dev/input") -> list[str]:
    """Every ``eventN`` node in number order, readable or not (``evdev.list_devices`` silently
    drops the ones we may not open, which would hide a permission problem as "no device")."""
    def number(path: Path) -> int:
        digits = path.name[len("event"):]
        return int(digits) if digits.isdigit() else 1 << 30

    return [str(n) for n in sorted(Path(directory).glob("event*"), key=number)]


@dataclass
class _Opened:
    """The devices we could open, and why the others could not be."""

    devices: list[Any]
    denied: list[str]
    failed: list[str]

    def close(self, keep: Iterable[Any] = ()) -> None:
        kept = {id(d) for d in keep}
        for d in self.devices:
            if id(d) not in kept:
                d.close()

    def why_not(self) -> str:
        """A hint for a failed binding: unreadable nodes, or no nodes at all."""
        if self.denied:
            return (f"no permission to read {', '.join(self.denied)} "
                    "(add yourself to group input: sudo usermod -aG input $USER, then log in again)")
        if not self.devices and not self.failed:
            return "no /dev/input/event* nodes on this machine"
        return ""


def _open_all(paths: Callable[[], Iterable[str]] | None, opener: Callable[[str], Any] | None) -> _Opened:
    import evdev

    opened = _Opened([], [], [])
    for path in (paths or input_nodes)():
        try:
            opened.devices.append((opener or evdev.InputDevice)(path))
        except PermissionError:
            opened.denied.append(path)
        except OSError:  # gone between listing and opening, or not an input device
            opened.failed.append(path)
    return opened


def open_evdev_devices(specs: Mapping[Role, DeviceSpec], *,
                       paths: Callable[[], Iterable[str]] | None = None,
                       opener: Callable[[str], Any] | None = None) -> dict[Role, EvdevHip]:
    """Open every input device, bind the evdev roles by identity, close the others, start readers."""
    if not any(isinstance(s, EvdevSpec) for s in specs.values()):
        return {}
    opened = _open_all(paths, opener)
    try:
        bound = bind_roles(specs, opened.devices)
    except InputError as exc:
        opened.close()
        hint = opened.why_not()
        raise InputError(f"{exc}; {hint}" if hint else str(exc)) from None
    opened.close(keep=bound.values())
    return {role: EvdevHip(dev, specs[role].mapping).start() for role, dev in bound.items()}  # type: ignore[union-attr]


def is_gamepad(device: Any) -> bool:
    """A joystick or gamepad as udev's ``ID_INPUT_JOYSTICK`` sees one: X and Y axes and joystick or
    gamepad buttons, and no touch (which would make it a touchpad or tablet)."""
    from evdev import ecodes

    try:
        caps = device.capabilities(absinfo=False)
    except (OSError, AttributeError):
        return False
    axes, keys = set(caps.get(ecodes.EV_ABS, ())), set(caps.get(ecodes.EV_KEY, ()))
    buttons = any(ecodes.BTN_JOYSTICK <= k <= ecodes.BTN_THUMBR for k in keys)
    return {ecodes.ABS_X, ecodes.ABS_Y} <= axes and buttons and ecodes.BTN_TOUCH not in keys


def open_gamepad(name_contains: str | None = None, *, mapping: EvdevMapping | None = None,
                 paths: Callable[[], Iterable[str]] | None = None,
                 opener: Callable[[str], Any] | None = None) -> EvdevHip:
    """The first gamepad (in event-node order) whose name contains ``name_contains``, started.

    The one-gamepad shortcut: with one pad there is no order to get wrong; with two, use a device
    file (:func:`load_device_file`), which binds each role by identity."""
    opened = _open_all(paths, opener)
    wanted = (name_contains or "").lower()
    pads = [d for d in opened.devices if is_gamepad(d) and wanted in str(d.name or "").lower()]
    if not pads:
        opened.close()
        which = f"gamepad with {name_contains!r} in its name" if name_contains else "gamepad"
        seen = "; ".join(DeviceIdentity.of(d).identifier for d in opened.devices)
        parts = [f"readable devices: {seen}" if seen else "", opened.why_not()]
        raise InputError(f"no {which} (ABS_X/ABS_Y axes and joystick buttons): "
                         + ("; ".join(x for x in parts if x) or "no input device could be opened"))
    opened.close(keep=pads[:1])
    return EvdevHip(pads[0], mapping).start()


class ReleasedAtCentre:
    """An assistant's gamepad whose centred stick means "hand off", as releasing the console's pad.

    A gamepad stick springs back to centre when let go, so a centred stick would otherwise hold
    HIP2 at zero and fight the user; instead it reads as no input, and the chair's watchdog
    releases HIP2 after 200 ms (the existing safety rule) until the stick moves again."""

    def __init__(self, device: HipDevice) -> None:
        self.device = device

    @property
    def identifier(self) -> str:
        return self.device.identifier

    @property
    def can_render_force(self) -> bool:
        return self.device.can_render_force

    def read(self) -> HipReading | None:
        r = self.device.read()
        return None if r is None or not np.any(r.pos) else r

    def render(self, force: npt.ArrayLike) -> None:
        self.device.render(force)

    def close(self) -> None:
        getattr(self.device, "close", lambda: None)()


class DeviceRig:
    """Devices driving one chair by role: each local device published by a :class:`HipPublisher`,
    and the assistant — a local device or an external driver's ``sender`` — taking over HIP2 as the
    console's "take over" button does.

    Opened before the chair is reached (so a missing gamepad fails before anything starts), then
    :meth:`start` ed on a link once it is."""

    def __init__(self, local: Mapping[Role, HipDevice], remote: Mapping[Role, str] | None = None, *,
                 sender_prefix: str = "gamepad", rate_hz: float = 200.0) -> None:
        _check_rate(rate_hz, "devices")
        both = set(local) & set(remote or {})
        if both:
            raise InputError(f"devices: {', '.join(sorted(both))} given twice")
        self.local = {role: ReleasedAtCentre(d) if role == "assistant" else d for role, d in local.items()}
        self.remote = dict(remote or {})
        self.senders: dict[Role, str] = {role: f"{sender_prefix}-{role}" for role in self.local}
        self.senders.update(self.remote)
        self.rate_hz = rate_hz
        self.publishers: list[HipPublisher] = []

    @classmethod
    def from_specs(cls, specs: Mapping[Role, DeviceSpec], *, paths: Callable[[], Iterable[str]] | None = None,
                   opener: Callable[[str], Any] | None = None, **kwargs: Any) -> DeviceRig:
        """A device file's roles: evdev opened and bound by identity, network by sender; a browser
        assistant is the console's own pad (nothing to do here), and a console's pad is never the user's."""
        if isinstance(specs.get("user"), BrowserSpec):
            raise InputError("devices.user: kind browser: the console's pad drives the assistant only")
        remote = {role: s.sender for role, s in specs.items() if isinstance(s, NetworkSpec)}
        return cls(open_evdev_devices(specs, paths=paths, opener=opener), remote, **kwargs)

    @property
    def drives_user(self) -> bool:
        """The chair must take HIP1 from ``cmd/user_input`` instead of its simulated user."""
        return "user" in self.senders

    def start(self, link: Any, *, timeout_s: float = 10.0) -> DeviceRig:
        """Take over as the assistant (if there is one), then publish the local devices."""
        if "assistant" in self.senders:
            reply = link.query("takeover", TakeOverRequest(sender=self.senders["assistant"]), timeout_s=timeout_s)
            if not reply.ok:
                raise InputError(f"devices.assistant: the chair refused the take-over: {reply.reason}")
        for role, device in self.local.items():
            self.publishers.append(HipPublisher(link, device, role, sender=self.senders[role],
                                                rate_hz=self.rate_hz).start())
        return self

    def describe(self) -> list[str]:
        """One line per role, for the console output."""
        lines = [f"{role}: {d.identifier} as {self.senders[role]}" for role, d in self.local.items()]
        return lines + [f"{role}: network driver {sender}" for role, sender in self.remote.items()]

    def close(self) -> None:
        """Stop publishing, then close the devices (once)."""
        for pub in self.publishers:
            pub.close()
        self.publishers = []
        local, self.local = self.local, {}
        for device in local.values():
            getattr(device, "close", lambda: None)()

    def __enter__(self) -> DeviceRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
