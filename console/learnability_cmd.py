"""``tandem learnability``: how far the policy's inputs determine the assistant's command at all."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from tandem.common.errors import InputError

HELP = "the lowest RMSE any learner of the policy's inputs could reach on these sessions (a ceiling)"

DESCRIPTION = """\
Before blaming the GP for an RMSE, ask whether the data allow a better one. On the lap samples of
sessions recorded with --assist human, this cross-validates learners in interleaved blocks of
--block seconds (train on the other folds of the same sessions, test on the held-out blocks):

  ceiling    gradient boosting on the 20-D feature: the best a flexible learner does with
             in-distribution data, so an optimistic bound for a model trained on one earlier lap
  linear     ridge regression on the same feature
  with_aim   gradient boosting with the assistant's logged aim (where her hand pushes the stick;
             in simulation her hidden judgement) as two extra inputs: what the feature lacks.
             Generous: while she rests, her aim is her own stick, so it holds part of the target
  target_std the spread of HIP2 itself (predicting its mean scores this)

Compare with `tandem evaluate` of a one-lap model on the same sessions (paper: < 0.06).

--features NAME[,NAME…] asks the same of the paper's input plus other feature sets (see tandem
train --help: nip, scan-sectors, history, pose); repeat it to compare sets side by side.
"""

EPILOG = """\
examples:
  tandem learnability later3.mcap                    one session, 5 folds of 10 s blocks
  tandem learnability s1_fig8.mcap s2_fig8.mcap --json
  tandem learnability later3.mcap --block 5 --folds 4
  tandem learnability later3.mcap --features paper --features nip --features nip,history
                                                     the ceiling of each feature set
"""

AXES: tuple[str, ...] = ("linear", "angular")
ROWS: tuple[tuple[str, str], ...] = (
    ("ceiling", "gradient boosting, block CV"),
    ("linear", "ridge regression, block CV"),
    ("with_aim", "boosting + the assistant's aim"),
    ("target_std", "std of HIP2"),
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "learnability", help=HELP, description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sessions", nargs="+", type=Path, metavar="SESSION.mcap", help="session log(s) with human assistance")
    p.add_argument("--block", type=float, default=10.0, metavar="S", help="block length in seconds (default 10)")
    p.add_argument("--folds", type=int, default=5, metavar="K", help="number of folds (default 5)")
    p.add_argument("--features", action="append", default=None, metavar="NAME[,NAME…]",
                   help="the feature sets to assess (default paper); repeat to compare several")
    p.add_argument("--json", action="store_true",
                   help="print the numbers as one JSON object (several --features: one per set under 'results')")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from tandem.chair_runtime.policy.features import FeatureOptions, parse_sets
    from tandem.chair_runtime.policy.learnability import MIN_FOLDS, n_fits
    from tandem.chair_runtime.policy.training import learnability
    from tandem.chair_runtime.recording import read_session

    if args.folds < MIN_FOLDS:
        raise InputError(f"--folds: must be at least {MIN_FOLDS}, got {args.folds}")
    if not (math.isfinite(args.block) and args.block > 0):
        raise InputError(f"--block: must be > 0 seconds, got {args.block:g}")
    specs = [parse_sets(text) for text in (args.features or ["paper"])]
    logs = [read_session(path) for path in args.sessions]
    results = []
    with tqdm(total=len(specs) * n_fits(args.folds, True), desc="fits", unit="fit", file=sys.stderr,
              disable=True if args.no_progress or args.json else None) as bar:
        for sets in specs:
            result = learnability(logs, FeatureOptions(sets=sets), block_s=args.block, n_folds=args.folds,
                                  on_fit=lambda: bar.update())
            results.append({"features": ",".join(sets), **result.as_dict()})
    if args.json:
        sessions = [str(p) for p in args.sessions]
        print(json.dumps({"sessions": sessions, **results[0]} if len(results) == 1 else
                         {"sessions": sessions, "results": results}, indent=2))
        return 0
    first = results[0]
    print(f"{first['n_samples']} lap samples of {', '.join(map(str, args.sessions))}; "
          f"{first['n_folds']} folds of {first['block_s']:g} s blocks")
    for numbers in results:
        if len(results) > 1:
            print(f"features {numbers['features']}:")
        print(f"  {'':34s} {'rmse lin':>9s} {'rmse ang':>9s}")
        for key, label in ROWS:
            cells = [numbers[f"{key}_{axis}"] for axis in AXES]
            print(f"  {key:10s} {label:23s} " + " ".join(f"{c:9.4f}" for c in cells))
    return 0
