"""A thin, typed façade over eclipse-zenoh 1.x for the chair and its consoles (SPEC §6).

Why a façade: the rules that keep a live chair safe are easy to get wrong one call at a time —
keep every subscriber referenced, never block or re-enter zenoh in a callback, BLOCK congestion
control on control streams, a timeout on every query, always close the session, never let a bad
payload raise into zenoh's threads. ``ChairLink`` and ``ConsoleLink`` apply them once, speak only
the messages of :mod:`chair_runtime.protocol`, and count what they refuse.

Security comes from :class:`TransportConfig`: user/password, TLS and an access-control list
generated from role grants (only the assistant role may put command keys or query the mode and
training services; viewers only subscribe and read status and map).

Identity comes from the key, not the body: every console→chair key ends in its sender
(``tandem/<chair>/cmd/assistant_input/<sender>``), the chair listens on ``…/*`` and refuses a
message whose body ``sender`` is not that last chunk. With accounts the generated ACL lets each
user put and query only keys ending in its own name, so the sender is the authenticated user
(and with mutual TLS, also the common name of its certificate). Without accounts it is
self-declared: any process that reaches the chair can claim any sender.
"""

from __future__ import annotations

import collections
import json
import math
import os
import re
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar

import yaml
import zenoh

from tandem.chair_runtime.protocol import (
    CHAIR_TO_CONSOLE,
    CONSOLE_TO_CHAIR,
    KEYS,
    Message,
    ProtocolError,
    check_size,
    decode,
    decode_reply,
    encode,
    identity_of,
    key,
)
from tandem.common.errors import InputError

DEFAULT_PORT = 7447
LOOPBACK_LISTEN = (f"tcp/127.0.0.1:{DEFAULT_PORT}",)
"""Where a chair listens when nothing says otherwise: loopback only, never the network."""

M = TypeVar("M", bound=Message)


class TransportError(RuntimeError):
    """A query that got no valid answer, or a link used the wrong way round."""


class QueryTimeout(TransportError):
    """No reply arrived within the timeout."""


# --- configuration ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TlsConfig:
    """Certificate paths for ``tls/…`` endpoints; ``enable_mtls`` also checks the peer's."""

    root_ca_certificate: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    enable_mtls: bool = False

    def as_zenoh(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: v for k, v in self.__dict__.items() if v is not None and k != "enable_mtls"}
        out["enable_mtls"] = self.enable_mtls
        return out


Grants = Mapping[str, Mapping[str, tuple[str, ...]]]
_USER_NAME = r"[A-Za-z0-9_.-][A-Za-z0-9_.@-]{0,63}"  # a sender id too: the last chunk of the user's keys
OPERATIONS = ("subscribe", "put", "query")


def default_roles() -> dict[str, dict[str, tuple[str, ...]]]:
    """Role grants from the key table: viewers read, assistants also command."""
    readable = tuple(n for n, s in KEYS.items() if s.direction == CHAIR_TO_CONSOLE)
    viewer_queries = tuple(n for n, s in KEYS.items() if s.kind == "queryable" and s.role == "viewer")
    all_queries = tuple(n for n, s in KEYS.items() if s.kind == "queryable")
    commands = tuple(n for n, s in KEYS.items() if s.kind == "put" and s.direction == CONSOLE_TO_CHAIR)
    return {
        "viewer": {"subscribe": readable, "query": viewer_queries},
        "assistant": {"subscribe": readable, "query": all_queries, "put": commands},
    }


# What a chair must let through, per console operation (SPEC §6: a subscriber only receives a put
# when its declare_subscriber is allowed too, and a queryable only answers if declared to them).
_ACL_MESSAGES: dict[str, dict[str, list[str]]] = {
    "subscribe": {
        "ingress": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
        "egress": ["put", "liveliness_token"],
    },
    "put": {"ingress": ["put"], "egress": ["declare_subscriber"]},
    "query": {"ingress": ["query"], "egress": ["declare_queryable", "reply"]},
}


@dataclass(frozen=True)
class TransportConfig:
    """How one node joins the Zenoh network. Turn it into a ``zenoh.Config`` with
    :meth:`zenoh_config`; build it in code, with :meth:`loopback` for tests, or :meth:`from_file`.

    ``user``/``password`` are this node's own credentials. ``users`` (user → (password, role))
    makes a chair check credentials and enforce the role grants ``roles`` with zenoh's access
    control (default deny).
    """

    chair_id: str
    mode: Literal["peer", "client"] = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    user: str | None = None
    password: str | None = None
    users: Mapping[str, tuple[str, str]] = field(default_factory=dict)
    roles: Grants = field(default_factory=default_roles)
    tls: TlsConfig | None = None
    lease_ms: int | None = None

    def __post_init__(self) -> None:
        key("state", self.chair_id)  # validates the id
        if self.mode not in ("peer", "client"):
            raise InputError(f"transport: mode must be 'peer' or 'client', got {self.mode!r}")
        if (self.user is None) != (self.password is None):
            raise InputError("transport: user and password go together")
        if self.user is not None and not re.fullmatch(_USER_NAME, self.user):
            raise InputError(f"transport: user {self.user!r}: user names are 1–64 of [A-Za-z0-9_.@-], not starting with '@'")
        for name, (password, role) in self.users.items():
            if not re.fullmatch(_USER_NAME, name) or not password or "\n" in password:
                raise InputError(f"transport: users.{name}: user names are 1–64 of [A-Za-z0-9_.@-], not starting "
                                 "with '@', passwords non-empty single-line")
            if role not in self.roles:
                raise InputError(f"transport: users.{name}: unknown role {role!r}; roles are {', '.join(self.roles)}")
        for role, grants in self.roles.items():
            for op, entries in grants.items():
                if op not in OPERATIONS:
                    raise InputError(f"transport: roles.{role}.{op}: unknown operation; use {', '.join(OPERATIONS)}")
                for entry in entries:
                    self._expand(entry, where=f"roles.{role}.{op}")
        if self.lease_ms is not None and self.lease_ms <= 0:
            raise InputError(f"transport: lease_ms must be > 0, got {self.lease_ms}")

    @classmethod
    def loopback(cls, chair_id: str, *, listen_port: int | None = None, connect_port: int | None = None,
                 **options: Any) -> TransportConfig:
        """Peer mode on tcp/127.0.0.1 with scouting off: what tests and one-machine demos use."""
        return cls(
            chair_id=chair_id,
            listen=(f"tcp/127.0.0.1:{listen_port}",) if listen_port is not None else (),
            connect=(f"tcp/127.0.0.1:{connect_port}",) if connect_port is not None else (),
            **options,
        )

    def with_credentials(self, user: str | None, password: str | None) -> TransportConfig:
        return replace(self, user=user, password=password)

    # -- access control ------------------------------------------------------------------------
    def _expand(self, entry: str, *, where: str, sender: str = "*") -> str:
        """A grant's key expression; console→chair keys (and ``{sender}`` in an expression) end in
        ``sender``: one user's own name, or ``*`` for the chair's declarations to everyone."""
        if entry == "alive":  # consoles watch every chair's token with one wildcard subscriber
            return KEYS["alive"].template.format(chair_id="*")
        if entry in KEYS:
            return KEYS[entry].key(self.chair_id, sender)
        if "/" not in entry or not entry.strip() or any(c in entry for c in " #?$"):
            raise InputError(f"transport: {where}: {entry!r} is neither a key name ({', '.join(KEYS)}) nor a key expression")
        return entry.replace("{chair_id}", self.chair_id).replace("{sender}", sender)

    @property
    def binds_certificates(self) -> bool:
        """With mutual TLS a chair's account is only valid with a certificate whose common name
        is the user name: zenoh's ACL subject then requires both (a password alone, or another
        account's certificate with it, gets no permission at all)."""
        return bool(self.users) and self.tls is not None and self.tls.enable_mtls

    def access_control(self) -> dict[str, Any] | None:
        """Zenoh's ``access_control`` section for this chair, or None without accounts.

        One subject per user (its user name, and with :attr:`binds_certificates` its certificate's
        common name too). Ingress puts and queries are allowed only on keys ending in the user's
        own name, so the key a message arrives on says who sent it; the chair's declarations
        (egress) cover every sender's key."""
        if not self.users:
            return None
        rules, subjects, policies = [], [], []
        for user, (_, role) in sorted(self.users.items()):
            subject: dict[str, Any] = {"id": f"user:{user}", "usernames": [user]}
            if self.binds_certificates:
                subject["cert_common_names"] = [user]
            ids = []
            for op, entries in self.roles[role].items():
                for flow, messages in _ACL_MESSAGES[op].items():
                    who = user if flow == "ingress" else "*"
                    exprs = sorted({self._expand(e, where=f"roles.{role}.{op}", sender=who) for e in entries})
                    if not exprs:
                        continue
                    rule_id = f"{user}:{op}:{flow}"
                    rules.append({"id": rule_id, "permission": "allow", "flows": [flow],
                                  "messages": messages, "key_exprs": exprs})
                    ids.append(rule_id)
            if ids:
                subjects.append(subject)
                policies.append({"rules": ids, "subjects": [subject["id"]]})
        return {"enabled": True, "default_permission": "deny", "rules": rules,
                "subjects": subjects, "policies": policies}

    def exposure(self, *, default_listen: tuple[str, ...] = LOOPBACK_LISTEN) -> str:
        """One line saying who can command a chair with this config: printed at start, because
        the default (no accounts) authenticates nobody."""
        listen = self.listen or (() if self.connect else default_listen)
        where = ", ".join(listen or self.connect) or "its endpoints"
        if self.users:
            how = ("user name and password, each account's certificate bound to it (mutual TLS)"
                   if self.binds_certificates else "user name and password (no mutual TLS: certificates are not checked)")
            return f"access control on {where}: {len(self.users)} account(s), {how}"
        loopback = all(_is_loopback(ep) for ep in listen) and not self.connect
        scope = "every process and user on this machine" if loopback else "anyone on the network"
        return (f"NO AUTHENTICATION on {where}: {scope} can take over, drive HIP2, change the mode and record "
                "(add accounts with --config: docs/deployment.md §4)")

    # -- zenoh.Config ----------------------------------------------------------------------------
    @contextmanager
    def zenoh_config(self, *, default_listen: tuple[str, ...] = ()) -> Iterator[zenoh.Config]:
        """The ``zenoh.Config``. A context manager because a chair's credentials dictionary must be
        a file for zenoh: it is written private (0600) for the open and removed afterwards."""
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        conf.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip_scouting))
        listen = self.listen or (() if self.connect else default_listen)
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.lease_ms is not None:
            conf.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        if self.tls is not None:
            conf.insert_json5("transport/link/tls", json.dumps(self.tls.as_zenoh()))
        acl = self.access_control()
        if acl is not None:
            conf.insert_json5("access_control", json.dumps(acl))
        usrpwd: dict[str, str] = {}
        if self.user is not None:
            usrpwd.update(user=self.user, password=self.password or "")
        with tempfile.TemporaryDirectory(prefix="tandem-auth-") as tmp:
            if self.users:
                path = Path(tmp) / "credentials.txt"
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                with os.fdopen(fd, "w") as fh:
                    fh.writelines(f"{u}:{pw}\n" for u, (pw, _) in sorted(self.users.items()))
                usrpwd["dictionary_file"] = str(path)
            if usrpwd:
                conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
            yield conf

    # -- files -----------------------------------------------------------------------------------
    @classmethod
    def from_file(cls, path: str | Path) -> TransportConfig:
        """Read a YAML (or JSON) transport file; relative certificate paths are relative to it.

        Keys: chair_id, mode, listen, connect, multicast_scouting, gossip_scouting, user, password,
        users (list of {user, password, role}), roles ({role: {subscribe|put|query: [key name or
        key expression]}}), tls ({root_ca_certificate, listen_certificate, listen_private_key,
        connect_certificate, connect_private_key, enable_mtls}), lease_ms.
        """
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise InputError(f"{path}: cannot read: {exc.strerror}") from None
        try:
            if path.suffix == ".json5":
                try:
                    import json5  # type: ignore[import-not-found]
                except ImportError:  # YAML flow style reads most JSON5 (no // comments)
                    data = yaml.safe_load(text)
                else:
                    data = json5.loads(text)
            else:
                data = yaml.safe_load(text)
        except Exception as exc:  # noqa: BLE001 — any parser's error is the user's file
            raise InputError(f"{path}: not valid YAML/JSON5: {' '.join(str(exc).split())[:160]}") from None
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a mapping at the top level")
        return cls._from_mapping(data, base=path.parent, where=str(path))

    @classmethod
    def _from_mapping(cls, data: dict, *, base: Path, where: str) -> TransportConfig:
        allowed = {"chair_id", "mode", "listen", "connect", "multicast_scouting", "gossip_scouting",
                   "user", "password", "users", "roles", "tls", "lease_ms"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise InputError(f"{where}: unknown key(s) {', '.join(map(str, unknown))}; allowed: {', '.join(sorted(allowed))}")
        if "chair_id" not in data:
            raise InputError(f"{where}: chair_id is required")

        def strings(name: str) -> tuple[str, ...]:
            value = data.get(name, [])
            if isinstance(value, str):
                value = [value]
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise InputError(f"{where}: {name} must be a list of strings")
            return tuple(value)

        users: dict[str, tuple[str, str]] = {}
        for i, entry in enumerate(data.get("users") or []):
            if not isinstance(entry, dict) or set(entry) != {"user", "password", "role"}:
                raise InputError(f"{where}: users[{i}] must have exactly user, password, role")
            users[str(entry["user"])] = (str(entry["password"]), str(entry["role"]))
        roles: dict[str, dict[str, tuple[str, ...]]] = default_roles()
        if data.get("roles") is not None:
            if not isinstance(data["roles"], dict):
                raise InputError(f"{where}: roles must map a role to {{subscribe|put|query: [keys]}}")
            roles = {}
            for role, grants in data["roles"].items():
                if not isinstance(grants, dict):
                    raise InputError(f"{where}: roles.{role} must map operations to key lists")
                roles[str(role)] = {str(op): tuple(map(str, keys or [])) for op, keys in grants.items()}
        tls = None
        if data.get("tls") is not None:
            raw = data["tls"]
            fields = set(TlsConfig.__dataclass_fields__)
            if not isinstance(raw, dict) or set(raw) - fields:
                raise InputError(f"{where}: tls keys must be among {', '.join(sorted(fields))}")
            resolved = {}
            for k, v in raw.items():
                if k == "enable_mtls":
                    resolved[k] = bool(v)
                    continue
                p = Path(str(v))
                p = p if p.is_absolute() else base / p
                if not p.is_file():
                    raise InputError(f"{where}: tls.{k}: no file {p}")
                resolved[k] = str(p)
            tls = TlsConfig(**resolved)
        try:
            return cls(
                chair_id=str(data["chair_id"]),
                mode=data.get("mode", "peer"),
                listen=strings("listen"),
                connect=strings("connect"),
                multicast_scouting=bool(data.get("multicast_scouting", False)),
                gossip_scouting=bool(data.get("gossip_scouting", False)),
                user=None if data.get("user") is None else str(data["user"]),
                password=None if data.get("password") is None else str(data["password"]),
                users=users,
                roles=roles,
                tls=tls,
                lease_ms=None if data.get("lease_ms") is None else int(data["lease_ms"]),
            )
        except ProtocolError as exc:
            raise InputError(f"{where}: {exc}") from None
        except InputError as exc:
            raise InputError(f"{where}: {str(exc).removeprefix('transport: ')}") from None


def _is_loopback(endpoint: str) -> bool:
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def free_tcp_port() -> int:
    """A loopback TCP port free right now (zenoh does not report the port it bound for ``:0``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- hand-off slots for callbacks -------------------------------------------------------------


class Latest(Generic[M]):
    """A latest-value slot: the callback stores, the control loop reads; never blocks the writer."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: M | None = None
        self._count = 0

    def __call__(self, message: M) -> None:
        with self._cond:
            self._value = message
            self._count += 1
            self._cond.notify_all()

    @property
    def count(self) -> int:
        return self._count

    def get(self) -> M | None:
        with self._cond:
            return self._value

    def wait(self, *, timeout_s: float, after: int = 0) -> M | None:
        """The newest value once more than ``after`` have arrived, or None after ``timeout_s``."""
        with self._cond:
            self._cond.wait_for(lambda: self._count > after, timeout=timeout_s)
            return self._value if self._count > after else None


class Inbox(Generic[M]):
    """A bounded FIFO for event streams: full → the oldest is dropped and counted, never blocking."""

    def __init__(self, maxlen: int = 1024) -> None:
        self._items: collections.deque[M] = collections.deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self.dropped = 0

    def __call__(self, message: M) -> None:
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self.dropped += 1
            self._items.append(message)
            self._cond.notify_all()

    def __len__(self) -> int:
        return len(self._items)

    def get(self, *, timeout_s: float) -> M | None:
        with self._cond:
            self._cond.wait_for(lambda: bool(self._items), timeout=timeout_s)
            return self._items.popleft() if self._items else None

    def drain(self) -> list[M]:
        with self._cond:
            out = list(self._items)
            self._items.clear()
            return out


# --- the intake: zenoh's thread stamps and queues, a thread of ours decodes (small ones inline) ---

INTAKE_DEPTH = 64
"""Payloads queued per key before the oldest is dropped: a flood costs CPU, never a backlog."""
INLINE_MAX_BYTES = 1024
"""A payload this small (a device sample) is decoded where it arrives when nothing is queued."""


class _Intake:
    """One key's bounded, drop-oldest queue of ``(arrival time, sender from the key, payload)``,
    drained by its own thread, with an inline fast path.

    Why: the arrival time, not the decode time, is what tells the watchdogs how fresh an input is;
    and a slow or flooded key must not delay every other key behind it on zenoh's network thread.
    A small payload (``inline_max_bytes``: a joystick sample, decoded in tens of µs) arriving while
    nothing is queued or being decoded is handled on the arriving thread at once — no hand-over
    to a thread that must first win the GIL — so a haptic input reaches the loop without waiting.
    Anything else, and everything during a backlog, goes through the queue in order."""

    def __init__(self, name: str, handle: Callable[[float, str, bytes], None], *, inline_max_bytes: int = 0) -> None:
        self.name = name
        self._handle = handle
        self._inline_max_bytes = inline_max_bytes
        self._items: collections.deque[tuple[float, str, bytes]] = collections.deque(maxlen=INTAKE_DEPTH)
        self._cond = threading.Condition()
        self._busy = False  # a payload is being handled (inline or by the thread): order is kept
        self._closed = False
        self.dropped = 0
        self.inline = 0  # handled on the arriving thread
        self._thread = threading.Thread(target=self._run, name=f"tandem-intake-{name}", daemon=True)
        self._thread.start()

    def push(self, arrival_t: float, payload: bytes, sender: str = "") -> None:
        with self._cond:
            if self._closed:
                return
            if not self._busy and not self._items and len(payload) <= self._inline_max_bytes:
                self._busy = True
                self.inline += 1
            else:
                if len(self._items) == INTAKE_DEPTH:
                    self.dropped += 1
                self._items.append((arrival_t, sender, payload))
                self._cond.notify()
                return
        try:
            self._handle(arrival_t, sender, payload)
        finally:
            with self._cond:
                self._busy = False
                if self._items:
                    self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: (self._items and not self._busy) or self._closed)
                if self._closed:
                    return
                batch = list(self._items)
                self._items.clear()
                self._busy = True
            try:
                for arrival_t, sender, payload in batch:
                    self._handle(arrival_t, sender, payload)
            finally:
                with self._cond:
                    self._busy = False

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)


# --- links ------------------------------------------------------------------------------------


class _Link:
    """Shared machinery of both ends: session lifetime, typed publish/subscribe, counters."""

    _publishes: str = ""  # direction this end may publish
    default_listen: tuple[str, ...] = ()  # where an end with no endpoints configured listens

    def __init__(self, config: TransportConfig, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.clock = clock  # stamps arrivals (the chair passes its own clock)
        self._intakes: list[_Intake] = []
        self._session: zenoh.Session | None = None
        self._handles: list[Any] = []  # every subscriber / queryable / token: dropped ones stop
        self._publishers: dict[tuple[str, str | None], zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self.rejected: collections.Counter[str] = collections.Counter()
        self.received: collections.Counter[str] = collections.Counter()
        self.callback_errors: collections.Counter[str] = collections.Counter()
        self.forged: collections.Counter[str] = collections.Counter()  # body sender ≠ the key's
        self.last_rejection: dict[str, str] = {}

    # -- lifetime --------------------------------------------------------------------------------
    def open(self) -> _Link:
        if self._session is None:
            with self.config.zenoh_config(default_listen=self.default_listen) as conf:
                self._session = zenoh.open(conf)
            self._on_open()
        return self

    def _on_open(self) -> None:
        pass

    def close(self) -> None:
        session, self._session = self._session, None
        self._handles.clear()
        self._publishers.clear()
        if session is not None and not session.is_closed():
            session.close()
        for intake in self._intakes:
            intake.close()
        self._intakes.clear()

    def __enter__(self) -> _Link:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise TransportError("link is not open (use it as a context manager)")
        return self._session

    def key(self, name: str, sender: str | None = None) -> str:
        """``name``'s key for this link's chair; console→chair keys end in ``sender`` (None: ``*``)."""
        return key(name, self.config.chair_id, sender)

    def _forged(self, name: str, key_expr: str, message: Message, sender: str) -> str:
        """Why the body's ``sender`` is not the key's (``sender``), refused and counted; "" when it is."""
        if getattr(message, "sender", sender) == sender:
            return ""
        why = f"{name}: sender {message.sender!r} in the body is not the key's {sender!r} ({key_expr})"
        self._reject(name, why)
        self._count(self.forged, name)
        return why

    # -- counting, never raising into zenoh ---------------------------------------------------
    def _reject(self, name: str, reason: str) -> None:
        with self._lock:
            self.rejected[name] += 1
            self.last_rejection[name] = reason

    def _count(self, counter: collections.Counter[str], name: str) -> None:
        with self._lock:
            counter[name] += 1

    def _spec(self, name: str, *, kind: str, direction: str) -> Any:
        spec = KEYS.get(name)
        if spec is None:
            raise TransportError(f"unknown key name {name!r}; known: {', '.join(KEYS)}")
        if spec.kind != kind or spec.direction != direction:
            raise TransportError(f"{type(self).__name__} cannot use {name!r} ({spec.kind}, {spec.direction}) this way")
        return spec

    # -- pub/sub -----------------------------------------------------------------------------------
    def publish(self, name: str, message: Message) -> None:
        """Send ``message`` on key ``name``: BLOCK congestion control for control streams."""
        spec = self._spec(name, kind="put", direction=self._publishes)
        if not isinstance(message, spec.model):
            raise TransportError(f"{name} carries {spec.model.__name__}, got {type(message).__name__}")
        sender = self._sender_of(name, message) if spec.per_sender else None
        pub = self._publishers.get((name, sender))
        if pub is None:
            cc = zenoh.CongestionControl.BLOCK if spec.control else zenoh.CongestionControl.DROP
            prio = zenoh.Priority.REAL_TIME if spec.control else zenoh.Priority.DATA
            pub = self.session.declare_publisher(self.key(name, sender), congestion_control=cc, priority=prio)
            self._publishers[(name, sender)] = pub
        pub.put(encode(message))

    def _sender_of(self, name: str, message: Message) -> str:
        """The key's last chunk for ``message``: its sender, which must be this link's user if it has one."""
        sender = str(getattr(message, "sender"))
        user = self.config.user
        if user is not None and sender != user:
            raise TransportError(f"{name}: sender {sender!r} is not this link's user {user!r}: "
                                 "a console with an account speaks only as that account")
        return sender

    def subscribe(self, name: str, callback: Callable[..., None], *, stamped: bool = False) -> zenoh.Subscriber:
        """Deliver every valid message on ``name`` to ``callback`` — ``callback(message)``, or with
        ``stamped`` ``callback(message, arrival_t)`` on the link's clock.

        Zenoh's thread only refuses an oversized payload by its length (the key's ``max_bytes``),
        stamps the arrival and queues the bytes (:data:`INTAKE_DEPTH` per key, oldest dropped and
        counted in ``dropped[name]``); the key's own thread decodes and calls back — or zenoh's
        thread itself, for a payload under :data:`INLINE_MAX_BYTES` with nothing queued — so the
        callback must still be short (pass a :class:`Latest` or :class:`Inbox`). Invalid payloads are counted
        in ``rejected[name]``; a raising callback in ``callback_errors[name]``.

        On a console→chair key every sender's messages arrive (``…/*``) and ``message.sender`` is
        the key's last chunk: a body naming anyone else is refused and counted in ``forged[name]``,
        so under access control it is the authenticated user."""
        other = CONSOLE_TO_CHAIR if self._publishes == CHAIR_TO_CONSOLE else CHAIR_TO_CONSOLE
        spec = self._spec(name, kind="put", direction=other)
        limit = spec.max_bytes
        chair_id = self.config.chair_id

        def handle(arrival_t: float, sender: str, payload: bytes) -> None:
            try:
                message = decode(name, payload)
            except ProtocolError as exc:
                self._reject(name, str(exc))
                return
            if spec.per_sender and self._forged(name, self.key(name, sender), message, sender):
                return
            self._count(self.received, name)
            try:
                callback(message, arrival_t) if stamped else callback(message)
            except Exception:  # noqa: BLE001 — an application bug must not kill the intake
                self._count(self.callback_errors, name)

        intake = _Intake(name, handle, inline_max_bytes=INLINE_MAX_BYTES)
        self._intakes.append(intake)
        clock = self.clock

        def on_sample(sample: zenoh.Sample) -> None:
            arrival_t = clock()
            payload = sample.payload
            if len(payload) > limit:  # by length alone: a near-limit flood is never copied or parsed
                self._reject(name, f"{name}: payload of {len(payload)} B exceeds {limit} B")
                return
            sender = ""
            if spec.per_sender:
                try:
                    sender = identity_of(name, chair_id, str(sample.key_expr))
                except ProtocolError as exc:  # a wildcard put, or a sender no key may carry
                    self._reject(name, str(exc))
                    return
            intake.push(arrival_t, payload.to_bytes(), sender)

        sub = self.session.declare_subscriber(self.key(name), on_sample)
        self._handles.append(sub)
        return sub

    @property
    def dropped(self) -> dict[str, int]:
        """Payloads dropped unread per key because its intake was full (a flood)."""
        return {i.name: i.dropped for i in self._intakes if i.dropped}


class ChairLink(_Link):
    """The chair's end: publishes state, receives commands, serves requests, stays alive.

    With no endpoints configured at all it listens on tcp/127.0.0.1:7447 only.
    """

    _publishes = CHAIR_TO_CONSOLE
    default_listen = LOOPBACK_LISTEN

    def _on_open(self) -> None:
        self._handles.append(self.session.liveliness().declare_token(self.key("alive")))

    def __enter__(self) -> ChairLink:
        self.open()
        return self

    def serve(self, name: str, handler: Callable[[Message], Message]) -> zenoh.Queryable:
        """Answer queries on ``name`` with ``handler(request) -> reply`` (runs on a zenoh thread:
        keep it short). An invalid request gets an error reply with the reason, and is counted.

        Queries from every sender arrive (``…/*``); ``request.sender`` is the key's last chunk (a
        body naming anyone else is refused, counted in ``forged[name]``)."""
        spec = self._spec(name, kind="queryable", direction=CONSOLE_TO_CHAIR)
        chair_id = self.config.chair_id

        def on_query(query: zenoh.Query) -> None:
            key_expr = str(query.key_expr)
            try:
                sender = identity_of(name, chair_id, key_expr)
                if query.payload is not None:
                    check_size(len(query.payload), spec.max_bytes, where=f"{name}: ")
                payload = query.payload.to_bytes() if query.payload is not None else b""
                request = decode(name, payload)
            except ProtocolError as exc:
                self._reject(name, str(exc))
                query.reply_err(str(exc).encode())
                return
            forged = self._forged(name, key_expr, request, sender)
            if forged:
                query.reply_err(forged.encode())
                return
            self._count(self.received, name)
            try:
                reply = handler(request)
                if not isinstance(reply, spec.reply):
                    raise TypeError(f"handler returned {type(reply).__name__}, not {spec.reply.__name__}")
                query.reply(query.key_expr, encode(reply))
            except Exception as exc:  # noqa: BLE001 — answer rather than leave the caller waiting
                self._count(self.callback_errors, name)
                query.reply_err(f"{name}: handler failed: {' '.join(str(exc).split())[:160]}".encode())

        queryable = self.session.declare_queryable(self.key(name), on_query)
        self._handles.append(queryable)
        return queryable


class ConsoleLink(_Link):
    """A console's end: subscribes to one chair's streams, sends commands, queries services, and
    tracks which chairs are alive (liveliness)."""

    _publishes = CONSOLE_TO_CHAIR

    def __init__(self, config: TransportConfig) -> None:
        super().__init__(config)
        self._alive: set[str] = set()
        self._alive_changed = threading.Condition()

    def __enter__(self) -> ConsoleLink:
        self.open()
        return self

    def _on_open(self) -> None:
        pattern = KEYS["alive"].template.format(chair_id="*")
        prefix, suffix = pattern.split("*")

        def on_token(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            if not (k.startswith(prefix) and k.endswith(suffix)):
                return
            chair = k[len(prefix): len(k) - len(suffix)]
            with self._alive_changed:
                if sample.kind == zenoh.SampleKind.DELETE:
                    self._alive.discard(chair)
                else:
                    self._alive.add(chair)
                self._alive_changed.notify_all()

        sub = self.session.liveliness().declare_subscriber(pattern, on_token, history=True)
        self._handles.append(sub)

    def chairs(self) -> list[str]:
        """The ids of the chairs whose liveliness token is alive now."""
        with self._alive_changed:
            return sorted(self._alive)

    def wait_for_chair(self, chair_id: str | None = None, *, timeout_s: float, alive: bool = True) -> bool:
        """Wait until ``chair_id`` (default: this link's chair) is alive (or gone, ``alive=False``)."""
        chair = chair_id or self.config.chair_id
        with self._alive_changed:
            return self._alive_changed.wait_for(lambda: (chair in self._alive) == alive, timeout=timeout_s)

    def query(self, name: str, request: Message, *, timeout_s: float) -> Message:
        """Ask the chair's ``name`` service; the first valid reply, or ``QueryTimeout``.

        Always with a timeout (SPEC §6: a stalled peer must not hang a console)."""
        spec = self._spec(name, kind="queryable", direction=CONSOLE_TO_CHAIR)
        if not isinstance(request, spec.model):
            raise TransportError(f"{name} takes {spec.model.__name__}, got {type(request).__name__}")
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise TransportError(f"query timeout must be > 0 s, got {timeout_s}")
        replies = self.session.get(self.key(name, self._sender_of(name, request)), payload=encode(request), timeout=timeout_s,
                                   congestion_control=zenoh.CongestionControl.BLOCK)
        errors = []
        for reply in replies:  # ends when the query completes or times out
            if reply.ok is not None:
                try:
                    return decode_reply(name, reply.ok.payload.to_bytes())
                except ProtocolError as exc:
                    self._reject(f"{name} reply", str(exc))
                    errors.append(str(exc))
            else:
                errors.append(reply.err.payload.to_string())
        if errors:
            raise TransportError(f"{name}: {errors[0]}")
        raise QueryTimeout(f"{name}: no reply from chair {self.config.chair_id} within {timeout_s:g} s")

    def query_retry(self, name: str, request: Message, *, timeout_s: float, attempt_s: float = 1.0) -> Message:
        """``query``, asked again after each ``attempt_s`` without a reply until ``timeout_s`` has
        passed: a queryable declared a moment ago may not have reached this link yet."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self.query(name, request, timeout_s=attempt_s)
            except QueryTimeout:
                if time.monotonic() > deadline:
                    raise
