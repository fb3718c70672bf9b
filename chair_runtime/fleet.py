"""Many chairs and consoles: discovering chairs, and the Zenoh router they meet through.

Every chair holds a liveliness token ``tandem/<chair_id>/alive`` (``ChairLink``); a console finds
the chairs it can reach by querying those tokens (:func:`discover_chairs`) or by watching them
(``ConsoleLink.chairs()``). Chairs and consoles in client mode connect to a router
(:class:`RouterConfig`, ``mode: router``), which routes between them across networks; routers
connect to each other for several sites.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import zenoh

from tandem.chair_runtime.protocol import KEYS
from tandem.chair_runtime.transport import TlsConfig
from tandem.common.errors import InputError

_ALIVE = KEYS["alive"].template


def discover_chairs(session: zenoh.Session, *, timeout_s: float = 1.0, settle_s: float = 0.05) -> list[str]:
    """Ids of the chairs whose liveliness token ``session`` can see now (sorted, deduplicated).

    Both a liveliness query and a history subscriber are used: through a router, zenoh 1.10's
    query alone came back empty 2 times in 40 while the token was alive (the subscriber's history
    never missed). Returns once the query is done and no token arrived for ``settle_s``, or when
    none arrived within ``timeout_s``. A snapshot: through a router it has also, in about one
    run in three after other tests in the same process, kept listing a chair whose token a live
    liveliness subscriber had already seen deleted. What a console shows comes from that live
    subscriber (``ConsoleLink.chairs``); this is for listings and start-up choices."""
    if not (timeout_s > 0 and settle_s >= 0):
        raise InputError(f"discover_chairs: need timeout_s > 0 and settle_s >= 0, got {timeout_s}, {settle_s}")
    prefix, suffix = _ALIVE.split("{chair_id}")
    pattern = _ALIVE.format(chair_id="*")
    found: set[str] = set()
    arrived = threading.Condition()

    def add(k: str, alive: bool = True) -> None:
        if k.startswith(prefix) and k.endswith(suffix):
            chair = k[len(prefix): len(k) - len(suffix)]
            with arrived:
                found.add(chair) if alive else found.discard(chair)
                arrived.notify_all()

    def on_token(sample: zenoh.Sample) -> None:
        add(str(sample.key_expr), sample.kind != zenoh.SampleKind.DELETE)

    sub = session.liveliness().declare_subscriber(pattern, on_token, history=True)
    try:
        deadline = time.monotonic() + timeout_s
        for reply in session.liveliness().get(pattern, timeout=timeout_s):
            if reply.ok is not None:
                add(str(reply.ok.key_expr))
        with arrived:
            arrived.wait_for(lambda: bool(found), timeout=max(0.0, deadline - time.monotonic()))
            while time.monotonic() < deadline and arrived.wait(timeout=settle_s):  # the rest of a burst
                pass
            return sorted(found)
    finally:
        sub.undeclare()


@dataclass(frozen=True)
class RouterConfig:
    """A Zenoh router: where it listens, other routers it connects to, TLS, and (optionally) its
    own ``access_control`` section and a user/password dictionary file for the clients' logins.

    A clinic's router config as a file is shown in docs/deployment.md; this builds the same
    ``zenoh.Config`` in code (tests, one-box installs)."""

    listen: tuple[str, ...]
    connect: tuple[str, ...] = ()
    tls: TlsConfig | None = None
    access_control: Mapping[str, Any] | None = None
    credentials_file: str | None = None
    multicast_scouting: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)  # any other zenoh key path → JSON value

    def __post_init__(self) -> None:
        if not self.listen:
            raise InputError("router: listen needs at least one endpoint")
        for ep in (*self.listen, *self.connect):
            if "/" not in ep:
                raise InputError(f"router: {ep!r} is not an endpoint like tcp/0.0.0.0:7447 or tls/host:7447")

    def zenoh_config(self) -> zenoh.Config:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"router"')
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.tls is not None:
            conf.insert_json5("transport/link/tls", json.dumps(self.tls.as_zenoh()))
        if self.credentials_file is not None:
            conf.insert_json5("transport/auth/usrpwd", json.dumps({"dictionary_file": self.credentials_file}))
        if self.access_control is not None:
            conf.insert_json5("access_control", json.dumps(dict(self.access_control)))
        for path, value in self.extra.items():
            conf.insert_json5(path, json.dumps(value))
        return conf


@contextmanager
def open_router(config: RouterConfig) -> Iterator[zenoh.Session]:
    """Run a router in this process for the ``with`` block (zenohd does the same as a service)."""
    session = zenoh.open(config.zenoh_config())
    try:
        yield session
    finally:
        session.close()
