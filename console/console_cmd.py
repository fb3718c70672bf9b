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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from chair_runtime.transport import TransportConfig
    from webui.console_app import ConsoleApp
    from webui.live_sim import serve_until

    cfg = TransportConfig.from_file(args.config) if args.config else TransportConfig(chair_id=args.chair_id or "arta")
    cfg = replace(cfg, chair_id=args.chair_id or cfg.chair_id, connect=tuple(args.connect), listen=())
    with ConsoleApp(cfg, host=args.host, port=args.port, sender=args.sender) as app:
        print(f"console for chair {cfg.chair_id} at {app.url}  (Ctrl-C to stop)", flush=True)
        try:
            serve_until(args.duration)
        except KeyboardInterrupt:
            pass
    return 0
