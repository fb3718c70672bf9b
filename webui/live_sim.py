"""`tandem demo` in one process: the simulated chair runtime and the console, over Zenoh.

The two talk through a real Zenoh link on loopback (a TCP port of their own), exactly as a chair
and a remote console do; only the process is shared. The simulated user drives the track, the
simulated assistant helps until someone takes over from the page — or a gamepad
(:class:`~chair_runtime.devices.DeviceRig`) is the user or the assistant, on a link of its own as a
separate device driver would be.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace

from tandem.chair_runtime.devices import DeviceRig
from tandem.chair_runtime.periodic import prioritise_chair_process
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
from tandem.chair_runtime.transport import ConsoleLink, TransportConfig, free_tcp_port
from tandem.common.errors import InputError


def serve_until(duration_s: float | None) -> None:
    """Block until Ctrl-C, or for ``duration_s`` seconds."""
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while deadline is None or time.monotonic() < deadline:
        time.sleep(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))


@dataclass(frozen=True)
class DemoChair:
    """The running demo chair, for the console (or a test) to connect to."""

    runtime: ChairRuntime
    chair_id: str
    zenoh_port: int

    def transport(self) -> TransportConfig:
        return TransportConfig.loopback(self.chair_id, connect_port=self.zenoh_port)


@contextmanager
def demo_chair(config: RuntimeConfig, *, chair_id: str = "arta", rig: DeviceRig | None = None,
               connect_timeout_s: float = 30.0) -> Iterator[DemoChair]:
    """The demo's chair runtime on a loopback port, with ``rig``'s devices driving it (headless).

    A rig with a user device makes the chair take HIP1 from ``cmd/user_input`` (with its 80 ms
    watchdog) instead of from the simulated user. The rig is closed on the way out."""
    with ExitStack() as stack:
        if rig is not None:
            stack.callback(rig.close)
            if rig.drives_user:  # HIP1 from the rig's user device, and from nobody else
                config = replace(config, user_input="network", user_sender=rig.senders["user"])
        port = free_tcp_port()
        chair = stack.enter_context(ChairRuntime(config, TransportConfig.loopback(chair_id, listen_port=port)))
        demo = DemoChair(chair, chair_id, port)
        if rig is not None:
            link = stack.enter_context(ConsoleLink(demo.transport()))
            if not link.wait_for_chair(timeout_s=connect_timeout_s):
                raise InputError(f"demo: chair {chair_id!r} not reachable on tcp/127.0.0.1:{port}")
            stack.callback(rig.close)  # publishers stop before their link closes
            rig.start(link)
        yield demo


def run_demo(config: RuntimeConfig, *, chair_id: str = "arta", host: str = "127.0.0.1", port: int = 8080,
             duration_s: float | None = None, rig: DeviceRig | None = None) -> int:
    """Chair runtime + console on loopback; prints the URL once the page is being served."""
    from tandem.webui.console_app import ConsoleApp

    prioritise_chair_process()
    with demo_chair(config, chair_id=chair_id, rig=rig) as demo, \
            ConsoleApp(demo.transport(), host=host, port=port, sender="browser") as console:
        print(f"chair {chair_id} on tcp/127.0.0.1:{demo.zenoh_port}; console at {console.url}  (Ctrl-C to stop)",
              flush=True)
        print(TransportConfig.loopback(chair_id, listen_port=demo.zenoh_port).exposure(), flush=True)
        for line in rig.describe() if rig is not None else ():
            print(f"  {line}", flush=True)
        try:
            serve_until(duration_s)
        except KeyboardInterrupt:
            pass
    return 0
