"""Foxglove's well-known messages in a session log: scans, poses, particles and camera frames.

Written as protobuf with Foxglove's own definitions (the ``foxglove-schemas-protobuf`` package,
published by Foxglove from the same ``.proto`` files its app reads), so Foxglove and Lichtblick
draw them and nothing is lost: a beam without a return stays ``+inf`` (REP-117). JSON, which the
logs used before, has no infinity; those beams were written as 0, and Foxglove drew them at the
laser's origin (5.6 % of a lap's beams). The messages carry exactly the official fields; what a
scan needs beyond them (the laser's range window, which the policy's features read) rides in the
MCAP channel's metadata, which viewers ignore.

Old logs (JSON on every channel, ranges of 0 for "no return", ``range_min`` / ``range_max``
beside the official fields) are read as they were written.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Mapping

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan as LaserScanMessage
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import DecodeError

from tandem.chair_runtime.scan import LaserScan

SCAN, POSE, POSES, IMAGE = "foxglove.LaserScan", "foxglove.PoseInFrame", "foxglove.PosesInFrame", "foxglove.CompressedImage"
#: schema name → Foxglove's protobuf message class
MESSAGES = {SCAN: LaserScanMessage, POSE: PoseInFrame, POSES: PosesInFrame, IMAGE: CompressedImage}
#: channel metadata keys of a scan channel (strings, as MCAP's metadata is)
RANGE_KEYS = ("range_min", "range_max")


def descriptor_set(schema_name: str) -> bytes:
    """The schema data MCAP's protobuf profile wants: a FileDescriptorSet of the message's
    ``.proto`` and every file it imports, dependencies first."""
    files = FileDescriptorSet()
    seen: set[str] = set()

    def add(file) -> None:  # noqa: ANN001 — a protobuf FileDescriptor
        if file.name in seen:
            return
        seen.add(file.name)
        for dependency in file.dependencies:
            add(dependency)
        file.CopyToProto(files.file.add())

    add(MESSAGES[schema_name].DESCRIPTOR.file)
    return files.SerializeToString()


def _stamp(message, t: float) -> None:  # noqa: ANN001
    message.timestamp.FromNanoseconds(int(round(t * 1e9)))  # carry, never wrap: 1.9999999999 s is 2 s


def _set_pose(pose, xy_yaw: np.ndarray) -> None:  # noqa: ANN001 — a foxglove.Pose
    x, y, yaw = (float(v) for v in xy_yaw[:3])
    pose.position.x, pose.position.y = x, y
    pose.orientation.z, pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)


def encode_scan(scan: LaserScan) -> tuple[bytes, dict[str, str]]:
    """(message, channel metadata): every range as it is, ``+inf`` included."""
    message = LaserScanMessage(frame_id=scan.frame, start_angle=scan.angle_min, end_angle=scan.angle_max)
    _stamp(message, scan.stamp)
    message.pose.orientation.w = 1.0
    message.ranges.extend(np.asarray(scan.ranges, dtype=float).tolist())
    return message.SerializeToString(), {"range_min": repr(float(scan.range_min)), "range_max": repr(float(scan.range_max))}


def encode_pose(pose: np.ndarray, *, t: float, frame_id: str) -> bytes:
    message = PoseInFrame(frame_id=frame_id)
    _stamp(message, t)
    _set_pose(message.pose, pose)
    return message.SerializeToString()


def encode_poses(poses: np.ndarray, *, t: float, frame_id: str) -> bytes:
    message = PosesInFrame(frame_id=frame_id)
    _stamp(message, t)
    for p in np.asarray(poses, dtype=float).reshape(-1, 3):
        _set_pose(message.poses.add(), p)
    return message.SerializeToString()


def encode_jpeg(jpeg: bytes, *, t: float, frame_id: str) -> bytes:
    message = CompressedImage(frame_id=frame_id, data=jpeg, format="jpeg")
    _stamp(message, t)
    return message.SerializeToString()


# -- reading ------------------------------------------------------------------------------------
def _yaws(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    yaw = 2.0 * np.arctan2(z, w)
    return np.arctan2(np.sin(yaw), np.cos(yaw))


def decode(schema_name: str, encoding: str, raw: bytes, metadata: Mapping[str, str]):
    """One well-known message as the reader keeps it: a LaserScan; (t, (x, y, yaw)) for a pose;
    (t, (n, 3) poses) for particles; (t, JPEG bytes) for a frame. Raises ValueError (bad bytes,
    fields missing)."""
    if encoding == "protobuf":
        try:
            message = MESSAGES[schema_name].FromString(raw)
        except DecodeError as exc:
            raise ValueError(f"not a {schema_name}: {exc}") from None
        t = message.timestamp.seconds + message.timestamp.nanos * 1e-9  # as the JSON logs were read
        if schema_name == SCAN:
            window = [float(metadata.get(k, default)) for k, default in zip(RANGE_KEYS, ("0.0", "inf"))]
            return _scan(np.asarray(message.ranges, dtype=float), message.start_angle, message.end_angle,
                         *window, t, message.frame_id)
        if schema_name == POSE:
            p = message.pose
            return t, np.array([p.position.x, p.position.y, *_yaws(np.array([p.orientation.z]), np.array([p.orientation.w]))])
        if schema_name == POSES:
            xyzw = np.array([(p.position.x, p.position.y, p.orientation.z, p.orientation.w) for p in message.poses],
                            dtype=float).reshape(-1, 4)
            return t, np.column_stack([xyzw[:, 0], xyzw[:, 1], _yaws(xyzw[:, 2], xyzw[:, 3])])
        return t, bytes(message.data)
    return _decode_json(schema_name, json.loads(raw))


def _decode_json(schema_name: str, payload: dict):
    """A message of a log from before protobuf (see the module doc)."""
    t = payload["timestamp"]["sec"] + payload["timestamp"]["nsec"] * 1e-9
    if schema_name == SCAN:
        ranges = np.asarray(payload["ranges"], dtype=float)
        ranges[ranges <= 0.0] = np.inf  # JSON's stand-in for "no return"
        return _scan(ranges, payload["start_angle"], payload["end_angle"], payload.get("range_min", 0.0),
                     payload.get("range_max", np.inf), t, payload["frame_id"])
    if schema_name == POSE:
        p = payload["pose"]
        return t, np.array([p["position"]["x"], p["position"]["y"],
                            *_yaws(np.array([p["orientation"]["z"]]), np.array([p["orientation"]["w"]]))])
    if schema_name == POSES:
        xyzw = np.array([(p["position"]["x"], p["position"]["y"], p["orientation"]["z"], p["orientation"]["w"])
                         for p in payload["poses"]], dtype=float).reshape(-1, 4)
        return t, np.column_stack([xyzw[:, 0], xyzw[:, 1], _yaws(xyzw[:, 2], xyzw[:, 3])])
    return t, base64.b64decode(payload["data"])


def _scan(ranges: np.ndarray, start: float, end: float, range_min: float, range_max: float, t: float,
          frame: str) -> LaserScan:
    n = ranges.shape[0]
    start, end = float(start), float(end)
    return LaserScan(ranges=ranges, angle_min=start, angle_increment=(end - start) / (n - 1) if n > 1 else 0.0,
                     range_min=float(range_min), range_max=float(range_max), stamp=t, frame=frame)
