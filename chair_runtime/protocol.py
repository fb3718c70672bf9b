"""The wire protocol: every message Tandem sends or records, in one place.

Messages are pydantic models encoded as JSON. Each carries a schema name (``tandem.<Model>``)
and the protocol version, so a recording or a peer from another version is recognised rather
than misread. Vectors are 2-element lists in (linear, angular) order for joystick-space
quantities and (x, y, yaw) for poses. Non-finite numbers are rejected at the boundary.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator, model_validator

from tandem.chair_runtime.modes import AssistSource, Feedback, Hip2Source, LocalisationHealth
from tandem.chair_runtime.scan import LaserScan

if TYPE_CHECKING:
    from tandem.map_tools.grid import OccupancyGrid

PROTOCOL_VERSION = 1


def _finite(values: list[float]) -> list[float]:
    if not all(math.isfinite(v) for v in values):
        raise ValueError("values must be finite")
    return values


def _finite_scalar(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("value must be finite")
    return value


Finite = Annotated[float, AfterValidator(_finite_scalar)]
WireAssist = Annotated[AssistSource, Strict(False)]  # the enum's value on the wire ("human"), nothing else
WireFeedback = Annotated[Feedback, Strict(False)]
WireHip2Source = Annotated[Hip2Source, Strict(False)]
WireLocalisationHealth = Annotated[LocalisationHealth, Strict(False)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2), AfterValidator(_finite)]
Pose2 = Annotated[list[float], Field(min_length=3, max_length=3), AfterValidator(_finite)]
Scale = Annotated[float, Field(ge=0.0, le=1.0)]  # a fraction of a command: 1 untouched, 0 held


class Message(BaseModel):
    """Base of every protocol message: strict, frozen, JSON-encodable.

    Strict: no string → number, no number → bool, no bool → int (an E-stop with ``"engaged":
    "no"`` must not reset it). Only the enums take their wire value, a string: JSON has no enums."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    schema_name: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        cls.schema_name = f"tandem.{cls.__name__}"

    @classmethod
    def json_schema(cls) -> dict:
        schema = cls.model_json_schema()
        schema["$id"] = f"{cls.schema_name}/v{PROTOCOL_VERSION}"
        return schema


class SessionInfo(Message):
    """What a session was: who drove, where, under which condition and protocol phase."""

    protocol_version: int = PROTOCOL_VERSION
    software_version: str
    subject: int
    seed: int
    track: str
    feedback: WireFeedback
    assist: WireAssist
    phase: str = "session"
    world: str = ""
    map_yaml: str = ""
    assistant: int | None = None
    model: str = ""
    v_max: Finite
    w_max: Finite
    started_unix: Finite = 0.0
    safety_layer: bool = False  # the laser safety layer limited the commands (off in the paper)
    supervised: bool = False  # in assist learned, the assistant supervised the policy and could take over
    unmapped: int = Field(default=0, ge=0)  # boxes in the simulated world its map does not show (a map out of date)


class HapticsSample(Message):
    """Both haptic interaction points, the negotiated point and the five forces (eq. 1–2, 8)."""

    t: Finite
    hip1: Vec2
    hip1_vel: Vec2
    hip2: Vec2
    hip2_vel: Vec2
    nip: Vec2
    nip_vel: Vec2
    f_h1n: Vec2
    f_h2n: Vec2
    f_on: Vec2
    f_d1: Vec2
    f_d2: Vec2
    user_intent: Vec2
    assistant_intent: Vec2
    command: Vec2  # what the chair was sent: the negotiated command × limit_scale
    assistant_active: bool
    limit_scale: Scale = 1.0  # the safety layer's least scale this tick (1: it did not act)
    hip2_source: WireHip2Source | None = None  # who drove HIP₂ this tick (None: a log from before it was kept)


class ChairSample(Message):
    """Chair motion: ground truth (simulation), odometry, measured velocity, contacts."""

    t: Finite
    pose: Pose2
    odom_pose: Pose2
    velocity: Vec2
    imu_yaw_rate: Finite
    collisions: int
    in_contact: bool
    clearance_m: Finite


class LapEvent(Message):
    """A completed lap: the bell rings."""

    t: Finite
    lap: int
    track: str
    start_t: Finite
    lap_time_s: Finite
    collisions: int


# =============================================================================================
# Live messages: chair ⇄ console over Zenoh (SPEC §6). Everything below is the wire format of the
# running system; the recorder keeps using the models above.
# =============================================================================================

MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
"""Largest payload ``decode`` accepts: a camera frame or a map fits, a flood does not."""


def _in_unit_box(values: list[float]) -> list[float]:
    if not all(-1.0 <= v <= 1.0 for v in values):
        raise ValueError("HIP positions must lie in [-1, 1]")
    return values


def _positive(value: float) -> float:
    if not value > 0.0:
        raise ValueError("value must be > 0")
    return value


Hip2 = Annotated[Vec2, AfterValidator(_in_unit_box)]
Positive = Annotated[Finite, AfterValidator(_positive)]
IDENTITY_PATTERN = r"^[A-Za-z0-9_.:-][A-Za-z0-9_.:@-]{0,63}$"
"""A sender id, which is also the last chunk of every console→chair key: no wildcard or separator,
and no leading ``@`` (zenoh's verbatim chunks, which a ``*`` subscription never matches)."""
SenderId = Annotated[str, Field(min_length=1, max_length=64, pattern=IDENTITY_PATTERN)]
MAX_SEQ = 2**53 - 1
"""Largest sequence number or session id: JSON's exact integers (a browser reads them unrounded)."""
Cov3 = Annotated[list[float], Field(min_length=9, max_length=9), AfterValidator(_finite)]


class ProtocolError(ValueError):
    """A payload that is not a valid message for its key. The text is one line naming why."""


class ChairHealth(Message):
    """What the safety supervisor decided and how many inputs it refused, at one control tick."""

    estop: bool = False
    chair_stopped: bool = False
    assistant_released: bool = False
    localised: bool = False
    localisation: WireLocalisationHealth = LocalisationHealth.NONE  # converged | uncertain | lost | none
    beams_explained: Scale = 0.0  # share of the last scan's beams the map explains from the estimate
    twins: int = Field(default=0, ge=0)  # other places that fit the scans and that the scans have not yet ruled out
    controller: str = ""
    reason: str = ""
    counters: dict[str, int] = Field(default_factory=dict)


class ChairState(Message):
    """The chair at the control rate: pose estimate, both HIPs, the NIP, forces, command, mode."""

    t: Finite
    seq: int = Field(ge=0)
    pose: Pose2
    pose_cov: Cov3  # row-major 3×3 over (x, y, yaw)
    hip1: Vec2
    hip2: Vec2
    nip: Vec2
    f_h1n: Vec2
    f_h2n: Vec2
    f_on: Vec2
    f_d1: Vec2
    f_d2: Vec2
    command: Vec2  # (linear, angular) in m/s, rad/s after deadband and scaling
    velocity: Vec2  # measured (linear, angular)
    assist: WireAssist
    feedback: WireFeedback
    hip2_source: WireHip2Source = Hip2Source.NOBODY  # who drives HIP₂ now (the mode says who may)
    safety_layer: bool = False  # the laser safety layer is on
    limit_scale: Scale = 1.0  # its scale of the negotiated command now (1: not limiting)
    health: ChairHealth = Field(default_factory=ChairHealth)


class Particles(Message):
    """A downsampled particle cloud: poses (x, y, yaw) in the map frame and their weights."""

    t: Finite
    poses: list[Pose2] = Field(max_length=20000)
    weights: list[Finite] = Field(max_length=20000)

    @model_validator(mode="after")
    def _same_length(self) -> Particles:
        if len(self.poses) != len(self.weights):
            raise ValueError(f"{len(self.poses)} poses but {len(self.weights)} weights")
        if any(w < 0.0 for w in self.weights):
            raise ValueError("weights must be >= 0")
        return self


class CombinedScan(Message):
    """The merged 360° scan in base_link. JSON has no inf/NaN, so REP-117 values travel as
    ``null`` in ``ranges`` with the indices of +inf and −inf listed; any other null is NaN."""

    t: Finite
    frame: str = "base_link"
    angle_min: Finite
    angle_increment: Positive
    range_min: Finite
    range_max: Positive
    ranges: list[Finite | None] = Field(max_length=20000)
    pos_inf: list[int] = Field(default_factory=list)
    neg_inf: list[int] = Field(default_factory=list)

    @model_validator(mode="after")
    def _masks_point_at_nulls(self) -> CombinedScan:
        for idx in (*self.pos_inf, *self.neg_inf):
            if not 0 <= idx < len(self.ranges) or self.ranges[idx] is not None:
                raise ValueError(f"non-finite index {idx} does not point at a null range")
        if set(self.pos_inf) & set(self.neg_inf):
            raise ValueError("an index is listed as both +inf and -inf")
        return self

    @classmethod
    def from_scan(cls, scan: LaserScan, *, t: float | None = None) -> CombinedScan:
        r = np.asarray(scan.ranges, dtype=float)
        finite = np.isfinite(r)
        return cls(
            t=scan.stamp if t is None else t,
            frame=scan.frame,
            angle_min=scan.angle_min,
            angle_increment=scan.angle_increment,
            range_min=scan.range_min,
            range_max=scan.range_max,
            ranges=[float(v) if ok else None for v, ok in zip(r.tolist(), finite.tolist())],
            pos_inf=np.flatnonzero(np.isposinf(r)).tolist(),
            neg_inf=np.flatnonzero(np.isneginf(r)).tolist(),
        )

    def to_scan(self) -> LaserScan:
        r = np.array([np.nan if v is None else v for v in self.ranges], dtype=float)
        r[np.asarray(self.pos_inf, dtype=int)] = np.inf
        r[np.asarray(self.neg_inf, dtype=int)] = -np.inf
        return LaserScan(r, self.angle_min, self.angle_increment, self.range_min, self.range_max,
                         stamp=self.t, frame=self.frame)


def _b64(value: str) -> bytes:
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise ValueError(f"not standard base64: {exc}") from None


class CameraFrame(Message):
    """One front-camera image as a base64 JPEG (standard alphabet, as Foxglove expects)."""

    t: Finite
    frame: str = "camera"
    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    jpeg_b64: str

    @field_validator("jpeg_b64")
    @classmethod
    def _is_jpeg(cls, value: str) -> str:
        if not _b64(value).startswith(b"\xff\xd8"):
            raise ValueError("payload is not a JPEG (no SOI marker)")
        return value

    @property
    def jpeg(self) -> bytes:
        return base64.b64decode(self.jpeg_b64)


class _DeviceInput(Message):
    """A haptic device sample: HIP position in [-1, 1]² and velocity, (linear, angular) order.

    ``session`` is drawn at random when the publisher starts and ``seq`` rises by one per sample
    within it, so a receiver orders samples per (sender, session): a restarted device (a new
    session, ``seq`` from 0 again) is not refused as out of order, and a wild ``seq`` spoils only
    its own session. Both are at most :data:`MAX_SEQ`.
    """

    t: Finite
    sender: SenderId
    session: int = Field(ge=0, le=MAX_SEQ)
    seq: int = Field(ge=0, le=MAX_SEQ)
    hip: Hip2
    hip_vel: Vec2


class AssistantInput(_DeviceInput):
    """The remote assistant's device (HIP2)."""


class UserInput(_DeviceInput):
    """The user's device (HIP1) when it is networked rather than wired to the chair."""


class ModeRequest(Message):
    """Switch the assistance source and the user's feedback condition (SPEC §2.3)."""

    sender: SenderId
    assist: WireAssist
    feedback: WireFeedback


class TakeOverRequest(Message):
    """Ask to become the one assistant whose inputs drive HIP2.

    Refused while another assistant is in control, unless ``force`` (logged as a safety event)."""

    sender: SenderId
    force: bool = False


class ReleaseRequest(Message):
    """The controlling assistant hands back control: HIP2 is released at once, not after the
    watchdog, and nobody drives it until the next explicit take-over."""

    sender: SenderId


class InitialPoseRequest(Message):
    """Seed AMCL: a pose in the map frame with a Gaussian spread (σ in m and rad)."""

    sender: SenderId
    pose: Pose2
    std_xy: Positive = 0.5
    std_yaw: Positive = 0.25


class RecordingRequest(Message):
    """Start or stop the session recorder."""

    sender: SenderId
    action: Literal["start", "stop"]
    label: str = Field(default="", max_length=200)


class TrainRequest(Message):
    """Fit the GP policy on a recorded demonstration, as `tandem train REC [--lap N]` would.

    lap: the logged lap number to train on; omitted or null: every completed lap."""

    sender: SenderId
    recording: str = Field(min_length=1, max_length=500)
    lap: int | None = Field(default=None, ge=1)


class StatusRequest(Message):
    """Ask the chair what it is doing."""

    sender: SenderId = "anonymous"


class MapRequest(Message):
    """Ask the chair for its map."""

    sender: SenderId = "anonymous"


class StatusReply(Message):
    """The answer to every request: whether it was accepted, why not, and the chair's mode."""

    ok: bool
    reason: str = ""
    chair_id: str = ""
    protocol_version: int = PROTOCOL_VERSION
    assist: WireAssist = AssistSource.NONE
    feedback: WireFeedback = Feedback.HAPTIC
    controller: str = ""
    recording: bool = False
    estop: bool = False


class MapReply(Message):
    """A ROS-like occupancy grid: int8 cells row-major from the bottom row, base64 encoded."""

    width: int = Field(gt=0, le=20000)
    height: int = Field(gt=0, le=20000)
    resolution: Positive
    origin: Pose2
    data_b64: str

    @model_validator(mode="after")
    def _size_matches(self) -> MapReply:
        n = len(_b64(self.data_b64))
        if n != self.width * self.height:
            raise ValueError(f"data holds {n} cells, width × height is {self.width * self.height}")
        return self

    @classmethod
    def from_grid(cls, grid: OccupancyGrid) -> MapReply:
        data = base64.b64encode(np.ascontiguousarray(grid.cells, dtype=np.int8).tobytes()).decode()
        return cls(width=grid.width, height=grid.height, resolution=grid.resolution,
                   origin=list(grid.origin), data_b64=data)

    def to_grid(self) -> OccupancyGrid:
        from tandem.map_tools.grid import OccupancyGrid

        cells = np.frombuffer(base64.b64decode(self.data_b64), dtype=np.int8).reshape(self.height, self.width)
        return OccupancyGrid(cells.copy(), self.resolution, tuple(self.origin))  # type: ignore[arg-type]


class EStop(Message):
    """Emergency stop: ``engaged`` latches it; only an explicit ``engaged=False`` resets it."""

    sender: SenderId
    engaged: bool = True
    reason: str = Field(default="", max_length=200)


class SafetyTransition(Message):
    """The safety decision changed (sent at once from the 1 kHz loop, not at the state's 20 Hz):
    ``kind`` names the new state, ``t`` is the chair's clock when it was decided. A forced
    take-over (``takeover_forced``: ``controller`` is who forced it) goes out the moment it is
    granted, so the console that lost control knows at once."""

    t: Finite
    kind: Literal["chair_stopped", "chair_moving", "assistant_released", "assistant_engaged", "takeover_forced"]
    controller: str = Field(default="", max_length=64)
    reason: str = Field(default="", max_length=400)


# --- key expressions -----------------------------------------------------------------------

CHAIR_TO_CONSOLE = "chair→console"
CONSOLE_TO_CHAIR = "console→chair"


@dataclass(frozen=True)
class KeySpec:
    """One key expression of the live protocol.

    ``kind`` is ``put`` (a stream or event), ``queryable`` (request ``model`` → ``reply``) or
    ``liveliness`` (a token, no payload). ``role`` is the least role that may use it from a
    console: ``viewer`` keys are readable by everyone, ``assistant`` keys command the chair.
    ``control`` streams are sent with congestion control BLOCK; the others may drop.
    ``max_bytes`` bounds a payload (a put's message or a query's request) by what the message can
    be: a joystick sample is a few hundred bytes, only the map and camera are large.
    """

    template: str
    direction: str
    rate: str
    model: type[Message] | None
    kind: Literal["put", "queryable", "liveliness"]
    role: Literal["viewer", "assistant"]
    control: bool = True
    reply: type[Message] | None = None
    max_bytes: int = MAX_PAYLOAD_BYTES  # checked before parsing: a flood of big payloads costs no decode

    @property
    def per_sender(self) -> bool:
        """Console→chair keys end in the sender: the chair reads who is talking from the key."""
        return "{sender}" in self.template

    def key(self, chair_id: str, sender: str = "*") -> str:
        return self.template.format(chair_id=chair_id, sender=sender) if self.per_sender \
            else self.template.format(chair_id=chair_id)


INPUT_MAX_BYTES = 1024
"""A device sample at its largest (64-character sender, 17-digit floats) is about 300 B."""
REQUEST_MAX_BYTES = 8192
"""An E-stop or a request at its largest (a 500-character path, JSON-escaped) is under 7 KB."""

_REQ = REQUEST_MAX_BYTES

KEYS: dict[str, KeySpec] = {
    "state": KeySpec("tandem/{chair_id}/state", CHAIR_TO_CONSOLE, "control rate (20 Hz)", ChairState, "put", "viewer"),
    "safety": KeySpec("tandem/{chair_id}/safety", CHAIR_TO_CONSOLE, "on each change (1 kHz loop)", SafetyTransition,
                      "put", "viewer", control=False),  # never blocks the 1 kHz loop; the state repeats it
    "particles": KeySpec("tandem/{chair_id}/particles", CHAIR_TO_CONSOLE, "5 Hz", Particles, "put", "viewer", control=False),
    "scan": KeySpec("tandem/{chair_id}/scan", CHAIR_TO_CONSOLE, "10 Hz", CombinedScan, "put", "viewer"),
    "camera": KeySpec("tandem/{chair_id}/camera", CHAIR_TO_CONSOLE, "10 Hz", CameraFrame, "put", "viewer", control=False),
    "lap": KeySpec("tandem/{chair_id}/lap", CHAIR_TO_CONSOLE, "per lap", LapEvent, "put", "viewer"),
    "alive": KeySpec("tandem/{chair_id}/alive", CHAIR_TO_CONSOLE, "liveliness", None, "liveliness", "viewer"),
    "assistant_input": KeySpec("tandem/{chair_id}/cmd/assistant_input/{sender}", CONSOLE_TO_CHAIR, "100 Hz", AssistantInput,
                               "put", "assistant", max_bytes=INPUT_MAX_BYTES),
    "user_input": KeySpec("tandem/{chair_id}/cmd/user_input/{sender}", CONSOLE_TO_CHAIR, "100 Hz", UserInput,
                          "put", "assistant", max_bytes=INPUT_MAX_BYTES),
    "estop": KeySpec("tandem/{chair_id}/cmd/estop/{sender}", CONSOLE_TO_CHAIR, "event", EStop, "put", "assistant", max_bytes=_REQ),
    "mode": KeySpec("tandem/{chair_id}/srv/mode/{sender}", CONSOLE_TO_CHAIR, "on request", ModeRequest,
                    "queryable", "assistant", reply=StatusReply, max_bytes=_REQ),
    "takeover": KeySpec("tandem/{chair_id}/srv/takeover/{sender}", CONSOLE_TO_CHAIR, "on request", TakeOverRequest,
                        "queryable", "assistant", reply=StatusReply, max_bytes=_REQ),
    "release": KeySpec("tandem/{chair_id}/srv/release/{sender}", CONSOLE_TO_CHAIR, "on request", ReleaseRequest,
                       "queryable", "assistant", reply=StatusReply, max_bytes=_REQ),
    "initial_pose": KeySpec("tandem/{chair_id}/srv/initial_pose/{sender}", CONSOLE_TO_CHAIR, "on request", InitialPoseRequest,
                            "queryable", "assistant", reply=StatusReply, max_bytes=_REQ),
    "recording": KeySpec("tandem/{chair_id}/srv/recording/{sender}", CONSOLE_TO_CHAIR, "on request", RecordingRequest,
                         "queryable", "assistant", reply=StatusReply, max_bytes=_REQ),
    "train": KeySpec("tandem/{chair_id}/srv/train/{sender}", CONSOLE_TO_CHAIR, "on request", TrainRequest,
                     "queryable", "assistant", reply=StatusReply, max_bytes=_REQ),
    "status": KeySpec("tandem/{chair_id}/info/status/{sender}", CONSOLE_TO_CHAIR, "on request", StatusRequest,
                      "queryable", "viewer", reply=StatusReply, max_bytes=_REQ),
    "map": KeySpec("tandem/{chair_id}/info/map/{sender}", CONSOLE_TO_CHAIR, "on request", MapRequest,
                   "queryable", "viewer", reply=MapReply, max_bytes=_REQ),
}

_CHAIR_ID = r"^[A-Za-z0-9_-]{1,64}$"


def key(name: str, chair_id: str, sender: str | None = None) -> str:
    """The key expression of ``name`` for one chair (``key("state", "arta") == "tandem/arta/state"``).

    Console→chair keys end in the sender (``key("mode", "arta", "ot1") ==
    "tandem/arta/srv/mode/ot1"``); without one, the ``*`` pattern every sender's key matches (what
    the chair subscribes to). Under access control each account may only use keys ending in its
    own name, so that last chunk is who is talking."""
    if name not in KEYS:
        raise ProtocolError(f"unknown key name {name!r}; known: {', '.join(KEYS)}")
    if not re.match(_CHAIR_ID, chair_id):
        raise ProtocolError(f"chair id {chair_id!r} must be 1–64 letters, digits, '_' or '-'")
    spec = KEYS[name]
    if sender is None or not spec.per_sender:
        return spec.key(chair_id)
    check_identity(sender, where=f"{name}: ")
    return spec.key(chair_id, sender)


def check_identity(sender: str, *, where: str = "") -> str:
    """``sender`` when it can be a key's last chunk (a sender id), else a ``ProtocolError``."""
    if not isinstance(sender, str) or not re.fullmatch(IDENTITY_PATTERN, sender):
        raise ProtocolError(f"{where}sender {str(sender)[:80]!r} must be 1–64 of [A-Za-z0-9_.:@-], not starting with '@'")
    return sender


def identity_of(name: str, chair_id: str, key_expr: str) -> str:
    """Who sent what arrived on ``key_expr`` for key ``name``: its last chunk, checked to be one
    sender id (a wildcard or another key's expression is refused with a ``ProtocolError``)."""
    prefix = KEYS[name].key(chair_id, "")  # the sender is always the last chunk
    if not key_expr.startswith(prefix):
        raise ProtocolError(f"{name}: key {key_expr[:120]!r} is not under {prefix}")
    return check_identity(key_expr[len(prefix):], where=f"{name}: key {key_expr[:120]!r}: ")


def encode(message: Message) -> bytes:
    """The wire form: ``{"schema": "tandem.X", "version": 1, "data": {...}}`` as UTF-8 JSON."""
    envelope = {"schema": message.schema_name, "version": PROTOCOL_VERSION, "data": message.model_dump(mode="json")}
    return json.dumps(envelope, separators=(",", ":"), allow_nan=False).encode()


def _reject_constant(token: str) -> float:
    raise ValueError(f"non-finite number {token}")


def check_size(n_bytes: int, max_bytes: int, *, where: str) -> None:
    """Refuse a payload by its length alone, before it is copied or parsed."""
    if n_bytes > max_bytes:
        raise ProtocolError(f"{where}payload of {n_bytes} B exceeds {max_bytes} B")


def decode_as(model: type[Message], payload: bytes, *, what: str = "") -> Message:
    """Validate ``payload`` as ``model``; any failure is a ``ProtocolError`` with a one-line reason."""
    where = f"{what or model.schema_name}: "
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"{where}payload must be bytes, got {type(payload).__name__}")
    check_size(len(payload), MAX_PAYLOAD_BYTES, where=where)
    try:
        envelope = json.loads(bytes(payload), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError(f"{where}not JSON: {_one_line(str(exc))}") from None
    if not isinstance(envelope, dict) or set(envelope) != {"schema", "version", "data"}:
        raise ProtocolError(f"{where}expected an object with exactly schema, version, data")
    if envelope["schema"] != model.schema_name:
        raise ProtocolError(f"{where}schema {str(envelope['schema'])[:80]!r} is not {model.schema_name!r}")
    if envelope["version"] != PROTOCOL_VERSION or isinstance(envelope["version"], bool):
        raise ProtocolError(f"{where}protocol version {str(envelope['version'])[:20]} is not {PROTOCOL_VERSION}")
    try:
        return model.model_validate(envelope["data"])
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ())) or "data"
        raise ProtocolError(f"{where}{loc}: {_one_line(first.get('msg', 'invalid'))}") from None
    except (ValueError, TypeError, RecursionError) as exc:  # validators raising outside pydantic's net
        raise ProtocolError(f"{where}{_one_line(str(exc))}") from None


def decode(name: str, payload: bytes) -> Message:
    """Decode what arrives on key ``name`` (a put's message, or a queryable's request)."""
    spec = KEYS.get(name)
    if spec is None or spec.model is None:
        raise ProtocolError(f"key {name!r} carries no message")
    check_size(len(payload), spec.max_bytes, where=f"{name}: ")
    return decode_as(spec.model, payload, what=name)


def decode_reply(name: str, payload: bytes) -> Message:
    """Decode a queryable's reply on key ``name``."""
    spec = KEYS.get(name)
    if spec is None or spec.reply is None:
        raise ProtocolError(f"key {name!r} has no reply")
    return decode_as(spec.reply, payload, what=f"{name} reply")


def _one_line(text: str) -> str:
    return " ".join(text.split())[:200]


def protocol_table() -> list[dict]:
    """Every key with its direction, rate, kind and JSON schemas: what `tandem protocol` prints."""
    rows = []
    for name, spec in KEYS.items():
        rows.append({
            "name": name,
            "key": spec.template,
            "direction": spec.direction,
            "rate": spec.rate,
            "kind": spec.kind,
            "role": spec.role,
            "congestion_control": "block" if spec.control else "drop",
            "max_bytes": spec.max_bytes,
            "schema": spec.model.json_schema() if spec.model else None,
            "reply_schema": spec.reply.json_schema() if spec.reply else None,
        })
    return rows
