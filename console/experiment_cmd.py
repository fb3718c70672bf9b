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

A sweep (--sweep, --point) runs the whole study once per point, each point in DIR/points/<slug>/
(a normal, resumable study directory), the first point always the study as designed, and writes
DIR/sweep.csv, DIR/figures/sweep.png and DIR/report.md: one table across the points (with
--ceiling the learnability ceiling of each). A point changes the simulated people's or the NIP's
parameters for every session, never their defaults. --sweep KEY=V1,V2,... gives one point per
value; repeated, every combination (a grid). --point 'LABEL: KEY=V,KEY=V' gives one point that
sets several keys at once (the label, before the colon, is optional). Keys:
  {keys}
(user.* and assistant.*: chair_runtime/sim/people.py, the same value for every subject, the rest
of each drawn person kept; a user's skill is e.g. user.lapse_rate, user.lapse_offset,
user.noise_std, user.reaction_delay; assistant.rest_grip: her grip while not intervening, 0.15 by
default, firming to 1 as she engages; negotiation.*: the NIP's gains, mass and force clamp, SPEC 2.2.)

--scheduler tcp://HOST:8786 runs the subjects (of every point) on a Dask distributed cluster
instead of local processes (needs the 'cluster' extra; README: "On a cluster"). Each worker
writes its subjects into DIR itself, so DIR must be on a filesystem the workers share, at the
same path; the results equal a local run's.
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
  tandem experiment --subjects 24 --seed 1 --out study/ --compare-features paper nip nip,history nip,history:ard
                                                  which inputs a one-lap model needs, on the HHI subjects' logs
  tandem experiment --subjects 8 --out sweep/ --sweep assistant.reaction_delay=0,0.3,0.6 --ceiling
                                          4 points: as designed, then each delay
  tandem experiment --subjects 8 --out grid/ --sweep negotiation.kd_no=0.2,5 --sweep assistant.tolerance=0.15,0.95
                                          5 points: as designed + a 2 x 2 grid
  tandem experiment --subjects 8 --session-laps 2,1 --ceiling --out floor/ \
      --point 'no delay, no lag: assistant.reaction_delay=0,assistant.smoothing_tau=0' \
      --point 'never intervenes, NIP damped: assistant.tolerance=0.95,negotiation.kd_no=5'
                                          explicit points, several keys each
  tandem experiment --subjects 24 --seed 1 --out /shared/study/ --scheduler tcp://10.0.0.5:8786
                                          the subjects on a Dask cluster (DIR shared by the workers)
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "experiment", help=HELP, description=DESCRIPTION.format(keys=_wrapped_keys()), epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--subjects", type=int, default=24, help="simulated subjects, a multiple of 4 (default 24)")
    p.add_argument("--seed", type=int, default=0, help="the study's seed: assignment and every session's noise")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="study directory (created; resumed)")
    p.add_argument("--jobs", type=int, default=1,
                   help="subjects run in parallel local processes (default 1; not used with --scheduler)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run the subjects on the Dask distributed cluster whose scheduler is at ADDRESS "
                        "(e.g. tcp://HOST:8786) instead of local processes; DIR must be shared by its workers")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="one study per value of KEY (repeat for a grid of every combination); keys listed above")
    p.add_argument("--point", action="append", default=[], metavar="[LABEL:]KEY=V,KEY=V",
                   help="one study with several keys set at once (repeatable); its label names it in the report")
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
    p.add_argument("--compare-features", nargs="+", default=None, metavar="SETS[:KERNEL]",
                   help="after the study, train every HHI subject's one-lap model with each of these feature sets "
                        "(comma lists, e.g. paper nip nip,history; ':ard' after one for an ARD kernel) and score it on her "
                        "later laps; "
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


def _wrapped_keys() -> str:
    """The valid sweep keys, wrapped for --help."""
    import textwrap

    from tandem.chair_runtime.sim.overrides import valid_keys

    return "\n  ".join(textwrap.wrap(", ".join(valid_keys()), width=96))


def _say(message: str) -> None:
    print(f"tandem experiment: {message}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    require("study", purpose="tandem experiment")
    from tandem.analysis.study.protocol import plan_study, run_studies
    from tandem.analysis.study.sweep import SWEEP_FILE, point_dir, point_row, prepare_sweep, sweep_points, \
        write_sweep_outputs

    if args.every < 1:
        raise InputError(f"--every: must be a positive integer, got {args.every}")
    if args.rounds < 0:
        raise InputError(f"--rounds: must be a number of rounds >= 0, got {args.rounds}")
    if args.scheduler is not None:
        require("cluster", purpose="tandem experiment --scheduler")
    from tandem.chair_runtime.policy.features import parse_sets

    from tandem.analysis.study.feature_sets import parse_spec

    args.compare = [parse_spec(text) for text in args.compare_features or ()]
    sweep = bool(args.sweep or args.point)
    points = sweep_points(args.sweep, args.point) if sweep else [None]
    options = dict(scaling=args.scaling, every=args.every, confidence=args.confidence,
                   safety_layer=args.safety_layer == "on", session_laps=args.session_laps, rounds=args.rounds,
                   features=",".join(parse_sets(args.features)), kernel=args.kernel)
    plans = [plan_study(args.subjects, args.seed, **options, overrides=p.overrides.as_dict() if p else None)
             for p in points]  # every point checked before anything is written
    roots = [point_dir(args.out, p) for p in points] if sweep else [Path(args.out)]
    study = {"subjects": args.subjects, "seed": args.seed, **options}
    if sweep:
        prepare_sweep(args.out, points, study)
    elif (Path(args.out) / SWEEP_FILE).exists():
        raise InputError(f"--out {args.out}: holds a sweep; run it with its --sweep/--point, or use a new directory")
    t0 = time.perf_counter()
    then = None
    if args.ceiling:  # each driven HHI subject's ceiling in its own worker, right after it
        from tandem.analysis.study.ceiling import after_subject as then
    results = run_studies(list(zip(plans, roots)), jobs=args.jobs, scheduler=args.scheduler, then=then,
                          progress=not args.no_progress)
    t_subjects = time.perf_counter() - t0
    computed = sum(len(c) for _, c in results)
    _say(f"{computed} subject(s) run, {sum(len(r) for r, _ in results) - computed} resumed, in {t_subjects:.1f} s"
         + (f" ({len(points)} points)" if sweep else ""))
    rows = []
    timings = {"subjects_wall_s": t_subjects, "jobs": args.jobs, **({"sweep_points": len(points)} if sweep else {})}
    for point, root, (records, done_now) in zip(points, roots, results):
        summary, ceilings = _analyse(root, records, {**timings, "subjects_computed": done_now}, args)
        if point is not None:
            rows.append(point_row(point, args.out, summary, ceilings))
    if sweep:
        report = write_sweep_outputs(args.out, rows, study, figures=not args.no_figures)
        print(f"{len(points)} points; see {report}")
    else:
        agree = sum(1 for f in summary["findings"] if f["agree"])
        print(f"{agree}/{len(summary['findings'])} of the paper's findings reproduced; see {Path(args.out) / 'report.md'}")
    return 0


def _analyse(root: Path, records: list[dict], timings: dict, args: argparse.Namespace
             ) -> tuple[dict, list[dict] | None]:
    """One study's tables, figures and report.md (with --ceiling its learnability first)."""
    from tandem.analysis.study.report import write_outputs

    t1 = time.perf_counter()
    ceilings = None
    if args.ceiling:
        from tandem.analysis.study.ceiling import study_ceilings

        ceilings = study_ceilings(root, records, progress=not args.no_progress)
        _say(f"learnability ceiling of {len(ceilings)} HHI subject(s) in {time.perf_counter() - t1:.1f} s")
    feature_sets = None
    if args.compare:
        from tandem.analysis.study.feature_sets import compare_feature_sets

        t2 = time.perf_counter()
        feature_sets = compare_feature_sets(root, records, args.compare, ceiling=args.ceiling,
                                            progress=not args.no_progress)
        _say(f"{len(args.compare)} feature set(s) compared in {time.perf_counter() - t2:.1f} s")
    summary = write_outputs(root, records, seed=args.seed, figures=not args.no_figures, timings=timings,
                            ceilings=ceilings, feature_sets=feature_sets)
    _say(f"analysis in {time.perf_counter() - t1:.1f} s; wrote {root / 'report.md'}")
    return summary, ceilings
