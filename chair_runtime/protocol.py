"""The wire protocol: every message Tandem sends or records, in one place.

Messages are pydantic models encoded as JSON. Each carries a schema name (``tandem.<Model>``)
and the protocol version, so a recording or a peer from another version is recognised rather
than misread. Vectors are 2-element lists in (linear, angular) order for joystick-space
quantities and (x, y, yaw) for poses. Non-finite numbers are rejected at the boundary.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Annotated, ClassVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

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
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2), AfterValidator(_finite)]
Pose2 = Annotated[list[float], Field(min_length=3, max_length=3), AfterValidator(_finite)]


class Message(BaseModel):
    """Base of every protocol message: strict, frozen, JSON-encodable."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    schema_name: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        cls.schema_name = f"tandem.{cls.__name__}"

    @classmethod
    def json_schema(cls) -> dict:
        schema = cls.model_json_schema()
        schema["$id"] = f"{cls.schema_name}/v{PROTOCOL_VERSION}"
        return schema


class AssistSource(str, Enum):
    NONE = "none"
    HUMAN = "human"
    LEARNED = "learned"


class Feedback(str, Enum):
    HAPTIC = "haptic"
    NONE = "none"


class SessionInfo(Message):
    """What a session was: who drove, where, under which condition and protocol phase."""

    protocol_version: int = PROTOCOL_VERSION
    software_version: str
    subject: int
    seed: int
    track: str
    feedback: Feedback
    assist: AssistSource
    phase: str = "session"
    world: str = ""
    map_yaml: str = ""
    assistant: int | None = None
    model: str = ""
    v_max: Finite
    w_max: Finite
    started_unix: Finite = 0.0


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
    command: Vec2
    assistant_active: bool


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
