"""``tandem experiment``: the paper's whole user study (sections 5–7) on simulated subjects."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tandem.common.errors import InputError
from tandem.common.extras import require
from tandem.console.sim_cmd import add_safety_layer_argument

HELP = "run the paper's study on simulated subjects: protocol, logs, ANOVA, mixed model, figures, report"

DESCRIPTION = """\
Run the paper's protocol (SPEC 2.5) for every simulated subject: practice (1 rectangle + 1 figure-8
lap, unassisted), a demonstration lap with the human assistant, a GP model trained on it, and two
experimental sessions in counterbalanced H/NH order (5 figure-8 + 3 rectangle laps each). Half the
subjects are assisted by the simulated human throughout (HHI), half by their learned model (HRI).

Then the analysis: DIR/laps.csv (every planned lap, with its status), DIR/model_eval.csv (the HHI
group's model replayed against the human, Figs. 7-8), DIR/anova.csv (2x2x2 Type III ANOVA),
DIR/mixed.csv (mixed model with a subject random intercept), DIR/figures/*.png (Figs. 6-12),
DIR/report.md and DIR/summary.json.

Resumable: a subject with DIR/subjects/NN/done.json is finished and skipped; any other subject
directory is redone from scratch. Simulated subjects answer no questionnaire.
"""

EPILOG = """\
examples:
  tandem experiment --subjects 24 --seed 1 --out study/ --jobs 2     the paper's 24 subjects
  tandem experiment --subjects 4 --out smoke/                         one subject per cell
  tandem experiment --subjects 24 --seed 1 --out study/ --jobs 2     again: resumes / re-analyses
  tandem experiment --subjects 24 --seed 1 --out study/ --ceiling    + whether 0.06 was reachable at all
  tandem experiment --subjects 4 --session-laps 1,1 --out pilot/      a pilot: 1 lap of each track a session
  tandem experiment --subjects 24 --seed 1 --safety-layer on --out study_safe/   every session with the layer
  tandem experiment --subjects 24 --seed 1 --rounds 3 --out study_r3/ --jobs 2   HRI models refined from take-overs
  tandem experiment --subjects 24 --seed 1 --features nip,history --out study_nip/ --jobs 2
                                                  every model sees the NIP and her recent stick too
  tandem experiment --subjects 24 --seed 1 --out study/ --compare-features paper nip nip,history scan-sectors
                                                  which inputs a one-lap model needs, on the HHI subjects' logs
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "experiment", help=HELP, description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--subjects", type=int, default=24, help="simulated subjects, a multiple of 4 (default 24)")
    p.add_argument("--seed", type=int, default=0, help="the study's seed: assignment and every session's noise")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="study directory (created; resumed)")
    p.add_argument("--jobs", type=int, default=1, help="subjects run in parallel processes (default 1)")
    p.add_argument("--scaling", choices=("standardise", "none"), default="standardise",
                   help="model input scaling: per-feature standardisation (default; HRI laps complete) or raw "
                        "units as in the paper (the one-lap model then reverts to a constant push off the "
                        "demonstrated states and HRI laps time out)")
    p.add_argument("--every", type=int, default=1, metavar="K",
                   help="fit each model on every K-th sample of the demonstration lap (default 1: all, "
                        "the paper; see tandem train --every)")
    p.add_argument("--confidence", action="store_true",
                   help="confidence-aware models: scale the learned command down where the GP's variance says "
                        "the state was not demonstrated (see tandem train --confidence; default off, the paper)")
    p.add_argument("--ceiling", action="store_true",
                   help="also measure each HHI subject's learnability ceiling (tandem learnability on its figure-8 "
                        "sessions, about 15 s a subject, cached): the report then says whether RMSE < 0.06 was "
                        "reachable on this data by any learner of the 20-D feature; writes DIR/learnability.csv")
    p.add_argument("--session-laps", type=_session_laps, default=None, metavar="F,R",
                   help="laps per experimental session on the figure-8 and on the rectangle (default 5,3: the "
                        "paper's Table 1); fewer make a quick pilot whose statistics have fewer laps behind them")
    p.add_argument("--rounds", type=int, default=0, metavar="K",
                   help="learning from interventions: before the experimental sessions each HRI subject's model "
                        "drives K rounds (one lap of each track) supervised by the simulated assistant, who takes "
                        "over where she would intervene; her take-overs are added to the model after each round "
                        "(default 0: the paper's one-shot model). The report gives the per-round curve")
    p.add_argument("--features", default="paper", metavar="NAME[,NAME…]",
                   help="the models' feature sets (see tandem train --help): paper (default), nip, scan-sectors, "
                        "history, pose")
    p.add_argument("--kernel", choices=("isotropic", "ard"), default="isotropic",
                   help="the models' kernel: one length-scale (isotropic, the paper; default) or one per input (ard)")
    p.add_argument("--compare-features", nargs="+", default=None, metavar="SETS",
                   help="after the study, train every HHI subject's one-lap model with each of these feature sets "
                        "(comma lists, e.g. paper nip nip,history) and --kernel, and score it on her later laps; "
                        "with --ceiling also each set's ceiling (minutes a subject and set): DIR/feature_sets.csv "
                        "and a table in the report (cached)")
    add_safety_layer_argument(p, default="off")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures (tables and report only)")
    p.set_defaults(func=run)


def _session_laps(text: str) -> tuple[int, int]:
    """``F,R`` → (F, R), two positive lap counts."""
    try:
        laps = tuple(int(x) for x in text.split(","))
    except ValueError:
        laps = ()
    if len(laps) != 2 or min(laps) < 1:
        raise argparse.ArgumentTypeError(f"must be two positive lap counts F,R (e.g. 5,3), got {text!r}")
    return laps  # type: ignore[return-value]


def _say(message: str) -> None:
    print(f"tandem experiment: {message}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    require("study", purpose="tandem experiment")
    from tandem.analysis.study.protocol import plan_study, run_study
    from tandem.analysis.study.report import write_outputs

    if args.every < 1:
        raise InputError(f"--every: must be a positive integer, got {args.every}")
    if args.rounds < 0:
        raise InputError(f"--rounds: must be a number of rounds >= 0, got {args.rounds}")
    from tandem.chair_runtime.policy.features import parse_sets

    features = ",".join(parse_sets(args.features))
    compare = [parse_sets(text) for text in args.compare_features or ()]
    plans = plan_study(args.subjects, args.seed, scaling=args.scaling, every=args.every, confidence=args.confidence,
                       safety_layer=args.safety_layer == "on", session_laps=args.session_laps, rounds=args.rounds,
                       features=features, kernel=args.kernel)
    t0 = time.perf_counter()
    records, computed = run_study(plans, args.out, jobs=args.jobs, progress=not args.no_progress)
    t_subjects = time.perf_counter() - t0
    _say(f"{len(computed)} subject(s) run, {len(records) - len(computed)} resumed, in {t_subjects:.1f} s")
    t1 = time.perf_counter()
    ceilings = None
    if args.ceiling:
        from tandem.analysis.study.ceiling import study_ceilings

        ceilings = study_ceilings(args.out, records, progress=not args.no_progress)
        _say(f"learnability ceiling of {len(ceilings)} HHI subject(s) in {time.perf_counter() - t1:.1f} s")
    feature_sets = None
    if compare:
        from tandem.analysis.study.feature_sets import compare_feature_sets

        t2 = time.perf_counter()
        feature_sets = compare_feature_sets(args.out, records, compare, kernel=args.kernel, ceiling=args.ceiling,
                                            progress=not args.no_progress)
        _say(f"{len(compare)} feature set(s) compared in {time.perf_counter() - t2:.1f} s")
    summary = write_outputs(args.out, records, seed=args.seed, figures=not args.no_figures,
                            timings={"subjects_wall_s": t_subjects, "jobs": args.jobs,
                                     "subjects_computed": computed}, ceilings=ceilings, feature_sets=feature_sets)
    _say(f"analysis in {time.perf_counter() - t1:.1f} s; wrote {Path(args.out) / 'report.md'}")
    agree = sum(1 for f in summary["findings"] if f["agree"])
    print(f"{agree}/{len(summary['findings'])} of the paper's findings reproduced; see {Path(args.out) / 'report.md'}")
    return 0
