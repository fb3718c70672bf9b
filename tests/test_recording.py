"""Session logs: MCAP that Foxglove can read, and Tandem's one reader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tandem.chair_runtime.protocol import ChairSample, HapticsSample, LapEvent, SessionInfo
from tandem.chair_runtime.recording import (
    TOPIC_CAMERA,
    TOPIC_CHAIR,
    TOPIC_HAPTICS,
    TOPIC_LAPS,
    TOPIC_PARTICLES,
    TOPIC_POSE,
    TOPIC_SCAN,
    SessionWriter,
    read_session,
)
from tandem.chair_runtime.scan import LaserScan
from tandem.common.errors import InputError

INFO = SessionInfo(
    software_version="test", subject=3, seed=7, track="figure8", feedback="haptic", assist="human",
    v_max=1.0, w_max=1.0,
)


def _haptics(t: float) -> HapticsSample:
    v = [0.1 * t, -0.2]
    return HapticsSample(
        t=t, hip1=v, hip1_vel=v, hip2=v, hip2_vel=v, nip=v, nip_vel=v, f_h1n=v, f_h2n=v, f_on=v,
        f_d1=v, f_d2=v, user_intent=v, assistant_intent=v, command=v, assistant_active=True,
    )


def _write_session(path: Path, n: int = 30) -> None:
    with SessionWriter(path, INFO) as log:
        for i in range(n):
            t = i * 0.05
            log.write_message(TOPIC_HAPTICS, _haptics(t), t=t)
            log.write_message(
                TOPIC_CHAIR,
                ChairSample(t=t, pose=[t, 1.0, 0.5], odom_pose=[t, 1.0, 0.5], velocity=[0.5, 0.0],
                            imu_yaw_rate=0.0, collisions=0, in_contact=False, clearance_m=1.0),
                t=t,
            )
            ranges = np.array([1.0, np.inf, 2.5, np.nan])
            log.write_scan(TOPIC_SCAN, LaserScan(ranges, -np.pi, np.pi / 2, 0.02, 8.0, stamp=t))
            log.write_pose(TOPIC_POSE, np.array([t, 1.0, 3.0]), t=t)
            log.write_poses(TOPIC_PARTICLES, np.array([[0.0, 0.0, 0.1], [1.0, 2.0, -0.3]]), t=t)
            log.write_jpeg(TOPIC_CAMERA, b"\xff\xd8jpeg", t=t)
        log.write_message(TOPIC_LAPS, LapEvent(t=1.0, lap=1, track="figure8", start_t=0.0, lap_time_s=1.0, collisions=0), t=1.0)


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    _write_session(path)
    log = read_session(path, with_camera=True)
    assert log.info == INFO
    assert log.haptics["t"].shape == (30,)
    np.testing.assert_allclose(log.haptics["hip1"][:, 0], 0.1 * np.arange(30) * 0.05)
    assert log.chair["pose"].shape == (30, 3)
    assert log.laps[0].lap_time_s == 1.0
    scan = log.scans[3]
    # lossless: no return stays +inf, an invalid reading NaN (REP-117), the window rides along
    assert scan.ranges[0] == 1.0 and np.isposinf(scan.ranges[1]) and np.isnan(scan.ranges[3])
    assert (scan.range_min, scan.range_max) == (0.02, 8.0)
    assert scan.angle_increment == pytest.approx(np.pi / 2)
    t, poses = log.poses[TOPIC_POSE]
    np.testing.assert_allclose(poses[5], [0.25, 1.0, 3.0], atol=1e-9)
    assert log.particles[0][1].shape == (2, 3)
    assert log.camera[0][1] == b"\xff\xd8jpeg"


def test_foxglove_schemas_and_plain_mcap_reader(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    _write_session(path, n=3)
    with open(path, "rb") as f:
        reader = make_reader(f)
        schemas = {ch.topic: reader.get_summary().schemas[ch.schema_id].name
                   for ch in reader.get_summary().channels.values()}
        for schema, channel, message in reader.iter_messages():
            if schema.name.startswith("foxglove."):  # Foxglove's protobuf messages
                assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
            else:  # Tandem's own: JSON, valid (no Infinity / NaN)
                json.loads(message.data)
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
    assert schemas[TOPIC_SCAN] == "foxglove.LaserScan"
    assert schemas[TOPIC_POSE] == "foxglove.PoseInFrame"
    assert schemas[TOPIC_PARTICLES] == "foxglove.PosesInFrame"
    assert schemas[TOPIC_CAMERA] == "foxglove.CompressedImage"
    assert schemas[TOPIC_HAPTICS] == "tandem.HapticsSample"


def test_bad_files_raise_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such session log"):
        read_session(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(InputError, match="junk.mcap"):
        read_session(junk)


def test_crash_loses_at_most_the_open_chunk(tmp_path: Path) -> None:
    """A log cut off mid-write (no summary) still yields everything before the open chunk."""
    path = tmp_path / "s.mcap"
    _write_session(path, n=200)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    with open(cut, "rb") as f:
        from mcap.stream_reader import StreamReader
        from mcap.records import Message as RawMessage
        n = 0
        try:
            for record in StreamReader(f, skip_magic=False).records:
                n += isinstance(record, RawMessage)
        except Exception:
            pass
    assert n > 0.5 * 200 * 6


def test_tiny_or_tampered_logs_raise_input_error(tmp_path: Path) -> None:
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(b"\x89MC")
    with pytest.raises(InputError, match="tiny.mcap"):
        read_session(tiny)
    # a haptics sample with a missing field, written by hand under the real schema
    path = tmp_path / "tampered.mcap"
    with SessionWriter(path, INFO) as log:
        good = _haptics(0.0).model_dump(mode="json")
        bad = {k: v for k, v in good.items() if k != "nip"}
        log._write(TOPIC_HAPTICS, HapticsSample.schema_name, HapticsSample.json_schema, json.dumps(bad).encode(), 0.0)
    with pytest.raises(InputError, match="nip"):
        read_session(path)
