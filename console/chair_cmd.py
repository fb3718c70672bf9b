"""`tandem chair`: the chair runtime — real-time loops, safety and services over Zenoh."""

from __future__ import annotations

import argparse

HELP = "run the chair runtime (--sim: the simulated ARTA lab) and serve it over Zenoh"
DESCRIPTION = """\
Run the chair: haptic negotiation at 1 kHz in its own deadline-timed process (SCHED_FIFO where allowed), people/policy at
20 Hz, lasers + combiner + AMCL at 10 Hz, the front camera at 15 fps, and the safety rules
(assistant input stale > 200 ms releases HIP2; user input stale > 100 ms stops the chair;
E-stop; one assistant at a time). It publishes state, scan, particles, camera and laps under
tandem/<chair_id>/… and serves map, status, mode, take-over, initial pose, recording and
training. Without --config it listens on loopback only; with one (see docs/protocol.md) it
checks user/password and enforces the role ACL.
"""
EPILOG = """\
examples:
  tandem chair --sim                                  loopback tcp/127.0.0.1:7447, chair id arta
  tandem chair --sim --listen tcp/0.0.0.0:7447 --config chair.yaml
  tandem console --connect tcp/127.0.0.1:7447         in another terminal
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    from console.sim_cmd import add_session_arguments

    p = subparsers.add_parser("chair", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", action="store_true", help="the simulated ARTA lab is the chair (required in this build)")
    p.add_argument("--chair-id", default=None, help="chair id in the key expressions (default arta, or the config's)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)")
    p.add_argument("--config", metavar="FILE", help="transport YAML: users, roles, TLS (see docs/protocol.md)")
    p.add_argument("--user-input", choices=("sim", "network"), default="sim",
                   help="HIP1 from the simulated user, or from cmd/user_input (100 ms watchdog)")
    p.add_argument("--recordings", default="recordings", metavar="DIR", help="where recordings go (default recordings/)")
    p.add_argument("--no-camera", action="store_true", help="do not render the front camera")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    ros = p.add_argument_group("ROS 2 chair (zenoh-bridge-ros2dds; see docs/deployment.md)")
    ros.add_argument("--ros2", action="store_true",
                     help="talk to a ROS 2 chair through the bridge: in this build a bridge check (scans, odom, "
                          "IMU received; cmd_vel held at zero) until the runtime takes a chair backend")
    ros.add_argument("--namespace", default=None, metavar="NS", help="the bridge's ROS namespace (key prefix), e.g. /chair1")
    ros.add_argument("--ros2-config", metavar="FILE", help="topics, frames, laser mounts, v_max/w_max (YAML)")
    ros.add_argument("--bridge", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                     help="the bridge's Zenoh endpoint (default tcp/127.0.0.1:7447)")
    add_session_arguments(p)
    p.set_defaults(laps=1_000_000, func=run)


def runtime_config(args: argparse.Namespace, *, camera: bool = True):
    """The RuntimeConfig from the session options (shared with `tandem demo`)."""
    from pathlib import Path

    from chair_runtime.runtime import RuntimeConfig
    from console.sim_cmd import session_config
    from map_tools.errors import InputError

    if args.assist == "learned":
        raise InputError("--assist learned: start with none or human, then train from the console")
    args.model = None
    return RuntimeConfig(session=session_config(args), camera=camera,
                         user_input=getattr(args, "user_input", "sim"),
                         recordings_dir=Path(getattr(args, "recordings", "recordings")))


def transport_config(args: argparse.Namespace):
    from dataclasses import replace

    from chair_runtime.transport import TransportConfig

    cfg = TransportConfig.from_file(args.config) if args.config else TransportConfig(chair_id=args.chair_id or "arta")
    if args.chair_id:
        cfg = replace(cfg, chair_id=args.chair_id)
    if args.listen:
        cfg = replace(cfg, listen=tuple(args.listen))
    return cfg


def run(args: argparse.Namespace) -> int:
    import sys

    from chair_runtime.runtime import ChairRuntime
    from map_tools.errors import InputError
    from webui.live_sim import SWITCH_INTERVAL_S, serve_until

    if args.ros2:
        return run_ros2_check(args)
    if not args.sim:
        raise InputError("pass --sim (the simulated lab) or --ros2 (a ROS 2 chair through zenoh-bridge-ros2dds)")
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    transport = transport_config(args)
    with ChairRuntime(runtime_config(args, camera=not args.no_camera), transport) as chair:
        where = ", ".join(transport.listen) or "tcp/127.0.0.1:7447"
        print(f"chair {chair.chair_id} running on {where} (Ctrl-C to stop)", flush=True)
        try:
            serve_until(args.duration)
        except KeyboardInterrupt:
            pass
    return 0


def run_ros2_check(args: argparse.Namespace) -> int:
    """Connect to the bridge, report what the chair publishes once a second, hold cmd_vel at zero."""
    import json
    import time

    import zenoh

    from chair_runtime.ros2 import Ros2ChairIO, Ros2Topics

    topics = (Ros2Topics.from_file(args.ros2_config, namespace=args.namespace) if args.ros2_config
              else Ros2Topics(namespace=args.namespace or ""))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.bridge]))
    deadline = None if args.duration is None else time.monotonic() + args.duration
    with zenoh.open(conf) as session, Ros2ChairIO(session, topics) as io:
        print(f"ROS 2 chair via {args.bridge}, keys {', '.join(topics.key(t) for t in topics.scans)}, "
              f"{topics.key(topics.odom)} → {topics.key(topics.cmd_vel)} (Ctrl-C to stop)", flush=True)
        try:
            while deadline is None or time.monotonic() < deadline:
                io.stop()
                merged = io.combined_scan()
                beams = 0 if merged is None else int(merged.valid_mask().sum())
                print(f"{io.summary()} · merged scan {beams} returns", flush=True)
                time.sleep(1.0 if deadline is None else max(0.0, min(1.0, deadline - time.monotonic())))
        except KeyboardInterrupt:
            pass
    return 0
