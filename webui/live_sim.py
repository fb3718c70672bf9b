"""`tandem demo` in one process: the simulated chair runtime and the console, over Zenoh.

The two talk through a real Zenoh link on loopback (a TCP port of their own), exactly as a chair
and a remote console do; only the process is shared. The simulated user drives the track, the
simulated assistant helps until someone takes over from the page.
"""

from __future__ import annotations

import sys
import time

from chair_runtime.runtime import ChairRuntime, RuntimeConfig
from chair_runtime.transport import TransportConfig, free_tcp_port
from webui.console_app import ConsoleApp

SWITCH_INTERVAL_S = 2e-4
"""The GIL hand-over interval for a process hosting the 1 kHz loop (Python's default is 5 ms,
which would let any other thread hold the haptic loop for five periods)."""


def serve_until(duration_s: float | None) -> None:
    """Block until Ctrl-C, or for ``duration_s`` seconds."""
    deadline = None if duration_s is None else time.monotonic() + duration_s
    while deadline is None or time.monotonic() < deadline:
        time.sleep(0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic())))


def run_demo(config: RuntimeConfig, *, chair_id: str = "arta", host: str = "127.0.0.1", port: int = 8080,
             duration_s: float | None = None) -> int:
    """Chair runtime + console on loopback; prints the URL once the page is being served."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    zenoh_port = free_tcp_port()
    chair = ChairRuntime(config, TransportConfig.loopback(chair_id, listen_port=zenoh_port))
    console = ConsoleApp(TransportConfig.loopback(chair_id, connect_port=zenoh_port), host=host, port=port,
                         sender="browser")
    with chair, console:
        print(f"chair {chair_id} on tcp/127.0.0.1:{zenoh_port}; console at {console.url}  (Ctrl-C to stop)",
              flush=True)
        try:
            serve_until(duration_s)
        except KeyboardInterrupt:
            pass
    return 0
