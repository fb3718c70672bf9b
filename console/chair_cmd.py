"""`tandem chair`: the chair runtime — real-time loops, safety and services over Zenoh."""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

from tandem.common.errors import InputError
from tandem.console.sim_cmd import add_session_arguments, session_config

HELP = "run the chair runtime (--sim: the simulated ARTA lab; --ros2: a ROS 2 chair) and serve it over Zenoh"
DESCRIPTION = """\
Run the chair: haptic negotiation at 1 kHz in its own deadline-timed process (SCHED_FIFO where allowed), people/policy at
20 Hz, lasers + combiner + AMCL at 10 Hz, the front camera at 15 fps, and the safety rules
(assistant input stale > 150 ms releases HIP2; user input stale > 80 ms stops the chair;
E-stop; one assistant at a time). It publishes state, scan, particles, camera and laps under
tandem/<chair_id>/… and serves map, status, mode, take-over, initial pose, recording and
training. Without --config it listens on loopback only; with one (see docs/protocol.md) it
checks user/password and enforces the role ACL.

With --ros2 the chair is a real ROS 2 chair behind zenoh-bridge-ros2dds (docs/deployment.md §2):
the same loops and safety rules, with laser scans (merged), odometry and IMU from the bridge and
the negotiated command sent as cmd_vel (geometry_msgs/Twist) at 40 Hz. HIP1 comes from the network
(a device or a console), never a simulated user; there is no simulated assistant, camera or lap
counter. Odometry or a laser silent for 0.5 s (stale_after_s) sends zero Twist; so does stopping.
--ros2-check only reads the chair and holds cmd_vel at zero: run it before driving.
"""
EPILOG = """\
examples:
  tandem chair --sim                                  loopback tcp/127.0.0.1:7447, chair id arta
  tandem chair --sim --listen tcp/0.0.0.0:7447 --config chair.yaml
  tandem console --connect tcp/127.0.0.1:7447         in another terminal
  tandem chair --ros2-check --namespace /chair1 --ros2-config chair1.yaml --bridge tcp/10.0.0.5:7447 --duration 10
  tandem chair --ros2 --namespace /chair1 --ros2-config chair1.yaml --bridge tcp/10.0.0.5:7447 --listen tcp/0.0.0.0:7448
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("chair", help=HELP, description=DESCRIPTION, epilog=EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", action="store_true", help="the simulated ARTA lab is the chair (required in this build)")
    p.add_argument("--chair-id", default=None, help="chair id in the key expressions (default arta, or the config's)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)")
    p.add_argument("--config", metavar="FILE", help="transport YAML: users, roles, TLS (see docs/protocol.md)")
    p.add_argument("--user-input", choices=("sim", "network"), default=None,
                   help="HIP1 from the simulated user, or from cmd/user_input (80 ms watchdog); "
                        "default sim, and always network with --ros2")
    p.add_argument("--user-sender", default=None, metavar="SENDER",
                   help="with --user-input network: take HIP1 only from this sender (the user's device, or its "
                        "account's user name); default: from any sender")
    p.add_argument("--recordings", default="recordings", metavar="DIR", help="where recordings go (default recordings/)")
    p.add_argument("--no-camera", action="store_true", help="do not render the front camera")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    add_nip_damping_argument(p)
    ros = p.add_argument_group("ROS 2 chair (zenoh-bridge-ros2dds; see docs/deployment.md)")
    mode = ros.add_mutually_exclusive_group()
    mode.add_argument("--ros2", action="store_true",
                      help="drive a ROS 2 chair through the bridge: the full runtime, cmd_vel from the negotiation "
                           "(put the chair on blocks first: docs/deployment.md §2)")
    mode.add_argument("--ros2-check", action="store_true",
                      help="read-only bridge check: print scans, odom and IMU received once a second, "
                           "hold cmd_vel at zero")
    ros.add_argument("--namespace", default=None, metavar="NS", help="the bridge's ROS namespace (key prefix), e.g. /chair1")
    ros.add_argument("--ros2-config", metavar="FILE", help="topics, frames, laser mounts, v_max/w_max (YAML)")
    ros.add_argument("--bridge", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                     help="the bridge's Zenoh endpoint (default tcp/127.0.0.1:7447)")
    add_session_arguments(p, safety_layer="on")
    p.set_defaults(laps=1_000_000, func=run)


def add_nip_damping_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--nip-damping", type=float, default=None, metavar="KD",
                   help="NIP-to-origin damping Kd_no in N·s per unit (default the paper's 0.2). The paper's NIP "
                        "is damped at ζ ≈ 0.05 and relies on hands on haptic devices; with a gamepad or another "
                        "position-only device it rings after a step (0.10-0.65 a second after a step to 0.9). "
                        "5 takes the ringing out (0.39-0.44), 10 is about critical but slower (90%% in 0.75 s)")


def _negotiation(args: argparse.Namespace):
    from tandem.chair_runtime.negotiation import NegotiationParams

    kd = getattr(args, "nip_damping", None)
    if kd is None:
        return NegotiationParams()
    if not (math.isfinite(kd) and kd >= 0.0):
        raise InputError(f"--nip-damping: must be a finite number >= 0, got {kd}")
    return NegotiationParams(kd_no=kd)


def runtime_config(args: argparse.Namespace, *, camera: bool = True, ros2: bool = False):
    """The RuntimeConfig from the session options (shared with `tandem demo`). A ROS 2 chair takes
    HIP1 from the network, has no camera, and localises only when asked (--localise: AMCL needs
    the chair's real map, --map/--path)."""
    from tandem.chair_runtime.runtime import RuntimeConfig

    if args.assist == "learned":
        raise InputError("--assist learned: start with none or human, then train from the console")
    user_input = getattr(args, "user_input", None) or ("network" if ros2 else "sim")
    if ros2 and user_input != "network":
        raise InputError("--ros2: a real chair takes HIP1 from the network (a device or console), not --user-input sim")
    args.model = None
    user_sender = getattr(args, "user_sender", None)
    if user_sender is not None and user_input != "network":
        raise InputError("--user-sender: binds a network user device; pass --user-input network")
    return RuntimeConfig(session=session_config(args), camera=camera and not ros2, user_input=user_input,
                         user_sender=user_sender,
                         localise=not ros2 or getattr(args, "localise", None) is not None,
                         recordings_dir=Path(getattr(args, "recordings", "recordings")), negotiation=_negotiation(args))


def transport_config(args: argparse.Namespace):
    from tandem.chair_runtime.transport import TransportConfig

    cfg = TransportConfig.from_file(args.config) if args.config else TransportConfig(chair_id=args.chair_id or "arta")
    if args.chair_id:
        cfg = replace(cfg, chair_id=args.chair_id)
    if args.listen:
        cfg = replace(cfg, listen=tuple(args.listen))
    return cfg


def run(args: argparse.Namespace) -> int:
    from tandem.chair_runtime.runtime import ChairRuntime
    from tandem.chair_runtime.periodic import prioritise_chair_process
    from tandem.webui.live_sim import serve_until

    if args.ros2_check:
        return run_ros2_check(args)
    if args.sim == args.ros2:
        raise InputError("pass --sim (the simulated lab) or --ros2 (a ROS 2 chair through zenoh-bridge-ros2dds)")
    nice = prioritise_chair_process()
    transport = transport_config(args)
    if args.ros2:
        return run_ros2(args, transport)
    with ChairRuntime(runtime_config(args, camera=not args.no_camera), transport) as chair:
        where = ", ".join(transport.listen) or "tcp/127.0.0.1:7447"
        print(f"chair {chair.chair_id} running on {where} (Ctrl-C to stop)", flush=True)
        print(transport.exposure(), flush=True)
        print(f"runtime at nice {nice}; the 1 kHz loop: "
              + ("SCHED_FIFO" if chair.health().counters.get("haptic_fifo") else "normal scheduling"), flush=True)
        try:
            serve_until(args.duration)
        except KeyboardInterrupt:
            pass
    return 0


def ros2_topics(args: argparse.Namespace):
    from tandem.chair_runtime.ros2 import Ros2Topics

    return (Ros2Topics.from_file(args.ros2_config, namespace=args.namespace) if args.ros2_config
            else Ros2Topics(namespace=args.namespace or ""))


def bridge_session(endpoint: str):
    """A client session to the bridge only: the chair's own endpoints stay on their own session."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def _keys(topics) -> str:
    return (f"keys {', '.join(topics.key(t) for t in topics.scans)}, {topics.key(topics.odom)} → "
            f"{topics.key(topics.cmd_vel)}")


def run_ros2(args: argparse.Namespace, transport) -> int:
    """The full runtime on a ROS 2 chair; every way out (Ctrl-C, --duration, an error) ends on a
    zero Twist (the runtime's close, then the I/O's own as a backstop)."""
    from tandem.chair_runtime.ros2 import Ros2ChairIO
    from tandem.chair_runtime.runtime import ChairRuntime
    from tandem.webui.live_sim import serve_until

    topics = ros2_topics(args)
    config = runtime_config(args, ros2=True)
    if args.bridge in (transport.listen or ("tcp/127.0.0.1:7447",)):
        raise InputError(f"--ros2: the chair cannot listen on the bridge's endpoint {args.bridge}: "
                         "pass --listen with another port (e.g. tcp/0.0.0.0:7448)")
    with bridge_session(args.bridge) as session, Ros2ChairIO(session, topics) as io, \
            ChairRuntime(config, transport, chair_io=io) as chair:
        where = ", ".join(transport.listen) or "tcp/127.0.0.1:7447"
        print(f"chair {chair.chair_id} driving the ROS 2 chair via {args.bridge} ({_keys(topics)}), serving on "
              f"{where}; HIP1 from cmd/user_input (Ctrl-C to stop)", flush=True)
        print(transport.exposure(), flush=True)
        try:
            serve_until(args.duration)
        except KeyboardInterrupt:
            pass
        print(io.summary(), flush=True)
    return 0


def run_ros2_check(args: argparse.Namespace) -> int:
    """Connect to the bridge, report what the chair publishes once a second, hold cmd_vel at zero."""
    from tandem.chair_runtime.ros2 import Ros2ChairIO

    topics = ros2_topics(args)
    deadline = None if args.duration is None else time.monotonic() + args.duration
    with bridge_session(args.bridge) as session, Ros2ChairIO(session, topics) as io:
        print(f"ROS 2 chair via {args.bridge}, {_keys(topics)} (check only: cmd_vel held at zero; Ctrl-C to stop)",
              flush=True)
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
