"""The live wire protocol: key table, round trips, and a decoder that only ever raises ProtocolError."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.scan import LaserScan
from tandem.map_tools.grid import OccupancyGrid


def _assistant(**kw: object) -> p.AssistantInput:
    fields = dict(t=1.5, sender="ot1", session=42, seq=7, hip=[0.25, -0.5], hip_vel=[0.0, 0.1])
    fields.update(kw)
    return p.AssistantInput(**fields)


def test_keys_live_under_tandem_chair_and_are_unique() -> None:
    keys = [p.key(n, "arta") for n in p.KEYS]
    assert len(set(keys)) == len(keys)
    assert all(k.startswith("tandem/arta/") for k in keys)
    assert p.key("state", "arta") == "tandem/arta/state"
    assert all(s.model is not None or s.kind == "liveliness" for s in p.KEYS.values())
    assert all((s.reply is not None) == (s.kind == "queryable") for s in p.KEYS.values())
    # every command and mode/training service needs the assistant role; viewers only read
    for name in ("assistant_input", "user_input", "estop", "mode", "takeover", "train", "recording", "initial_pose"):
        assert p.KEYS[name].role == "assistant" and p.KEYS[name].direction == p.CONSOLE_TO_CHAIR
    assert not p.KEYS["camera"].control and not p.KEYS["particles"].control and p.KEYS["state"].control


@pytest.mark.parametrize("bad_id", ["", "a/b", "a*", "x" * 65, "a b"])
def test_key_rejects_chair_ids_that_would_change_the_expression(bad_id: str) -> None:
    with pytest.raises(p.ProtocolError):
        p.key("state", bad_id)


def test_envelope_carries_schema_and_version_and_round_trips() -> None:
    msg = _assistant()
    env = json.loads(p.encode(msg))
    assert env["schema"] == "tandem.AssistantInput" and env["version"] == p.PROTOCOL_VERSION
    assert p.decode("assistant_input", p.encode(msg)) == msg


def test_a_message_for_another_key_is_refused_by_schema() -> None:
    user = p.UserInput(t=0.0, sender="u", session=1, seq=0, hip=[0.0, 0.0], hip_vel=[0.0, 0.0])
    with pytest.raises(p.ProtocolError, match="schema"):
        p.decode("assistant_input", p.encode(user))


def test_scan_keeps_rep117_values_through_json() -> None:
    ranges = np.array([1.25, np.inf, -np.inf, np.nan, 3.0])
    scan = LaserScan(ranges, -np.pi, np.pi / 2, 0.02, 5.6, stamp=2.0)
    wire = p.encode(p.CombinedScan.from_scan(scan))
    assert b"Infinity" not in wire and b"NaN" not in wire
    back = p.decode("scan", wire).to_scan()
    np.testing.assert_array_equal(back.ranges, ranges)  # nan == nan for assert_array_equal
    assert back.angle_increment == scan.angle_increment and back.stamp == 2.0


def test_scan_mask_must_point_at_nulls() -> None:
    with pytest.raises(ValueError):
        p.CombinedScan(t=0, angle_min=0, angle_increment=0.1, range_min=0.1, range_max=5, ranges=[1.0], pos_inf=[0])


def test_map_reply_round_trips_an_occupancy_grid() -> None:
    cells = np.array([[0, 100, -1], [0, 0, 50]], dtype=np.int8)
    grid = OccupancyGrid(cells, 0.05, (1.0, -2.0, 0.0))
    reply = p.MapReply.from_grid(grid)
    assert base64.b64decode(reply.data_b64) == bytes([0, 100, 255, 0, 0, 50])  # int8 −1 is 0xff
    back = p.decode_reply("map", p.encode(reply)).to_grid()
    np.testing.assert_array_equal(back.cells, cells)
    assert back.origin == (1.0, -2.0, 0.0) and back.resolution == 0.05
    with pytest.raises(ValueError, match="cells"):
        p.MapReply(width=4, height=2, resolution=0.05, origin=[0, 0, 0], data_b64=reply.data_b64)


def test_camera_frame_requires_a_jpeg() -> None:
    jpeg = b"\xff\xd8\xff\xe0" + b"\x00" * 16
    frame = p.CameraFrame(t=0, width=4, height=2, jpeg_b64=base64.b64encode(jpeg).decode())
    assert p.decode("camera", p.encode(frame)).jpeg == jpeg
    with pytest.raises(ValueError, match="JPEG"):
        p.CameraFrame(t=0, width=4, height=2, jpeg_b64=base64.b64encode(b"PNG...").decode())


def test_particles_need_matching_lengths_and_nonnegative_weights() -> None:
    ok = p.Particles(t=0, poses=[[0, 0, 0], [1, 1, 1]], weights=[0.5, 0.5])
    assert p.decode("particles", p.encode(ok)) == ok
    for weights in ([0.5], [0.5, -0.1]):
        with pytest.raises(ValueError):
            p.Particles(t=0, poses=[[0, 0, 0], [1, 1, 1]], weights=weights)


def _envelope(data: object, schema: str = "tandem.AssistantInput", version: object = 1) -> bytes:
    return json.dumps({"schema": schema, "version": version, "data": data}).encode()


GOOD = json.loads(p.encode(_assistant()))["data"]


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xff\xfe", "not JSON"),
        (b"[1, 2", "not JSON"),
        (b"[]", "exactly schema"),
        (_envelope(GOOD, version=2), "version"),
        (_envelope(GOOD, version=True), "version"),
        (_envelope({**GOOD, "hip": [1.5, 0.0]}), "hip"),
        (_envelope({**GOOD, "hip": [0.0]}), "hip"),
        (_envelope({**GOOD, "seq": -1}), "seq"),
        (_envelope({**GOOD, "seq": 2**62}), "seq"),  # one such input locked its controller out for good
        (_envelope({**GOOD, "seq": p.MAX_SEQ + 1}), "seq"),
        (_envelope({**GOOD, "session": -1}), "session"),
        (_envelope({k: v for k, v in GOOD.items() if k != "session"}), "session"),
        (_envelope({**GOOD, "sender": "@ot1"}), "sender"),  # a verbatim chunk: no `*` key would match it
        (_envelope({**GOOD, "sender": ""}), "sender"),
        (_envelope({**GOOD, "extra": 1}), "extra"),
        (_envelope({**GOOD, "t": 1e400}), "t"),
        (_envelope(GOOD).replace(b'"t": 1.5', b'"t": NaN'), "non-finite"),
        (_envelope(GOOD).replace(b'"t": 1.5', b'"t": -Infinity'), "non-finite"),
        (b"[" * 300 + b"]" * 300, "exactly schema"),
        (b" " * 1025, "exceeds 1024 B"),  # a joystick sample is a few hundred bytes, never this
        (b" " * (p.MAX_PAYLOAD_BYTES + 1), "exceeds"),
    ],
)
def test_decode_names_one_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(p.ProtocolError, match=reason) as info:
        p.decode("assistant_input", payload)
    assert "\n" not in str(info.value)


def test_deep_nesting_under_the_largest_limit_is_not_json_not_a_recursion_error() -> None:
    with pytest.raises(p.ProtocolError, match="not JSON"):
        p.decode_as(p.AssistantInput, b"[" * 100_000 + b"]" * 100_000)


def _largest(model: type[p.Message]) -> p.Message:
    """The biggest valid instance: every string at its longest in the costliest JSON escape, every
    float with 17 significant digits, every integer large."""
    values: dict[str, object] = {"assist": "learned", "feedback": "haptic", "action": "start", "engaged": False}
    for field_name, info in model.model_fields.items():
        pattern = next((getattr(m, "pattern", None) for m in info.metadata if getattr(m, "pattern", None)), None)
        longest = next((m.max_length for m in info.metadata if getattr(m, "max_length", None)), None)
        annotation = str(info.annotation)
        if field_name in ("hip", "hip_vel"):
            values[field_name] = [-0.12345678901234567, -0.98765432109876543]
        elif field_name == "pose":
            values[field_name] = [-1.2345678901234567e300] * 3
        elif "str" in annotation and longest:
            values[field_name] = ("Z" if pattern else "\U0001F600") * longest
        elif field_name in ("t", "std_xy", "std_yaw"):
            values[field_name] = 1.2345678901234567e300
        elif field_name in ("seq", "session"):
            values[field_name] = p.MAX_SEQ
        elif field_name == "lap":
            values[field_name] = 2**62
    return model.model_validate({k: v for k, v in values.items() if k in model.model_fields})


@pytest.mark.parametrize("name", [n for n, s in p.KEYS.items() if s.direction == p.CONSOLE_TO_CHAIR])
def test_the_largest_valid_message_of_every_command_key_fits_its_limit(name: str) -> None:
    """The per-key limits refuse floods, never a real message: the largest valid one decodes."""
    spec = p.KEYS[name]
    message = _largest(spec.model)
    payload = p.encode(message)
    assert len(payload) <= spec.max_bytes, (name, len(payload), spec.max_bytes)
    assert p.decode(name, payload) == message


def test_decode_fuzz_raises_only_protocol_error() -> None:
    """Random bytes, truncated and mutated valid messages, random JSON: ProtocolError or a message."""
    rng = np.random.default_rng(7)
    valid = {name: p.encode(msg) for name, msg in {
        "assistant_input": _assistant(),
        "estop": p.EStop(sender="ot1"),
        "mode": p.ModeRequest(sender="ot1", assist=p.AssistSource.LEARNED, feedback=p.Feedback.NONE),
        "initial_pose": p.InitialPoseRequest(sender="ot1", pose=[1.0, 2.0, 0.5]),
    }.items()}
    junk_values = [None, True, -1, 2**70, 1e308, "x", [], {}, [1e309], "NaN", [None, None]]
    for i in range(3000):
        name = list(valid)[i % len(valid)]
        wire = bytearray(valid[name])
        kind = i % 4
        if kind == 0:
            payload = rng.integers(0, 256, rng.integers(0, 200), dtype=np.uint8).tobytes()
        elif kind == 1:
            payload = bytes(wire[: rng.integers(0, len(wire))])
        elif kind == 2:
            for j in rng.integers(0, len(wire), 3):
                wire[j] = int(rng.integers(32, 127))
            payload = bytes(wire)
        else:
            env = json.loads(wire)
            field = rng.choice(sorted(env["data"]))
            env["data"][field] = junk_values[rng.integers(len(junk_values))]
            payload = json.dumps(env).encode()
        try:
            p.decode(name, payload)
        except p.ProtocolError:
            pass


def test_protocol_table_lists_every_key_with_schema() -> None:
    rows = p.protocol_table()
    assert [r["name"] for r in rows] == list(p.KEYS)
    state = next(r for r in rows if r["name"] == "state")
    assert state["schema"]["$id"] == f"tandem.ChairState/v{p.PROTOCOL_VERSION}"
    assert "pose_cov" in state["schema"]["properties"]
    assert next(r for r in rows if r["name"] == "map")["reply_schema"]["$id"].startswith("tandem.MapReply")


def test_protocol_command_prints_every_key_and_json_schemas(capsys: pytest.CaptureFixture[str]) -> None:
    from tandem.console.cli import main

    assert main(["protocol"]) == 0
    text = capsys.readouterr().out
    for spec in p.KEYS.values():
        assert spec.template in text
    assert main(["protocol", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in rows} == set(p.KEYS)
    assert rows[0]["schema"]["title"] == "ChairState"


def test_docs_protocol_md_is_the_generated_page() -> None:
    from pathlib import Path

    from tandem.console.protocol_cmd import render_markdown

    page = render_markdown()
    for name, spec in p.KEYS.items():
        assert f"| {name} | `{spec.template}` |" in page
    doc = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
    assert doc.read_text() == page, "docs/protocol.md is stale: run `tandem protocol --markdown > docs/protocol.md`"


# --- strict wire types: nothing coerced (issue: "hip": ["1", true] and "engaged": "no" were taken) ---


@pytest.mark.parametrize(("field", "value"), [
    ("hip", ["1", True]), ("hip", [True, 0.0]), ("seq", "1000006"), ("seq", 3.0), ("seq", True), ("t", "1"),
    ("hip_vel", [0.0, "0"]),
])
def test_device_inputs_take_no_coerced_values(field: str, value: object) -> None:
    with pytest.raises(p.ProtocolError, match=field):
        p.decode("assistant_input", _envelope({**GOOD, field: value}))


@pytest.mark.parametrize("engaged", ["yes", "no", 0, 1, "true", None])
def test_an_estop_is_engaged_or_reset_only_by_a_json_boolean(engaged: object) -> None:
    payload = json.dumps({"schema": "tandem.EStop", "version": p.PROTOCOL_VERSION,
                          "data": {"sender": "ot1", "engaged": engaged}}).encode()
    with pytest.raises(p.ProtocolError, match="engaged"):
        p.decode("estop", payload)
    ok = json.dumps({"schema": "tandem.EStop", "version": p.PROTOCOL_VERSION,
                     "data": {"sender": "ot1", "engaged": False}}).encode()
    assert p.decode("estop", ok).engaged is False


def test_enums_still_take_their_wire_values_and_nothing_else() -> None:
    good = {"sender": "ot1", "assist": "human", "feedback": "none"}
    msg = p.decode("mode", json.dumps({"schema": "tandem.ModeRequest", "version": p.PROTOCOL_VERSION,
                                       "data": good}).encode())
    assert msg.assist is p.AssistSource.HUMAN and msg.feedback is p.Feedback.NONE
    for bad in ({"assist": 1}, {"assist": "HUMAN"}, {"feedback": True}):
        payload = json.dumps({"schema": "tandem.ModeRequest", "version": p.PROTOCOL_VERSION,
                              "data": {**good, **bad}}).encode()
        with pytest.raises(p.ProtocolError):
            p.decode("mode", payload)
