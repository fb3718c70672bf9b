"""`tandem bench`: every speed figure of the project, each beside a peer measured in the same run."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import sys

from tandem.common.errors import InputError
from tandem.common.extras import missing, needs
from tandem.console.benchmarks import BENCH_EXTRAS, BENCH_MODULES

HELP = "measure speed: ours vs a peer measured in the same run"
DESCRIPTION = """\
Run the benchmark suite. Every entry is {name, ours, peer, ratio, unit}; ratio = ours / peer and
`better` says which way wins (lower for costs, higher for rates). Peers are measured in the same
run on the same machine, so ratios stay meaningful on a noisy shared machine where absolute
times do not.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bench", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print the results as a JSON list")
    p.add_argument("--quick", action="store_true", help="smaller sizes: a few minutes in all, most of it the fault trials (--skip faults)")
    p.add_argument("--only", metavar="TOPIC", action="append",
                   help="run only this topic (repeatable): " + ", ".join(_topics()))
    p.add_argument("--skip", metavar="TOPIC", action="append",
                   help="leave this topic out (repeatable), e.g. faults: the kill-and-flood trials take minutes")
    p.set_defaults(func=run)


def _topics() -> list[str]:
    return [m.rsplit(".", 1)[1] for m in BENCH_MODULES]


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    modules = list(BENCH_MODULES)
    for option, picked, keep in (("--only", args.only, True), ("--skip", args.skip, False)):
        if not picked:
            continue
        unknown = sorted(set(picked) - set(_topics()))
        if unknown:
            raise InputError(f"{option}: unknown topic(s) {', '.join(unknown)}; choose from {', '.join(_topics())}")
        modules = [m for m in modules if (m.rsplit(".", 1)[1] in picked) == keep]
    for name in list(modules):
        extra = BENCH_EXTRAS.get(name)
        if extra and missing(extra):
            topic = name.rsplit(".", 1)[1]
            message = needs(extra, purpose=f"bench topic {topic}")
            if args.only:
                raise InputError(message)
            print(f"tandem bench: skipped: {message}", file=sys.stderr)
            modules.remove(name)
    results = []
    # stdout carries only the results: what the benchmarked code prints (viser's address banner,
    # which its verbose flag does not silence) goes to stderr, so `--json` stays pipeable.
    with contextlib.redirect_stdout(sys.stderr):
        for name in tqdm(modules, desc="bench", unit="topic", file=sys.stderr, disable=None):
            results.extend(importlib.import_module(name).run(quick=args.quick))
    if args.json:
        print(json.dumps([r.as_dict() for r in results], indent=2))
        return 0
    width = max((len(r.name) for r in results), default=10)
    print(f"{'benchmark':<{width}}  {'ours':>12}  {'peer':>12}  {'ratio':>8}  unit   (better)  peer")
    for r in results:
        print(f"{r.name:<{width}}  {r.ours:>12.4g}  {r.peer:>12.4g}  {r.ratio:>8.3g}  {r.unit:<6} ({r.better})  {r.peer_name}")
    return 0
