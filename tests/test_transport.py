"""The Zenoh façade on loopback: config, typed pub/sub, queries, liveliness, fuzzing, and ACL."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.transport import (
    ChairLink,
    ConsoleLink,
    Inbox,
    Latest,
    QueryTimeout,
    TlsConfig,
    TransportConfig,
    TransportError,
    _Intake,
    free_tcp_port,
)
from tandem.common.errors import InputError
from tests.helpers import ask as _ask, until as _until

USERS = {"ot1": ("assist-pw", "assistant"), "rs1": ("view-pw", "viewer")}


def _state(seq: int = 0) -> p.ChairState:
    z = [0.0, 0.0]
    return p.ChairState(t=0.05 * seq, seq=seq, pose=[1.0, 2.0, 0.3], pose_cov=[0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.02],
                        hip1=[0.4, 0.0], hip2=z, nip=[0.2, 0.0], f_h1n=z, f_h2n=z, f_on=z, f_d1=z, f_d2=z,
                        command=[0.1, 0.0], velocity=z, assist=p.AssistSource.HUMAN, feedback=p.Feedback.HAPTIC)


def _assist(seq: int = 0, sender: str = "ot1") -> p.AssistantInput:
    return p.AssistantInput(t=0.01 * seq, sender=sender, session=1, seq=seq, hip=[0.5, -0.25], hip_vel=[0.0, 0.0])


@pytest.fixture
def port() -> int:
    return free_tcp_port()


@pytest.fixture
def chair(port: int) -> Iterator[ChairLink]:
    with ChairLink(TransportConfig.loopback("arta", listen_port=port)) as link:
        yield link


@pytest.fixture
def console(chair: ChairLink, port: int) -> Iterator[ConsoleLink]:
    with ConsoleLink(TransportConfig.loopback("arta", connect_port=port)) as link:
        assert link.wait_for_chair(timeout_s=5.0)
        yield link


# --- configuration -----------------------------------------------------------------------------


def test_loopback_config_is_peer_mode_with_scouting_off() -> None:
    cfg = TransportConfig.loopback("arta", listen_port=7501, connect_port=7502)
    with cfg.zenoh_config() as zc:
        assert json.loads(zc.get_json("mode")) == "peer"
        assert json.loads(zc.get_json("scouting/multicast/enabled")) is False
        assert json.loads(zc.get_json("scouting/gossip/enabled")) is False
        assert json.loads(zc.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7501"]
        assert json.loads(zc.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7502"]
        assert json.loads(zc.get_json("access_control"))["enabled"] is False


def test_chair_without_endpoints_listens_on_loopback_only() -> None:
    with TransportConfig(chair_id="arta").zenoh_config(default_listen=ChairLink.default_listen) as zc:
        assert json.loads(zc.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_acl_allows_commands_only_for_the_assistant_role_and_only_under_its_own_name() -> None:
    acl = TransportConfig(chair_id="arta", users=USERS).access_control()
    assert acl is not None and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    put_in = rules["ot1:put:ingress"]
    # an account may put and query only the keys that end in its own name: the key says who sent it
    assert put_in["messages"] == ["put"] and "tandem/arta/cmd/assistant_input/ot1" in put_in["key_exprs"]
    assert all(k.endswith("/ot1") for k in put_in["key_exprs"] + rules["ot1:query:ingress"]["key_exprs"])
    assert rules["ot1:put:egress"]["messages"] == ["declare_subscriber"]  # SPEC §6
    assert "tandem/arta/cmd/assistant_input/*" in rules["ot1:put:egress"]["key_exprs"]  # the chair's subscriber
    assert "tandem/arta/srv/mode/ot1" in rules["ot1:query:ingress"]["key_exprs"]
    assert not any(r.startswith("rs1:put") for r in rules)
    assert not any("/srv/" in k for k in rules["rs1:query:ingress"]["key_exprs"])
    assert "tandem/arta/info/status/rs1" in rules["rs1:query:ingress"]["key_exprs"]
    assert "tandem/arta/state" in rules["rs1:subscribe:egress"]["key_exprs"]
    assert {s["id"]: s["usernames"] for s in acl["subjects"]} == {"user:rs1": ["rs1"], "user:ot1": ["ot1"]}
    assert not any("cert_common_names" in s for s in acl["subjects"])  # no mutual TLS: nothing to bind


def test_credentials_file_is_private_and_removed_after_open() -> None:
    cfg = TransportConfig(chair_id="arta", users=USERS)
    with cfg.zenoh_config() as zc:
        path = Path(json.loads(zc.get_json("transport/auth/usrpwd"))["dictionary_file"])
        assert path.read_text() == "ot1:assist-pw\nrs1:view-pw\n"
        assert path.stat().st_mode & 0o077 == 0
    assert not path.exists()


def test_from_file_reads_users_roles_and_tls(tmp_path: Path) -> None:
    (tmp_path / "ca.pem").write_text("x")
    f = tmp_path / "chair.yaml"
    f.write_text(
        "chair_id: arta\nlisten: [tls/0.0.0.0:7447]\nlease_ms: 1000\n"
        "users:\n  - {user: ot1, password: s1, role: assistant}\n  - {user: rs1, password: s2, role: viewer}\n"
        "roles:\n  viewer: {subscribe: [state, 'tandem/{chair_id}/scan']}\n  assistant: {put: [assistant_input]}\n"
        "tls: {root_ca_certificate: ca.pem, enable_mtls: true}\n"
    )
    cfg = TransportConfig.from_file(f)
    assert cfg.listen == ("tls/0.0.0.0:7447",) and cfg.users["ot1"] == ("s1", "assistant")
    assert cfg.tls is not None and cfg.tls.root_ca_certificate == str(tmp_path / "ca.pem") and cfg.tls.enable_mtls
    rules = {r["id"]: r for r in cfg.access_control()["rules"]}
    assert rules["rs1:subscribe:egress"]["key_exprs"] == ["tandem/arta/scan", "tandem/arta/state"]
    assert rules["ot1:put:ingress"]["key_exprs"] == ["tandem/arta/cmd/assistant_input/ot1"]
    with cfg.zenoh_config() as zc:
        assert json.loads(zc.get_json("transport/link/tls/enable_mtls")) is True
        assert json.loads(zc.get_json("transport/link/tx/lease")) == 1000


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("chair_id: arta\nlisten_on: []\n", "unknown key"),
        ("listen: []\n", "chair_id"),
        ("chair_id: a/b\n", "chair id"),
        ("chair_id: arta\nusers: [{user: x, password: y, role: boss}]\n", "unknown role"),
        ("chair_id: arta\nusers: [{user: x, password: y}]\n", r"users\[0\]"),
        ("chair_id: arta\nroles: {viewer: {publish: [state]}}\n", "unknown operation"),
        ("chair_id: arta\nroles: {viewer: {subscribe: [nosuchkey]}}\n", "neither a key name"),
        ("chair_id: arta\ntls: {root_ca_certificate: missing.pem}\n", "no file"),
        ("chair_id: [unclosed\n", "not valid"),
    ],
)
def test_from_file_names_what_is_wrong(tmp_path: Path, text: str, reason: str) -> None:
    f = tmp_path / "t.yaml"
    f.write_text(text)
    with pytest.raises(InputError, match=reason):
        TransportConfig.from_file(f)


# --- live links -------------------------------------------------------------------------------


def test_state_reaches_console_and_input_reaches_chair(chair: ChairLink, console: ConsoleLink) -> None:
    state: Latest[p.ChairState] = Latest()
    console.subscribe("state", state)
    assert _until(lambda: state.count > 0, send=lambda: chair.publish("state", _state(3)))
    assert state.get() == _state(3)

    inbox: Inbox[p.AssistantInput] = Inbox()
    chair.subscribe("assistant_input", inbox)
    assert _until(lambda: len(inbox) > 0, send=lambda: console.publish("assistant_input", _assist(1)))
    assert inbox.get(timeout_s=1.0) == _assist(1)


def test_links_refuse_the_wrong_direction_and_type(chair: ChairLink, console: ConsoleLink) -> None:
    with pytest.raises(TransportError):
        console.publish("state", _state())
    with pytest.raises(TransportError):
        chair.publish("assistant_input", _assist())
    with pytest.raises(TransportError):
        chair.publish("state", _assist())  # type: ignore[arg-type]
    with pytest.raises(TransportError):
        console.query("mode", p.ModeRequest(sender="ot1", assist="human", feedback="none"), timeout_s=0.0)


def test_queries_answer_reject_and_time_out(chair: ChairLink, console: ConsoleLink) -> None:
    chair.serve("mode", lambda r: p.StatusReply(ok=True, chair_id="arta", assist=r.assist, feedback=r.feedback))
    req = p.ModeRequest(sender="ot1", assist=p.AssistSource.LEARNED, feedback=p.Feedback.NONE)
    reply = _ask(console, "mode", req)
    assert reply.ok and reply.assist == p.AssistSource.LEARNED and reply.feedback == p.Feedback.NONE

    # an invalid request gets an error reply naming why, and is counted on the chair
    raw = list(console.session.get(console.key("mode", "ot1"), payload=b"{not json", timeout=2.0))
    assert len(raw) == 1 and raw[0].err is not None and "not JSON" in raw[0].err.payload.to_string()
    assert chair.rejected["mode"] == 1
    # a wildcard in the sender's place is nobody: refused before the payload is read
    raw = list(console.session.get(console.key("mode"), payload=p.encode(req), timeout=2.0))
    assert len(raw) == 1 and raw[0].err is not None and "sender '*'" in raw[0].err.payload.to_string()
    assert chair.rejected["mode"] == 2

    def broken(_: p.Message) -> p.Message:
        raise RuntimeError("disk full")

    chair.serve("train", broken)
    with pytest.raises(TransportError, match="disk full"):
        _ask(console, "train", p.TrainRequest(sender="ot1", recording="demo.mcap"))
    with pytest.raises(QueryTimeout):  # nobody serves status
        console.query("status", p.StatusRequest(), timeout_s=0.2)


def test_liveliness_lists_chairs_and_notices_a_closed_one(port: int) -> None:
    with ConsoleLink(TransportConfig.loopback("arta", listen_port=port)) as console:
        with ChairLink(TransportConfig.loopback("arta", connect_port=port)):
            assert console.wait_for_chair("arta", timeout_s=5.0)
            assert console.chairs() == ["arta"]
        assert console.wait_for_chair("arta", timeout_s=5.0, alive=False)
        assert console.chairs() == []


def test_10000_malformed_messages_per_command_key_are_counted_and_survived(chair: ChairLink, console: ConsoleLink) -> None:
    rng = np.random.default_rng(1)
    slots = {name: Latest() for name in ("assistant_input", "user_input", "estop")}
    for name, slot in slots.items():
        chair.subscribe(name, slot)
    good = {
        "assistant_input": _assist(1),
        "user_input": p.UserInput(t=0.0, sender="ot1", session=1, seq=1, hip=[0.1, 0.1], hip_vel=[0.0, 0.0]),
        "estop": p.EStop(sender="ot1"),
    }
    for name in slots:  # make sure the chair's subscriber is known before flooding
        assert _until(lambda: slots[name].count > 0, send=lambda: console.publish(name, good[name]))
    valid = json.loads(p.encode(_assist(2)))
    bad_values = [1e999, -1e999, 2.0, -1.5, None, "x", [], [float("nan")] * 2]
    n = 10_000
    for name in slots:
        k = console.key(name, "ot1")
        for i in range(n):
            kind = i % 4
            if kind == 0:
                payload = rng.integers(0, 256, 1 + i % 64, dtype=np.uint8).tobytes()
            elif kind == 1:
                payload = b'{"schema": "tandem.AssistantInput", "version": 1, "data": {' + str(i).encode()
            elif kind == 2:  # non-finite / out of range numbers
                env = dict(valid, data=dict(valid["data"], hip=[bad_values[(i // 4) % 4], 0.0]))
                payload = json.dumps(env).encode()  # json writes Infinity for 1e999: refused
            else:  # a valid message on the wrong key, or junk fields
                env = dict(valid, data=dict(valid["data"], seq=bad_values[i % len(bad_values)]))
                payload = json.dumps(env).encode() if name != "assistant_input" or i % 8 else p.encode(good["estop"])
            console.session.put(k, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    before = {name: slot.count for name, slot in slots.items()}
    for name in slots:  # one good message after the flood: when it lands, the flood has too
        console.publish(name, good[name])
        assert slots[name].wait(timeout_s=10.0, after=before[name]) is not None
    for name in slots:  # every bad payload refused, or dropped unread when the flood outran the intake
        assert chair.rejected[name] + chair.dropped.get(name, 0) == n, (name, chair.last_rejection.get(name))
        assert chair.received[name] == before[name] + 1
    assert console.session.is_closed() is False


def test_the_intake_handles_a_small_payload_where_it_arrives_and_queues_the_rest_in_order() -> None:
    seen: list[tuple[bytes, str]] = []
    gate = threading.Event()

    def handle(_: float, __: str, payload: bytes) -> None:
        if payload == b"slow payload":
            gate.wait(5.0)
        seen.append((payload, threading.current_thread().name))

    intake = _Intake("k", handle, inline_max_bytes=8)
    try:
        intake.push(0.0, b"small")  # nothing queued: handled here, at once
        assert seen == [(b"small", threading.current_thread().name)] and intake.inline == 1
        intake.push(0.0, b"a payload over the limit")  # too big to decode inline: the intake's thread
        assert _until(lambda: len(seen) == 2) and seen[1][1] == "tandem-intake-k"
        intake.push(0.0, b"slow payload")  # over the limit, and a backlog: while it is handled, small ones queue behind it
        for i in range(3):
            intake.push(0.0, b"%d" % i)
        gate.set()
        assert _until(lambda: len(seen) == 6)
        assert [s for s, _ in seen[2:]] == [b"slow payload", b"0", b"1", b"2"]  # arrival order kept
        assert intake.inline == 1
    finally:
        intake.close()


def test_a_raising_callback_is_counted_not_propagated(chair: ChairLink, console: ConsoleLink) -> None:
    def bad(_: p.Message) -> None:
        raise ValueError("bug")

    chair.subscribe("estop", bad)
    assert _until(lambda: chair.callback_errors["estop"] > 0, send=lambda: console.publish("estop", p.EStop(sender="ot1")))


# --- access control -----------------------------------------------------------------------------


def test_acl_lets_only_the_assistant_command_the_chair(port: int) -> None:
    with ChairLink(TransportConfig.loopback("arta", listen_port=port, users=USERS)) as chair:
        inbox: Inbox[p.AssistantInput] = Inbox()
        chair.subscribe("assistant_input", inbox)
        chair.serve("mode", lambda r: p.StatusReply(ok=True, assist=r.assist))
        chair.serve("status", lambda r: p.StatusReply(ok=True, chair_id="arta"))
        def mode(sender: str) -> p.ModeRequest:
            return p.ModeRequest(sender=sender, assist=p.AssistSource.HUMAN, feedback=p.Feedback.HAPTIC)

        def console(user: str | None, password: str | None) -> ConsoleLink:
            return ConsoleLink(TransportConfig.loopback("arta", connect_port=port, user=user, password=password))

        # no credentials: the chair refuses the session outright
        with console(None, None) as anon:
            assert not anon.wait_for_chair(timeout_s=1.0)
            for seq in range(5):
                anon.publish("assistant_input", _assist(seq, "anon"))
            with pytest.raises(QueryTimeout):
                anon.query("status", p.StatusRequest(), timeout_s=0.3)

        # a viewer is connected and sees the chair, reads status, but its commands are dropped
        with console("rs1", "view-pw") as viewer:
            assert viewer.wait_for_chair(timeout_s=5.0)
            state: Latest[p.ChairState] = Latest()
            viewer.subscribe("state", state)
            assert _until(lambda: state.count > 0, send=lambda: chair.publish("state", _state(1)))
            assert _ask(viewer, "status", p.StatusRequest(sender="rs1")).ok
            with pytest.raises(QueryTimeout):
                viewer.query("mode", mode("rs1"), timeout_s=0.3)
            for seq in range(20):
                viewer.publish("assistant_input", _assist(seq, "rs1"))

        # the assistant gets through
        with console("ot1", "assist-pw") as assistant:
            assert assistant.wait_for_chair(timeout_s=5.0)
            assert _until(lambda: len(inbox) > 0, send=lambda: assistant.publish("assistant_input", _assist(1)))
            assert _ask(assistant, "mode", mode("ot1")).ok
        assert {m.sender for m in inbox.drain()} == {"ot1"}


# --- identity: the sender is the key's last chunk ---------------------------------------------------


def _raw_put(link: ConsoleLink, key_sender: str | None, message: p.Message) -> None:
    """A put as a hand-written driver or an attacker makes it: any key, any body (same priority and
    congestion control for every put of a test, so they arrive in the order sent)."""
    link.session.put(link.key("assistant_input", key_sender), p.encode(message),
                     congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME)


def _first_after_warm_up(inbox: Inbox[p.AssistantInput]) -> p.AssistantInput | None:
    """The first message after the warm-up puts (seq 0: some may still land after the first)."""
    while (msg := inbox.get(timeout_s=5.0)) is not None and msg.seq == 0:
        pass
    return msg


def test_a_body_naming_another_sender_than_its_key_is_refused_and_counted(chair: ChairLink, console: ConsoleLink) -> None:
    inbox: Inbox[p.AssistantInput] = Inbox()
    chair.subscribe("assistant_input", inbox)
    assert _until(lambda: len(inbox) > 0, send=lambda: _raw_put(console, "ot2", _assist(0, "ot2")))
    _raw_put(console, "ot2", _assist(1, "ot1"))  # ot2's key, a body claiming ot1
    _raw_put(console, None, _assist(2, "ot1"))  # a wildcard where the sender goes
    _raw_put(console, "ot2", _assist(3, "ot2"))  # once this lands, the two before it have too
    first = _first_after_warm_up(inbox)
    assert first is not None and (first.sender, first.seq) == ("ot2", 3)
    assert chair.forged["assistant_input"] == 1 and chair.rejected["assistant_input"] == 2
    chair.serve("takeover", lambda r: p.StatusReply(ok=True, controller=r.sender))
    assert _ask(console, "takeover", p.TakeOverRequest(sender="ot1")).controller == "ot1"
    raw = list(console.session.get(console.key("takeover", "ot2"), payload=p.encode(p.TakeOverRequest(sender="ot1")),
                                   timeout=2.0))
    assert len(raw) == 1 and raw[0].err is not None and "not the key's 'ot2'" in raw[0].err.payload.to_string()
    assert chair.forged["takeover"] == 1


def test_under_acl_an_account_cannot_put_or_query_as_another(port: int) -> None:
    users = {"ot1": ("pw1", "assistant"), "ot2": ("pw2", "assistant")}
    with ChairLink(TransportConfig.loopback("arta", listen_port=port, users=users)) as chair:
        inbox: Inbox[p.AssistantInput] = Inbox()
        chair.subscribe("assistant_input", inbox)
        chair.serve("takeover", lambda r: p.StatusReply(ok=True, controller=r.sender))
        with ConsoleLink(TransportConfig.loopback("arta", connect_port=port, user="ot2", password="pw2")) as ot2:
            assert ot2.wait_for_chair(timeout_s=5.0)
            with pytest.raises(TransportError, match="not this link's user 'ot2'"):
                ot2.publish("assistant_input", _assist(1, "ot1"))
            with pytest.raises(TransportError, match="not this link's user 'ot2'"):
                ot2.query("takeover", p.TakeOverRequest(sender="ot1"), timeout_s=1.0)
            assert _until(lambda: len(inbox) > 0, send=lambda: _raw_put(ot2, "ot2", _assist(0, "ot2")))
            _raw_put(ot2, "ot1", _assist(5, "ot1"))  # ot1's key: zenoh's ACL drops it at the chair
            _raw_put(ot2, None, _assist(6, "ot1"))  # a wildcard key: not within ot2's keys either
            _raw_put(ot2, "ot2", _assist(7, "ot1"))  # its own key, ot1 in the body: forged
            _raw_put(ot2, "ot2", _assist(8, "ot2"))
            first = _first_after_warm_up(inbox)
            assert first is not None and (first.sender, first.seq) == ("ot2", 8)
            assert chair.forged["assistant_input"] == 1 and chair.rejected["assistant_input"] == 1
            assert _ask(ot2, "takeover", p.TakeOverRequest(sender="ot2")).controller == "ot2"
            for sender in ("ot1", None):  # another's or a wildcard query never reaches the chair
                body = p.encode(p.TakeOverRequest(sender="ot1"))
                assert list(ot2.session.get(ot2.key("takeover", sender), payload=body, timeout=0.5)) == []
            assert chair.received["takeover"] == 1


@pytest.mark.parametrize("name", ["@ot1", "a/b", "a*", "", "x" * 65])
def test_user_names_must_be_usable_as_a_key_chunk(name: str) -> None:
    with pytest.raises(InputError, match="user"):
        TransportConfig(chair_id="arta", users={name: ("pw", "assistant")})
    with pytest.raises(InputError, match="user"):
        TransportConfig(chair_id="arta", user=name, password="pw")


# --- certificates bound to their user (mutual TLS) ----------------------------------------------------


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A test CA and certificates for the chair (localhost) and the accounts ot1 and ot2 (their
    common names), made with openssl."""
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("openssl is not installed")
    d = tmp_path_factory.mktemp("certs")

    def run(*args: str) -> None:
        subprocess.run([openssl, *args], cwd=d, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=tandem-test-ca")
    for name in ("chair", "ot1", "ot2"):
        run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}-key.pem", "-out", f"{name}.csr",
            "-subj", f"/CN={name}")
        (d / f"{name}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial",
            "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext")
    return d


def test_with_mutual_tls_an_account_needs_its_own_certificate(certs: Path, port: int) -> None:
    users = {"ot1": ("pw1", "assistant"), "ot2": ("pw2", "assistant")}
    endpoint = f"tls/localhost:{port}"
    chair_tls = TlsConfig(root_ca_certificate=str(certs / "ca.pem"), listen_certificate=str(certs / "chair.pem"),
                          listen_private_key=str(certs / "chair-key.pem"), enable_mtls=True)
    chair_cfg = TransportConfig(chair_id="arta", listen=(endpoint,), users=users, tls=chair_tls)
    assert chair_cfg.binds_certificates
    subjects = {s["id"]: s for s in chair_cfg.access_control()["subjects"]}
    assert subjects["user:ot1"] == {"id": "user:ot1", "usernames": ["ot1"], "cert_common_names": ["ot1"]}

    def console(cert: str, user: str, password: str) -> ConsoleLink:
        tls = TlsConfig(root_ca_certificate=str(certs / "ca.pem"), connect_certificate=str(certs / f"{cert}.pem"),
                        connect_private_key=str(certs / f"{cert}-key.pem"), enable_mtls=True)
        return ConsoleLink(TransportConfig(chair_id="arta", connect=(endpoint,), user=user, password=password, tls=tls))

    with ChairLink(chair_cfg) as chair:
        chair.serve("takeover", lambda r: p.StatusReply(ok=True, controller=r.sender))
        # another account's certificate with ot1's password: the session opens, but ot1's rules need
        # ot1's certificate too, so nothing it sends is allowed
        with console("ot2", "ot1", "pw1") as wrong:
            with pytest.raises(QueryTimeout):
                wrong.query("takeover", p.TakeOverRequest(sender="ot1"), timeout_s=0.5)
            as_holder = p.encode(p.TakeOverRequest(sender="ot2"))  # nor as the account whose certificate it holds
            assert list(wrong.session.get(wrong.key("takeover", "ot2"), payload=as_holder, timeout=0.5)) == []
        with console("ot1", "ot1", "pw1") as right:
            assert _ask(right, "takeover", p.TakeOverRequest(sender="ot1")).controller == "ot1"
        assert chair.received["takeover"] == 1


def test_the_default_says_it_has_no_authentication() -> None:
    assert TransportConfig(chair_id="arta").exposure().startswith(
        "NO AUTHENTICATION on tcp/127.0.0.1:7447: every process and user on this machine can take over")
    wide = TransportConfig(chair_id="arta", listen=("tcp/0.0.0.0:7447",)).exposure()
    assert wide.startswith("NO AUTHENTICATION on tcp/0.0.0.0:7447: anyone on the network")
    assert TransportConfig(chair_id="arta", users=USERS).exposure() == (
        "access control on tcp/127.0.0.1:7447: 2 account(s), user name and password "
        "(no mutual TLS: certificates are not checked)")
