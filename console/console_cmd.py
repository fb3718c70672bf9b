"""`tandem console`: the browser console for a running chair, over Zenoh."""

from __future__ import annotations

import argparse

HELP = "serve the assistant console for a chair (http://127.0.0.1:8080)"
DESCRIPTION = """\
Connect to a chair runtime over Zenoh and serve its console as a web page: map, AMCL pose and
particles, laser returns, trajectory, camera, status and watchdogs, mode and feedback, take-over,
E-stop, recording, training, and a joystick pad that drives the assistant's HIP2 (50 Hz while
held; releasing it lets go of the device, and the chair releases HIP2 after 200 ms).
"""
EPILOG = """\
examples:
  tandem console --connect tcp/127.0.0.1:7447
  tandem console --connect tls/chair.lab:7447 --config ot1.yaml --port 8090
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("console", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", action="append", metavar="ENDPOINT", required=True,
                   help="the chair's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--chair-id", default=None, help="which chair (default arta, or the config's)")
    p.add_argument("--config", metavar="FILE", help="transport YAML with this console's user/password and TLS")
    p.add_argument("--sender", default="console", help="this assistant's id at the chair (default console)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="web port (default 8080)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--devices", metavar="FILE",
                   help="device file binding gamepads (evdev) to user/assistant by identity (docs/deployment.md)")
    p.add_argument("--device-rate", type=float, default=100.0, metavar="HZ", help="device publish rate (≤ 1000 Hz)")
    p.add_argument("--list-chairs", action="store_true", help="print the chairs reachable at --connect and exit")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from chair_runtime.transport import TransportConfig
    from webui.console_app import ConsoleApp
    from webui.live_sim import serve_until

    cfg = TransportConfig.from_file(args.config) if args.config else TransportConfig(chair_id=args.chair_id or "arta")
    cfg = replace(cfg, chair_id=args.chair_id or cfg.chair_id, connect=tuple(args.connect), listen=())
    if args.list_chairs:
        return list_chairs(cfg)
    with ConsoleApp(cfg, host=args.host, port=args.port, sender=args.sender) as app:
        publishers = start_devices(app, args) if args.devices else []
        print(f"console for chair {cfg.chair_id} at {app.url}  (Ctrl-C to stop)", flush=True)
        try:
            serve_until(args.duration)
        except KeyboardInterrupt:
            pass
        finally:
            for pub in publishers:
                pub.close()
                getattr(pub.device, "close", lambda: None)()
    return 0


def list_chairs(cfg) -> int:
    from chair_runtime.fleet import discover_chairs
    from chair_runtime.transport import ConsoleLink

    with ConsoleLink(cfg) as link:
        chairs = discover_chairs(link.session, timeout_s=2.0)
    print("\n".join(chairs) if chairs else "no chair reachable", flush=True)
    return 0 if chairs else 1


def start_devices(app, args: argparse.Namespace) -> list:
    """Publish the device file's evdev devices as their roles; the assistant also takes over."""
    from chair_runtime.devices import HipPublisher, load_device_file, open_evdev_devices

    specs = load_device_file(args.devices)
    publishers = []
    for role, device in open_evdev_devices(specs).items():
        sender = app.sender if role == "assistant" else f"{app.sender}-user"
        if role == "assistant":  # the gamepad speaks as this console: its take-over covers it
            print(app.take_over(), flush=True)
        publishers.append(HipPublisher(app.link, device, role, sender=sender, rate_hz=args.device_rate).start())
        print(f"{role}: {device.identifier} → {app.transport.chair_id} as {sender}", flush=True)
    return publishers
