"""A ROS 2 chair through zenoh-bridge-ros2dds: laser scans, odometry and IMU in, cmd_vel out.

The bridge routes each ROS topic to a Zenoh key of the same name without the leading slash
(``/scan`` → ``scan``), prefixed by the bridge's namespace when it has one (``--namespace /chair1``
→ ``chair1/scan``), and carries the raw CDR bytes (4-byte encapsulation header + little-endian
body) that ``rosbags`` reads and writes. Nothing here needs a ROS installation.

:class:`Ros2ChairIO` is the runtime's view of the chair: the latest laser scans merged by the
:class:`~chair_runtime.localisation.combiner.LaserCombiner` (motion-compensated with odometry),
the odometry pose and twist, the IMU yaw rate, and ``send_command`` turning the negotiated
(linear, angular) command in [−1, 1] into a ``geometry_msgs/Twist`` — deadband (SPEC §2.1), then
``v_max`` / ``w_max``. The CDR codecs are pure functions; bad payloads are counted, never raised
into zenoh's threads. :meth:`Ros2ChairIO.stale_reason` says when odometry or a laser has gone quiet
(arrival on the local clock, not the chair's header stamps, which may run on another clock), so the
runtime stops the chair rather than drive it blind.
"""

from __future__ import annotations

import collections
import math
import re
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tandem.chair_runtime.chair_io import ChairReading
from tandem.chair_runtime.localisation.combiner import LaserCombiner, pose_at
from tandem.chair_runtime.negotiation import DeadbandMode, velocity_command
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
IMU = "sensor_msgs/msg/Imu"
TWIST = "geometry_msgs/msg/Twist"
_NAME = re.compile(r"^[A-Za-z0-9_~]+(/[A-Za-z0-9_~]+)*$")


@cache
def typestore() -> Any:
    """The ROS 2 Humble message definitions (standard types are identical across Humble–Jazzy)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def bridge_key(topic: str, namespace: str = "") -> str:
    """The Zenoh key zenoh-bridge-ros2dds uses for ``topic``: ``("/scan", "/chair1") → "chair1/scan"``."""
    parts = [p.strip("/") for p in (namespace, topic) if p.strip("/")]
    out = "/".join(parts)
    if not parts or not _NAME.match(out):
        raise InputError(f"ros2: topic {topic!r} in namespace {namespace!r} is not a valid ROS name")
    return out


# --- CDR codecs (pure) --------------------------------------------------------------------------


def _stamp(header: Any) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def _deserialize(payload: bytes, typename: str) -> Any:
    try:
        return typestore().deserialize_cdr(bytes(payload), typename)
    except Exception as exc:  # noqa: BLE001 — rosbags raises assorted errors on short/garbled bytes
        raise InputError(f"ros2: payload is not a CDR {typename}: {' '.join(str(exc).split())[:120]}") from None


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a quaternion of any non-zero length, as tf2 and scipy normalise:
    atan2(2(wz + xy), w² + x² − y² − z²), which both scale by |q|² (the unit-only form
    1 − 2(y² + z²) gives 0.785 rad for (0, 0, .5, .5), whose yaw is 1.571). A zero or non-finite
    quaternion is refused: the caller counts the message as rejected."""
    norm2 = x * x + y * y + z * z + w * w
    if not (math.isfinite(norm2) and norm2 > 1e-12):
        raise InputError(f"ros2: orientation quaternion ({x}, {y}, {z}, {w}) has no rotation (zero or non-finite)")
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def laser_scan_from_cdr(payload: bytes) -> LaserScan:
    """A ``sensor_msgs/LaserScan`` in CDR → :class:`LaserScan` (frame = header.frame_id)."""
    msg = _deserialize(payload, LASER_SCAN)
    ranges = np.asarray(msg.ranges, dtype=float)
    if not (msg.angle_increment > 0.0 and math.isfinite(msg.angle_min) and msg.range_max > msg.range_min >= 0.0):
        raise InputError(f"ros2: LaserScan from {msg.header.frame_id!r} has angle_increment {msg.angle_increment} "
                         f"and range [{msg.range_min}, {msg.range_max}]")
    return LaserScan(ranges, float(msg.angle_min), float(msg.angle_increment), float(msg.range_min),
                     float(msg.range_max), stamp=_stamp(msg.header), frame=str(msg.header.frame_id))


@dataclass(frozen=True)
class Odometry2D:
    """Planar odometry: pose (x, y, yaw) in ``frame`` and twist (v, ω) in ``child_frame``."""

    t: float
    pose: np.ndarray
    velocity: np.ndarray
    frame: str
    child_frame: str


def odometry_from_cdr(payload: bytes) -> Odometry2D:
    msg = _deserialize(payload, ODOMETRY)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    tw = msg.twist.twist
    pose = np.array([p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w)], dtype=float)
    vel = np.array([tw.linear.x, tw.angular.z], dtype=float)
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(vel))):
        raise InputError("ros2: Odometry has a non-finite pose or twist")
    return Odometry2D(_stamp(msg.header), pose, vel, str(msg.header.frame_id), str(msg.child_frame_id))


@dataclass(frozen=True)
class ImuSample:
    """What the chair uses from an IMU: yaw rate (scan-matcher prior) and, if given, yaw."""

    t: float
    yaw_rate: float
    yaw: float | None  # None when the IMU reports no orientation (covariance[0] == −1, REP-145)
    frame: str


def imu_from_cdr(payload: bytes) -> ImuSample:
    msg = _deserialize(payload, IMU)
    q = msg.orientation
    has_yaw = float(np.asarray(msg.orientation_covariance)[0]) != -1.0
    yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w) if has_yaw else None
    rate = float(msg.angular_velocity.z)
    if not math.isfinite(rate):
        raise InputError("ros2: Imu angular_velocity.z is not finite")
    return ImuSample(_stamp(msg.header), rate, yaw, str(msg.header.frame_id))


def command_to_twist(command: npt.ArrayLike, *, v_max: float, w_max: float, deadband: float = 0.3,
                     deadband_mode: DeadbandMode = "axis") -> tuple[float, float]:
    """(linear, angular) in [−1, 1] → (v m/s, ω rad/s): deadband, then scale by the chair's limits.

    The deadband is the negotiation's own (:func:`velocity_command`), so a command that would not
    move the simulated chair does not move the real one either."""
    c = np.clip(velocity_command(command, deadband=deadband, mode=deadband_mode), -1.0, 1.0)
    return float(c[0]) * v_max, float(c[1]) * w_max


def twist_to_cdr(v: float, w: float) -> bytes:
    """``geometry_msgs/Twist`` with linear.x = v, angular.z = ω (REP-103: +ω turns left)."""
    ts = typestore()
    Twist, Vector3 = ts.types[TWIST], ts.types["geometry_msgs/msg/Vector3"]
    msg = Twist(linear=Vector3(x=float(v), y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=float(w)))
    return bytes(ts.serialize_cdr(msg, TWIST))


# --- configuration --------------------------------------------------------------------------------


def _arta_mounts() -> dict[str, tuple[float, float, float]]:
    from tandem.chair_runtime.sim.lasers import ARTA_RIG

    return dict(ARTA_RIG.poses_by_frame())


@dataclass(frozen=True)
class Ros2Topics:
    """Topic names, frames and limits of one ROS 2 chair.

    ``mounts`` maps each laser's ``header.frame_id`` to its pose (x, y, yaw) in ``base_frame``
    (static TF is not bridged, so it is configured here); default: the ARTA rig's. Odometry or
    any laser silent for ``stale_after_s`` stops the chair (:meth:`Ros2ChairIO.stale_reason`)."""

    namespace: str = ""
    scans: tuple[str, ...] = ("scan",)
    odom: str = "odom"
    imu: str | None = "imu"
    cmd_vel: str = "cmd_vel"
    base_frame: str = "base_link"
    mounts: Mapping[str, Sequence[float]] = field(default_factory=_arta_mounts)
    v_max: float = 1.0
    w_max: float = 1.0
    deadband: float = 0.3
    deadband_mode: DeadbandMode = "axis"
    n_bins: int = 720
    range_max: float = 10.0
    scan_max_age_s: float = 0.5
    stale_after_s: float = 0.5

    def __post_init__(self) -> None:
        if not self.scans:
            raise InputError("ros2: scans: give at least one laser scan topic")
        for name in (*self.scans, self.odom, self.cmd_vel, *((self.imu,) if self.imu else ())):
            bridge_key(name, self.namespace)
        for what in ("v_max", "w_max", "range_max", "scan_max_age_s", "stale_after_s"):
            value = getattr(self, what)
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f"ros2: {what} must be > 0, got {value}")
        if not 0.0 <= self.deadband < 1.0:
            raise InputError(f"ros2: deadband must be in [0, 1), got {self.deadband}")
        for frame, pose in self.mounts.items():
            if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
                raise InputError(f"ros2: mounts.{frame}: expected (x, y, yaw), got {pose!r}")

    def key(self, topic: str) -> str:
        return bridge_key(topic, self.namespace)

    @classmethod
    def from_file(cls, path: str | Path, *, namespace: str | None = None) -> Ros2Topics:
        """YAML with any of the fields above (``scans`` a list, ``mounts`` frame → [x, y, yaw])."""
        import yaml

        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except OSError as exc:
            raise InputError(f"{path}: cannot read: {exc.strerror}") from None
        except yaml.YAMLError as exc:
            raise InputError(f"{path}: not valid YAML: {' '.join(str(exc).split())[:160]}") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a mapping at the top level")
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise InputError(f"{path}: unknown key(s) {', '.join(map(str, unknown))}; "
                             f"allowed: {', '.join(cls.__dataclass_fields__)}")
        if isinstance(data.get("scans"), str):
            data["scans"] = [data["scans"]]
        if "scans" in data:
            data["scans"] = tuple(map(str, data["scans"]))
        if "mounts" in data:
            if not isinstance(data["mounts"], dict):
                raise InputError(f"{path}: mounts must map a frame to [x, y, yaw]")
            data["mounts"] = {str(k): tuple(v) for k, v in data["mounts"].items()}
        if namespace is not None:
            data["namespace"] = namespace
        try:
            return cls(**data)
        except (InputError, TypeError, ValueError) as exc:
            raise InputError(f"{path}: {str(exc).removeprefix('ros2: ')}") from None


# --- the chair's I/O over the bridge ---------------------------------------------------------------


class Ros2ChairIO:
    """Subscribe to a ROS 2 chair's sensors and command it, over a Zenoh session to the bridge.

    Callbacks only decode and store (zenoh threads); the runtime's loops call :meth:`combined_scan`,
    :meth:`odometry`, :meth:`imu` and :meth:`send_command`. ``session`` may be shared with the
    chair's :class:`~chair_runtime.transport.ChairLink`. ``clock`` stamps arrivals and ages
    them in :meth:`stale_reason` (local time: the chair's header stamps may run on another clock)."""

    ODOM_HISTORY = 200  # ~4 s at 50 Hz: covers the oldest scan the combiner is given
    ground_truth = False  # ``reading().pose`` is the odometry's: a real chair knows no truth

    def __init__(self, session: Any, topics: Ros2Topics | None = None, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        import zenoh

        self.session = session
        self.topics = topics = topics or Ros2Topics()
        self._clock = clock
        self._arrived: dict[str, float] = {}
        self.twists_sent = 0
        self.combiner = LaserCombiner(topics.mounts, n_bins=topics.n_bins, range_max=topics.range_max)
        self._lock = threading.Lock()
        self._scans: dict[str, LaserScan] = {}
        self._scan_count = 0
        self._merged_at = 0
        self._odom: collections.deque[Odometry2D] = collections.deque(maxlen=self.ODOM_HISTORY)
        self._imu: ImuSample | None = None
        self.received: collections.Counter[str] = collections.Counter()
        self.rejected: collections.Counter[str] = collections.Counter()
        self.last_rejection: dict[str, str] = {}
        self.last_twist = (0.0, 0.0)
        self._handles: list[Any] = []
        for topic in topics.scans:
            self._subscribe(topic, laser_scan_from_cdr, self._on_scan)
        self._subscribe(topics.odom, odometry_from_cdr, self._on_odom)
        if topics.imu:
            self._subscribe(topics.imu, imu_from_cdr, self._on_imu)
        self._cmd = session.declare_publisher(topics.key(topics.cmd_vel), congestion_control=zenoh.CongestionControl.BLOCK,
                                              priority=zenoh.Priority.REAL_TIME)

    def _subscribe(self, topic: str, decode: Any, store: Any) -> None:
        k = self.topics.key(topic)

        def on_sample(sample: Any) -> None:  # zenoh thread: short, never raising
            try:
                msg = decode(sample.payload.to_bytes())
                if isinstance(msg, LaserScan) and msg.frame not in self.combiner.mounts:
                    raise InputError(f"ros2: scan frame {msg.frame!r} has no mount; known: {', '.join(self.combiner.mounts)}")
            except Exception as exc:  # noqa: BLE001 — InputError expected; anything else is refused too
                why = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
                with self._lock:
                    self.rejected[topic] += 1
                    self.last_rejection[topic] = why
                return
            with self._lock:
                self.received[topic] += 1
                self._arrived[topic] = self._clock()
                store(topic, msg)

        self._handles.append(self.session.declare_subscriber(k, on_sample))

    def _on_scan(self, topic: str, scan: LaserScan) -> None:
        self._scans[topic] = scan
        self._scan_count += 1

    def _on_odom(self, _: str, odom: Odometry2D) -> None:
        if self._odom and odom.t < self._odom[-1].t:  # a reset or a replay: start the history again
            self._odom.clear()
        elif self._odom and odom.t == self._odom[-1].t:  # a repeat: the history's stamps stay increasing
            self._odom.pop()
        self._odom.append(odom)

    def _on_imu(self, _: str, imu: ImuSample) -> None:
        self._imu = imu

    # -- what the runtime reads ------------------------------------------------------------------
    def odometry(self) -> Odometry2D | None:
        with self._lock:
            return self._odom[-1] if self._odom else None

    def imu(self) -> ImuSample | None:
        with self._lock:
            return self._imu

    def reading(self) -> ChairReading | None:
        """Odometry in the chair layer's terms: its pose as the pose (no ground truth), the IMU's
        yaw rate (odometry's ω without an IMU), no collisions or contact."""
        odom, imu = self.odometry(), self.imu()
        if odom is None:
            return None
        return ChairReading(stamp=odom.t, pose=odom.pose, velocity=odom.velocity, odometry_pose=odom.pose,
                            odometry_velocity=odom.velocity,
                            imu_yaw_rate=float(imu.yaw_rate if imu is not None else odom.velocity[1]),
                            collisions=0, in_contact=False)

    def advance(self, dt: float) -> None:
        """Nothing to do: a real chair's world moves by itself."""

    @property
    def scans_received(self) -> int:
        return self._scan_count

    def combined_scan(self) -> LaserScan | None:
        """The latest scan of every laser, merged at the newest one's stamp in base_link.

        Scans older than ``scan_max_age_s`` behind the newest are left out (a laser that died must
        not freeze its last view into the merged scan). With odometry, each scan is carried through
        the chair's motion since its stamp (poses interpolated from the odometry history)."""
        with self._lock:
            scans = list(self._scans.values())
            history = list(self._odom)
            self._merged_at = self._scan_count
        if not scans:
            return None
        t = max(s.stamp for s in scans)
        scans = [s for s in scans if t - s.stamp <= self.topics.scan_max_age_s]
        if len(history) >= 1:
            stamps = np.array([o.t for o in history])
            poses = np.stack([o.pose for o in history])
            return self.combiner.combine(scans, scan_poses=[pose_at(stamps, poses, s.stamp) for s in scans],
                                         target_pose=pose_at(stamps, poses, t), stamp=t)
        return self.combiner.combine(scans, stamp=t)

    def new_scan(self) -> LaserScan | None:
        """The merged scan if a laser reported since the last merge, else None (the 10 Hz cue)."""
        return self.combined_scan() if self._scan_count != self._merged_at else None

    def send_command(self, command: npt.ArrayLike) -> tuple[float, float]:
        """Publish the negotiated command as cmd_vel; returns the (v, ω) sent."""
        v, w = command_to_twist(command, v_max=self.topics.v_max, w_max=self.topics.w_max,
                                deadband=self.topics.deadband, deadband_mode=self.topics.deadband_mode)
        if self._cmd is None:
            raise InputError("ros2: the chair I/O is closed")
        self._cmd.put(twist_to_cdr(v, w))
        self.last_twist = (v, w)
        self.twists_sent += 1
        return v, w

    def stale_reason(self) -> str:
        """Why the chair must not move on these inputs, "" while they are fresh: odometry or any
        laser never heard, or silent for longer than ``stale_after_s``. The IMU is not required
        (only a scan-matcher prior)."""
        limit = self.topics.stale_after_s
        now = self._clock()
        with self._lock:
            ages = {t: now - self._arrived.get(t, -math.inf) for t in (self.topics.odom, *self.topics.scans)}
        late = [f"ros2 {t} " + ("never received" if math.isinf(age) else f"stale ({age * 1e3:.0f} ms > {limit * 1e3:.0f} ms)")
                for t, age in ages.items() if age > limit]
        return "; ".join(late)

    def counters(self) -> dict[str, int]:
        """Per-topic received / refused counts and the Twists sent, for the chair's health."""
        with self._lock:
            out = {f"ros2_{what}_{t}": int(c[t]) for t in self._topic_names()
                   for what, c in (("received", self.received), ("rejected", self.rejected))}
        out["ros2_twists_sent"] = self.twists_sent
        return out

    def _topic_names(self) -> tuple[str, ...]:
        return (*self.topics.scans, self.topics.odom, *((self.topics.imu,) if self.topics.imu else ()))

    def stop(self) -> None:
        """A zero Twist: what the chair gets when the runtime stops or the safety supervisor says so."""
        self.send_command((0.0, 0.0))

    def close(self) -> None:
        """Stop the chair, then drop the subscriptions (the session belongs to the caller)."""
        if self._cmd is None:
            return
        try:
            self.stop()
        finally:
            for h in self._handles:
                h.undeclare()
            self._handles.clear()
            cmd, self._cmd = self._cmd, None
            cmd.undeclare()

    def __enter__(self) -> Ros2ChairIO:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def summary(self) -> str:
        """One line for a console: what arrived, what was refused, the last command."""
        odom, imu = self.odometry(), self.imu()
        parts = [f"{t}: {self.received[t]} ok, {self.rejected[t]} refused" for t in self._topic_names()]
        if odom is not None:
            parts.append(f"odom pose ({odom.pose[0]:+.2f}, {odom.pose[1]:+.2f}, {odom.pose[2]:+.2f})")
        if imu is not None:
            parts.append(f"imu ω {imu.yaw_rate:+.2f} rad/s")
        parts.append(f"cmd_vel ({self.last_twist[0]:+.2f} m/s, {self.last_twist[1]:+.2f} rad/s)")
        return " · ".join(parts)
