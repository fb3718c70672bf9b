"""``tandem train``: learn the assistance policy from demonstration sessions (paper section 4)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tandem.common.errors import InputError, make_parent

HELP = "train the GP assistance policy on the assisted lap(s) of demonstration sessions"

DESCRIPTION = """\
Fit the one-shot GP assistance policy (SPEC 2.4) on the assisted laps of one or more session
logs recorded with --assist human: every 20 Hz sample inside a lap window, input = 16 laser
ranges every 22.5 deg + the chair's (v, w) + the user's joystick, target = the assistant's
joystick HIP2. Hyper-parameters by maximising the log marginal likelihood (several starts).

--features adds inputs the runtime holds beyond the paper's 20 (the model file keeps the sets,
and a runtime that cannot feed one refuses the model):
  paper         the 16 ranges, (v, w) and the user's joystick: always part of the input
  nip           the negotiated point's position and velocity (4)
  scan-sectors  the minimum range in each of 16 sectors of the full scan + time to collision (17)
  history       the user's joystick 0.1, 0.25 and 0.5 s ago (6)
  pose          the chair's pose on the map, x, y, cos yaw, sin yaw (4): ties the model to the
                places it was shown (a figure-8 lap teaches nothing of the rectangle's corners)
--kernel ard gives every input its own length-scale (inputs of different kinds rarely vary on one
scale); the default isotropic kernel is the paper's.

The model is written atomically: on any failure an existing --out file is left untouched.
"""

EPILOG = """\
examples:
  tandem sim --subject 3 --assist human --laps 1 --out demo3.mcap
  tandem train demo3.mcap --out s3.npz                      the paper's one-shot model
  tandem train demo3.mcap --out s3.npz --json               fit summary as JSON
  tandem train later3.mcap --append s3.npz --out s3b.npz    grow a model with a new demonstration
  tandem train demo3.mcap --out s3c.npz --confidence --smoothing 0.2
  tandem train demo3.mcap --out s3d.npz --every 4           fit on 5 Hz samples (less overfitting)
  tandem train demo3.mcap --out s3e.npz --lap 2             only the second lap of the session
  tandem train demo3.mcap --out s3f.npz --features nip,history --kernel ard
                                                            the NIP and her recent stick as inputs too

learning from interventions (the assistant supervises the learned policy and takes over):
  tandem sim --subject 3 --assist learned --model s3.npz --supervised --laps 2 --out round1.mcap
  tandem train round1.mcap --append s3.npz --interventions --out s3r1.npz
                          adds every take-over's samples (features the policy saw, what she did)
                          to the model's rows; its hyper-parameters (her demonstration's prior) stay
"""

JSON_KEYS: tuple[str, ...] = (
    "n_samples",
    "interventions",
    "features",
    "kernel",
    "length_scale",
    "signal_variance",
    "noise_variance",
    "log_marginal_likelihood",
    "fit_time_s",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help=HELP, description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("sessions", nargs="+", type=Path, metavar="DEMO.mcap", help="demonstration session log(s)")
    p.add_argument("--out", type=Path, required=True, metavar="MODEL.npz",
                   help="write the model here (folder created if missing)")
    p.add_argument("--append", type=Path, metavar="MODEL.npz",
                   help="grow this model: keep its samples and options, add the new sessions' laps, refit")
    p.add_argument("--interventions", action="store_true",
                   help="the sessions are supervised learned ones (tandem sim --supervised, or a chair in assist "
                        "learned with a console in control): learn from the samples where the assistant had "
                        "taken over, not from laps; needs --append (the model that drove)")
    p.add_argument("--json", action="store_true", help="print the fit summary as JSON")
    p.add_argument("--sampling", choices=("point", "sector_min"), default=None,
                   help="range features: nearest beam per 22.5 deg (point, the paper; default) or sector minimum")
    p.add_argument("--scaling", choices=("none", "standardise"), default=None,
                   help="input scaling: per-feature standardisation (default: with one isotropic length-scale it "
                        "keeps the 16 ranges in metres from drowning the commands) or raw units (none, the paper)")
    p.add_argument("--features", default=None, metavar="NAME[,NAME…]",
                   help="feature sets: paper (default), nip, scan-sectors, history, pose (see above)")
    p.add_argument("--kernel", choices=("isotropic", "ard"), default=None,
                   help="one length-scale for all inputs (isotropic, the paper; default) or one per input (ard)")
    p.add_argument("--lap", type=int, default=None, metavar="N",
                   help="train on lap N of each session only (its logged number, as tandem evaluate prints; "
                        "default: every completed lap). The chair's train service takes the same choice")
    p.add_argument("--every", type=int, default=1, metavar="K",
                   help="keep every K-th 20 Hz sample of the laps (default 1: all, the paper). ML-II reads "
                        "consecutive samples as independent and overfits the lap; K = 4 (5 Hz) generalised "
                        "better to later laps for 8 of 8 simulated subjects")
    p.add_argument("--confidence", action="store_true",
                   help="scale the learned command down where the GP's variance says the state is unfamiliar")
    p.add_argument("--smoothing", type=float, default=None, metavar="TAU",
                   help="first-order low-pass of the live command with time constant TAU s (default 0: off)")
    p.set_defaults(func=run)


def _progress(message: str) -> None:
    print(f"tandem train: {message}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from tandem.chair_runtime.policy import ConfidenceOptions, FeatureOptions, load_model
    from tandem.chair_runtime.policy.features import parse_sets
    from tandem.chair_runtime.policy.training import fit_from_recordings, write_model
    if args.smoothing is not None and not (args.smoothing >= 0 and args.smoothing < float("inf")):
        raise InputError(f"--smoothing: must be a finite time constant >= 0 s, got {args.smoothing!r}")
    if args.every < 1:
        raise InputError(f"--every: must be a positive integer, got {args.every}")
    if args.lap is not None and args.lap < 1:
        raise InputError(f"--lap: must be a lap number >= 1, got {args.lap}")
    if args.interventions and args.lap is not None:
        raise InputError("--interventions: take-overs are read from the whole session; --lap does not apply")
    make_parent(args.out)

    base = load_model(args.append) if args.append is not None else None
    defaults = base.feature_options if base is not None else FeatureOptions()
    options = FeatureOptions(
        n_sectors=defaults.n_sectors,
        sampling=args.sampling or defaults.sampling,
        scaling=args.scaling or defaults.scaling,
        sets=parse_sets(args.features) if args.features is not None else defaults.sets,
    )
    kernel = args.kernel or (base.gp.kernel if base is not None else "isotropic")
    if base is not None and (options.sets != defaults.sets or kernel != base.gp.kernel):
        raise InputError(f"--append: the model was trained with --features {defaults.label} --kernel {base.gp.kernel}; "
                         "a grown model keeps them")

    fitted = fit_from_recordings(
        args.sessions,
        lap=args.lap,
        options=options,
        every=args.every,
        base=base,
        confidence=ConfidenceOptions(enabled=True) if args.confidence else None,
        smoothing_time_constant=args.smoothing,
        interventions=args.interventions,
        kernel=kernel,
        progress=_progress,
    )
    policy = fitted.policy
    write_model(args.out, policy, option="--out")

    gp = policy.gp
    summary = {
        "n_samples": int(gp.X_train_.shape[0]),
        "interventions": fitted.demo.n_interventions,
        "features": policy.feature_options.label,
        "kernel": gp.kernel,
        "length_scale": gp.length_scale_ if not gp.ard else [float(x) for x in gp.length_scale_],
        "signal_variance": gp.signal_variance_,
        "noise_variance": gp.noise_variance_,
        "log_marginal_likelihood": gp.log_marginal_likelihood,
        "fit_time_s": round(fitted.fit_time_s, 3),
    }
    if policy.dropped_at_fit:
        _progress(f"dropped {policy.dropped_at_fit} sample(s) without a laser scan")
    _progress(f"wrote {args.out}")
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        width = max(map(len, JSON_KEYS))
        for key in JSON_KEYS:
            value = summary[key]
            shown = (f"{value:d}" if isinstance(value, int) else value if isinstance(value, str) else
                     " ".join(f"{x:.3g}" for x in value) if isinstance(value, list) else f"{value:.6g}")
            print(f"{key:<{width}}  {shown}")
    return 0
