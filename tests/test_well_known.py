"""Every well-known message of a recorded lap is Foxglove's own: validated against the official
protobuf definitions (``foxglove-schemas-protobuf``), and no beam without a return is a range."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from google.protobuf.descriptor_pb2 import FileDescriptorProto, FileDescriptorSet
from mcap.reader import make_reader

from tandem.chair_runtime.recording import TOPIC_AMCL_POSE, TOPIC_CAMERA, TOPIC_PARTICLES, TOPIC_POSE, TOPIC_SCAN, read_session
from tandem.chair_runtime.session import SessionConfig, run_session

OFFICIAL = {"foxglove.LaserScan": LaserScan, "foxglove.PoseInFrame": PoseInFrame,
            "foxglove.PosesInFrame": PosesInFrame, "foxglove.CompressedImage": CompressedImage}


def official_file(message: type) -> FileDescriptorProto:
    proto = FileDescriptorProto()
    message.DESCRIPTOR.file.CopyToProto(proto)
    return proto


@pytest.fixture(scope="module")
def lap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("lap") / "lap.mcap"
    run_session(SessionConfig(laps=1, localise="known", camera=True, max_lap_time_s=90.0), out=path)
    return path


def test_every_well_known_message_of_a_lap_validates_against_the_official_schemas(lap: Path) -> None:
    seen: dict[str, int] = {}
    with open(lap, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if not schema.name.startswith("foxglove."):
                continue
            cls = OFFICIAL[schema.name]
            assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
            # the schema in the file is the official .proto, with its imports
            files = {f.name: f for f in FileDescriptorSet.FromString(schema.data).file}
            assert files[cls.DESCRIPTOR.file.name] == official_file(cls)
            for dependency in cls.DESCRIPTOR.file.dependencies:
                assert dependency.name in files
            # the message parses under it, with nothing outside it, and with its stamp set
            parsed = cls.FromString(message.data)
            stripped = cls.FromString(message.data)
            stripped.DiscardUnknownFields()
            assert stripped.SerializeToString() == parsed.SerializeToString() == message.data
            assert parsed.HasField("timestamp") and parsed.frame_id
            assert parsed.timestamp.ToNanoseconds() == message.log_time
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert {TOPIC_SCAN, TOPIC_POSE, TOPIC_AMCL_POSE, TOPIC_PARTICLES, TOPIC_CAMERA} <= set(seen), seen
    assert seen[TOPIC_SCAN] > 100


def test_no_beam_without_a_return_is_stored_as_a_range(lap: Path) -> None:
    with open(lap, "rb") as f:
        reader = make_reader(f)
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        window = channels[TOPIC_SCAN].metadata
        range_min = float(window["range_min"])
        ranges = np.concatenate([np.asarray(LaserScan.FromString(m.data).ranges)
                                 for _, _, m in reader.iter_messages(topics=[TOPIC_SCAN])])
    no_return = np.isposinf(ranges)
    assert 0.01 < no_return.mean() < 0.5  # the lab's open side: beams that hit nothing
    stored = ranges[np.isfinite(ranges)]
    assert (stored >= range_min).all() and (stored > 0).all()  # never 0 standing in for "no return"
    # … and the reader hands the same to every tool
    log = read_session(lap)
    assert np.array_equal(np.isposinf(np.concatenate([s.ranges for s in log.scans])), no_return)
    assert log.scans[0].range_max == float(window["range_max"])


JSON_ERA = Path(__file__).parent / "data" / "json_era_session.mcap"  # 1 s of a lap, written before protobuf


def test_a_log_from_before_the_protobuf_channels_still_opens() -> None:
    with open(JSON_ERA, "rb") as f:
        encodings = {c.topic: c.message_encoding for c in make_reader(f).get_summary().channels.values()}
    assert set(encodings.values()) == {"json"}
    log = read_session(JSON_ERA, with_camera=True)
    scan = log.scans[0]
    assert np.isposinf(scan.ranges).any() and (scan.ranges[np.isfinite(scan.ranges)] > 0).all()  # 0 read as +inf
    assert (scan.range_min, scan.range_max) == (0.0, 10.0)  # from its extra keys
    assert log.poses[TOPIC_AMCL_POSE][1].shape[1] == 3 and log.particles[0][1].shape[1] == 3
    assert log.camera[0][1][:2] == b"\xff\xd8"
    lazy = read_session(JSON_ERA, lazy_scans=True)
    np.testing.assert_array_equal(lazy.scans[0].ranges, scan.ranges)
