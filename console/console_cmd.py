"""`tandem console`: the browser console for a running chair, over Zenoh."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tandem.chair_runtime.devices import HipPublisher
    from tandem.chair_runtime.transport import TransportConfig
    from tandem.webui.console_app import ConsoleApp

HELP = "serve the assistant console for a chair (http://127.0.0.1:8080)"
DESCRIPTION = """\
Connect to a chair runtime over Zenoh and serve its console as a web page: map, AMCL pose and
particles, laser returns, trajectory, camera, status and watchdogs, mode and feedback, take-over,
E-stop, recording, training, and a joystick pad that drives the assistant's HIP2 (50 Hz while
held; releasing it lets go of the device, and the chair releases HIP2 after 150 ms).

The page's Chair dropdown lists every chair whose liveliness token is reachable at --connect and
switches to another one (releasing the current chair first). Without --chair-id (and without a
--config naming one) the console starts on the only chair reachable, or on the first of several.
"""
EPILOG = """\
examples:
  tandem console --connect tcp/127.0.0.1:7447
  tandem console --connect tcp/clinic-router:7447 --list-chairs
  tandem console --connect tcp/clinic-router:7447 --chair-id ward-b
  tandem console --connect tls/chair.lab:7447 --config ot1.yaml --port 8090
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("console", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", action="append", metavar="ENDPOINT", required=True,
                   help="the chair's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--chair-id", default=None,
                   help="which chair to start on (default: the config's, else the only or first one reachable)")
    p.add_argument("--config", metavar="FILE", help="transport YAML with this console's user/password and TLS")
    p.add_argument("--sender", default=None,
                   help="this assistant's id at the chair (default: the --config's user, else console)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="web port (default 8080)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--devices", metavar="FILE",
                   help="device file binding gamepads (evdev) to user/assistant by identity (docs/deployment.md)")
    p.add_argument("--device-rate", type=float, default=100.0, metavar="HZ", help="device publish rate (≤ 1000 Hz)")
    p.add_argument("--list-chairs", action="store_true", help="print the chairs reachable at --connect and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tandem.chair_runtime.transport import TransportConfig
    from tandem.webui.console_app import ConsoleApp
    from tandem.chair_runtime.periodic import SWITCH_INTERVAL_S
    from tandem.webui.live_sim import serve_until

    named = args.chair_id is not None or args.config is not None
    cfg = TransportConfig.from_file(args.config) if args.config else TransportConfig(chair_id=args.chair_id or "arta")
    cfg = replace(cfg, chair_id=args.chair_id or cfg.chair_id, connect=tuple(args.connect), listen=())
    if args.list_chairs:
        return list_chairs(cfg)
    if not named:
        chair_id, note = pick_chair(cfg)
        print(note, flush=True)
        if chair_id is None:
            return 1
        cfg = replace(cfg, chair_id=chair_id)
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # the pad's input thread sends a move within a hand-over
    with ConsoleApp(cfg, host=args.host, port=args.port, sender=args.sender) as app:
        devices = DeviceRig(app, args) if args.devices else None
        print(f"console for chair {cfg.chair_id} at {app.url}  (Ctrl-C to stop)", flush=True)
        try:
            serve_until(args.duration)
        except KeyboardInterrupt:
            pass
        finally:
            if devices is not None:
                devices.close()
    return 0


def pick_chair(cfg: TransportConfig, *, timeout_s: float = 2.0) -> tuple[str | None, str]:
    """The chair to start on when none was named: the only one reachable, else the first (sorted)
    of several, saying so; None with the reason when no chair is reachable."""
    from tandem.chair_runtime.fleet import discover_chairs
    from tandem.chair_runtime.transport import ConsoleLink

    with ConsoleLink(cfg) as link:
        chairs = discover_chairs(link.session, timeout_s=timeout_s)
    where = ", ".join(cfg.connect) or "the configured endpoints"
    if not chairs:
        return None, f"no chair reachable at {where}: start one, or name it with --chair-id"
    if len(chairs) == 1:
        return chairs[0], f"one chair reachable: {chairs[0]}"
    return chairs[0], (f"{len(chairs)} chairs reachable ({', '.join(chairs)}): starting on {chairs[0]}; "
                       "pick another in the page's Chair dropdown or with --chair-id")


def list_chairs(cfg) -> int:
    from tandem.chair_runtime.fleet import discover_chairs
    from tandem.chair_runtime.transport import ConsoleLink

    with ConsoleLink(cfg) as link:
        chairs = discover_chairs(link.session, timeout_s=2.0)
    print("\n".join(chairs) if chairs else "no chair reachable", flush=True)
    return 0 if chairs else 1


class DeviceRig:
    """The device file's evdev devices, published as their roles to the chair on show; the
    assistant also takes over. A chair switch stops them before the old chair is released and
    starts them again on the new one (sequence numbers carry on: a chair drops older ones)."""

    def __init__(self, app: ConsoleApp, args: argparse.Namespace) -> None:
        from tandem.chair_runtime.devices import load_device_file, open_evdev_devices

        self.app, self.rate_hz = app, args.device_rate
        self.devices = open_evdev_devices(load_device_file(args.devices))
        self.publishers: dict[str, HipPublisher] = {}
        self.start(app.chair_id)
        app.on_leave_chair(self.stop)
        app.on_join_chair(self.start)

    def start(self, chair_id: str) -> None:
        from tandem.chair_runtime.devices import HipPublisher

        for role, device in self.devices.items():
            # with an account every key ends in its user name: the user device speaks as it too
            own = self.app.transport.user is not None
            sender = self.app.sender if role == "assistant" or own else f"{self.app.sender}-user"
            if role == "assistant":  # the gamepad speaks as this console: its take-over covers it
                print(self.app.take_over(), flush=True)
            pub = HipPublisher(self.app.link, device, role, sender=sender, rate_hz=self.rate_hz)
            old = self.publishers.get(role)
            pub._seq = old._seq if old is not None else 0  # HipPublisher has no public seq setter
            self.publishers[role] = pub.start()
            print(f"{role}: {device.identifier} → {chair_id} as {sender}", flush=True)

    def stop(self, chair_id: str = "") -> None:
        for pub in self.publishers.values():
            pub.close()

    def close(self) -> None:
        self.stop()
        for device in self.devices.values():
            getattr(device, "close", lambda: None)()
