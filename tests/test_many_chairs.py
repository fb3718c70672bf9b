"""Two simulated chairs and two consoles meeting through one Zenoh router on loopback.

Everything is in client mode and connects only to the router (no peer links, no scouting), so
every message crosses it, as across a clinic's networks. Each console discovers both chairs,
takes over its own and drives its HIP2; the other chair never sees that console's input.
"""

from __future__ import annotations

import os
import time
from contextlib import ExitStack

import numpy as np
import pytest

from tandem.chair_runtime import protocol as p
from tandem.chair_runtime.fleet import RouterConfig, discover_chairs, open_router
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
from tandem.chair_runtime.session import SessionConfig
from tandem.chair_runtime.transport import ConsoleLink, Latest, TransportConfig, free_tcp_port
from tandem.common.errors import InputError
from tests.helpers import until as _until, ask as _ask

TAG = os.getpid()
CHAIRS = (f"ward-a-{TAG}", f"ward-b-{TAG}")
PUSH = {CHAIRS[0]: 0.8, CHAIRS[1]: -0.8}  # console A pushes its HIP forward, console B backward


def test_router_config_needs_an_endpoint():
    with pytest.raises(InputError, match="listen needs at least one endpoint"):
        RouterConfig(listen=())
    with pytest.raises(InputError, match="is not an endpoint"):
        RouterConfig(listen=("127.0.0.1:7447",))


def test_two_chairs_two_consoles_through_a_router_each_console_drives_its_own_chair(tmp_path):
    router_ep = f"tcp/127.0.0.1:{free_tcp_port()}"

    def client(chair_id: str) -> TransportConfig:
        return TransportConfig(chair_id=chair_id, mode="client", connect=(router_ep,))

    config = RuntimeConfig(session=SessionConfig(laps=1000, assist="human"), camera=False, localise=False,
                           recordings_dir=tmp_path)
    with ExitStack() as stack:
        router = stack.enter_context(open_router(RouterConfig(listen=(router_ep,))))
        chairs = {c: stack.enter_context(ChairRuntime(config, client(c))) for c in CHAIRS}
        consoles = {c: stack.enter_context(ConsoleLink(client(c))) for c in CHAIRS}
        states: dict[str, Latest[p.ChairState]] = {c: Latest() for c in CHAIRS}
        for c, console in consoles.items():
            console.subscribe("state", states[c])

        # discovery: every console sees both chairs, by watching tokens and by asking for them
        for console in consoles.values():
            assert _until(lambda: set(CHAIRS) <= set(console.chairs()))
            assert set(CHAIRS) <= set(discover_chairs(console.session, timeout_s=2.0))
        assert set(CHAIRS) <= set(discover_chairs(router, timeout_s=2.0))

        for c, console in consoles.items():
            reply = _ask(console, "takeover", p.TakeOverRequest(sender=f"console-{c}"))
            assert reply.ok and reply.chair_id == c
        seq = {c: 0 for c in CHAIRS}

        def send() -> None:
            for c, console in consoles.items():
                seq[c] += 1
                console.publish("assistant_input", p.AssistantInput(
                    t=time.monotonic(), sender=f"console-{c}", session=1, seq=seq[c], hip=[PUSH[c], 0.0],
                    hip_vel=[0.0, 0.0]))

        def each_drives_its_own() -> bool:
            got = {c: states[c].get() for c in CHAIRS}
            return all(s is not None and not s.health.assistant_released and s.health.controller == f"console-{c}"
                       and np.sign(s.hip2[0]) == np.sign(PUSH[c]) and abs(s.hip2[0]) > 0.4 for c, s in got.items())

        assert _until(each_drives_its_own, timeout_s=8.0, send=send), {c: states[c].get() for c in CHAIRS}
        for c, rt in chairs.items():
            assert rt.safety.controller == f"console-{c}"
            other = next(o for o in CHAIRS if o != c)
            # the other console's sender never reached this chair: not even as a refused input
            assert not any(f"console-{other}" in k for k in rt.safety.counters)
            assert rt.link.received["assistant_input"] <= seq[c]

        # a chair that goes away disappears from the other consoles' lists (the live view a console
        # shows; a one-shot discover_chairs through the router may lag: see its docstring)
        chairs[CHAIRS[1]].close()
        assert consoles[CHAIRS[0]].wait_for_chair(CHAIRS[1], timeout_s=5.0, alive=False)
        assert CHAIRS[1] not in consoles[CHAIRS[0]].chairs() and CHAIRS[0] in consoles[CHAIRS[0]].chairs()
        assert CHAIRS[0] in discover_chairs(consoles[CHAIRS[0]].session, timeout_s=2.0)
