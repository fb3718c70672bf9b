"""The ``tandem`` command: one entry point, one subcommand per application.

Each application module exposes ``register(subparsers)``, which adds its parser and sets
``func`` to a ``run(args) -> int`` function. Heavy imports live inside ``run`` so that
``tandem --help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
import warnings
from collections.abc import Iterator, Sequence

from tandem.common.errors import InputError, InputWarning
from tandem.common.version import __version__

# Order here is the order in `tandem --help`.
COMMAND_MODULES: tuple[str, ...] = (
    "tandem.console.map_cmd",
    "tandem.console.demo_cmd",
    "tandem.console.chair_cmd",
    "tandem.console.console_cmd",
    "tandem.console.sim_cmd",
    "tandem.console.bench_cmd",
    "tandem.console.metrics_cmd",
    "tandem.console.review_cmd",
    "tandem.console.screenshot_cmd",
    "tandem.console.train_cmd",
    "tandem.console.evaluate_cmd",
    "tandem.console.learnability_cmd",
    "tandem.console.protocol_cmd",
    "tandem.console.experiment_cmd",
    "tandem.console.sweep_cmd",
)

DESCRIPTION = """\
Tandem: learned shared control for powered wheelchairs.

A chair driven jointly by its user and a remote assistant through haptic negotiation,
localised by AMCL, that learns from one demonstration lap to assist by itself.
"""

EPILOG = """\
examples:
  tandem demo                             simulated chair + console at http://127.0.0.1:8080
  tandem map lab --out maps/              write the ARTA lab as a ROS map
  tandem map info maps/lab.yaml --json    size and cell counts of a ROS map

Run `tandem COMMAND --help` for each command's options.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tandem",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"tandem {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every command stops the same orderly way (a session
    log is finished and renamed, a chair stops and closes its recording)."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into :class:`_Terminated` while a command runs (main thread only; the old
    handler is restored after). A second SIGTERM, or one reaching a forked child, is the default:
    it ends the process at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pid = os.getpid()

    def handler(signum: int, frame: object) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if os.getpid() != pid:  # a forked worker inherited us: die as it would have
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise _Terminated

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _input_warnings_on_stderr(command: str) -> Iterator[None]:
    """An InputWarning (e.g. a session log read up to a cut: its run was killed) is one line on
    stderr; the command goes on."""

    def show(message, category, filename, lineno, file=None, line=None):  # noqa: ANN001 — warnings' signature
        if issubclass(category, InputWarning):
            print(f"tandem {command}: warning: {message}", file=sys.stderr, flush=True)
        else:
            shown(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        shown = warnings.showwarning
        warnings.simplefilter("default", InputWarning)
        warnings.showwarning = show
        yield


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        with _sigterm_as_interrupt(), _input_warnings_on_stderr(args.command):
            return int(args.func(args) or 0)
    except InputError as exc:
        print(f"tandem {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except _Terminated:
        print(f"tandem {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"tandem {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
