"""Who does what in the simulated study, in which order, and running it (paper section 5, SPEC §2.5).

Per subject (Table 1 of the paper):

1. practice: 1 rectangle lap, then 1 figure-8 lap, **without assistance** — the paper introduces
   the assistant's guidance only with the demonstration ("a single lap on the figure 8 track,
   where the assistant provided remote guidance"), so practice is the user alone;
2. demonstration: 1 figure-8 lap with the human assistant (haptic feedback, as the system runs by
   default; the paper does not name a condition for it). A GP model is trained on it for every
   subject: the HRI subject is then assisted by it, the HHI subject's model is only evaluated
   against the human (section 6);
3. two experimental sessions in counterbalanced order (H then NH, or NH then H), each 5 figure-8
   laps then 3 rectangle laps. A session runs one track, so each experimental session is two
   logs, ``sessionK_figure8.mcap`` and ``sessionK_rectangle.mcap``, both with phase ``sessionK``.

Every simulated subject meets the same simulated assistant (id 0), as the paper's subjects met
one experimenter. Groups and orders are a balanced random assignment: n/4 subjects in each of
HHI/H-NH, HHI/NH-H, HRI/H-NH, HRI/NH-H.

Resume: a subject is finished when ``subjects/NN/done.json`` exists; it is written last and
atomically, so anything else in a subject directory is an interrupted run and is redone.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path

import numpy as np
import scipy.linalg  # noqa: F401  (its OpenBLAS loaded, so threadpool_limits reaches it)
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from tandem.analysis.metrics import session_metrics
from tandem.analysis.study.analysis import EVAL_COLUMNS, laps_columns, subject_results
from tandem.analysis.study.design import ASSISTANT_ID, EXPERIMENT_TRACKS, FEEDBACK_OF_CODE, GROUPS, ORDERS, experiment_tracks
from tandem.chair_runtime.files import atomic_write
from tandem.chair_runtime.policy import ConfidenceOptions, FeatureOptions, load_model, save_model
from tandem.chair_runtime.policy.features import FEATURE_SETS, parse_sets
from tandem.chair_runtime.policy.gp import KERNELS
from tandem.chair_runtime.policy.training import Demonstration, demonstration, intervention_samples, train_policy
from tandem.chair_runtime.recording import read_session
from tandem.chair_runtime.samples import rmse_per_axis
from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.chair_runtime.sim.overrides import Overrides
from tandem.common.errors import InputError

DONE_FILE = "done.json"
STUDY_FILE = "study.json"
MODEL_FILE = "model.npz"
ROUND_SEED_BASE = 1000  # refinement sessions' seed indices: clear of the protocol's own sessions
SCALINGS: tuple[str, ...] = ("standardise", "none")
# The paper feeds raw features (ranges in m, normalised velocities and joystick) to an isotropic
# GP. Fitted on one lap, its length scale (≈ 0.5) makes it a memoriser: off the demonstrated
# states it reverts to the mean command (≈ 0.4 forward, no steering) and the HRI chair drives into
# the obstacles — no HRI lap completes. Per-feature standardisation (``tandem train --scaling
# standardise``) gives a length scale ≈ 2.7 in units of each feature's spread and HRI laps of
# ≈ 35 s, like the human's. It is the study's default; ``--scaling none`` is the paper-exact run.
DEFAULT_SCALING = "standardise"


@dataclass(frozen=True)
class SessionSpec:
    """One recorded run: ``name`` is the log's file stem, ``phase`` goes into SessionInfo."""

    name: str
    phase: str
    track: str
    laps: int
    assist: str  # none | human | learned
    feedback: str  # haptic | none
    seed: int
    supervised: bool = False  # a refinement round: the assistant supervises the policy and takes over

    @property
    def round(self) -> int | None:
        """The refinement round (1 …) of a supervised session, None otherwise."""
        return int(self.phase.removeprefix("round")) if self.phase.startswith("round") else None

    @property
    def experimental(self) -> bool:
        return self.phase.startswith("session")

    @property
    def session_index(self) -> int | None:
        """1 or 2 for the experimental sessions, None otherwise."""
        return int(self.phase.removeprefix("session")) if self.experimental else None


MODEL_OPTIONS: tuple[str, ...] = ("scaling", "every", "confidence", "features", "kernel")
"""The plan's fields that say how the one-shot model is built (what the report calls its options)."""


@dataclass(frozen=True)
class SubjectPlan:
    """One simulated subject: id, group (HHI | HRI), feedback order (H-NH | NH-H), study seed, and
    the input scaling of the model trained on the demonstration (see ``DEFAULT_SCALING``) and
    which of its samples it is fitted on (every k-th: ``tandem train --every``), and whether it
    scales its command down where its variance says the state was not demonstrated
    (``tandem train --confidence``); and whether every session drives with the laser safety layer
    (``tandem experiment --safety-layer on``; off in the paper). ``session_laps``: laps per
    experimental session on each track (figure-8, rectangle); None is the paper's 5 and 3.
    ``rounds``: an HRI subject's model is refined over that many rounds of supervised driving
    (one lap of each track, the assistant taking over where she would intervene, the model grown
    by her take-overs) before the experimental sessions; 0 is the paper. ``features`` and
    ``kernel``: the model's feature sets (``tandem train --features``) and kernel; the paper's
    set and one length-scale by default. ``overrides``: the simulated people's and the NIP's
    parameters changed for every session, as checked ``(key, value)`` pairs
    (``chair_runtime.sim.overrides``: a sweep's point); none is the study as designed."""

    subject: int
    group: str
    order: str
    study_seed: int
    scaling: str = DEFAULT_SCALING
    every: int = 1
    confidence: bool = False
    safety_layer: bool = False
    session_laps: tuple[int, ...] | None = None
    rounds: int = 0
    features: str = "paper"
    kernel: str = "isotropic"
    overrides: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "overrides", Overrides.of(self.overrides).values)  # JSON's [[k, v]] too
        if ",".join(parse_sets(self.features)) != self.features:
            raise InputError(f"features: must be feature sets in their order, e.g. {','.join(FEATURE_SETS)}; "
                             f"got {self.features!r}")
        if self.kernel not in KERNELS:
            raise InputError(f"kernel: must be one of {KERNELS}, got {self.kernel!r}")
        if isinstance(self.rounds, bool) or not isinstance(self.rounds, int) or self.rounds < 0:
            raise InputError(f"rounds: must be an integer >= 0, got {self.rounds!r}")
        if self.group not in GROUPS:
            raise InputError(f"group: must be one of {GROUPS}, got {self.group!r}")
        if self.scaling not in SCALINGS:
            raise InputError(f"scaling: must be one of {SCALINGS}, got {self.scaling!r}")
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise InputError(f"every: must be a positive integer, got {self.every!r}")
        if not isinstance(self.confidence, bool):
            raise InputError(f"confidence: must be true or false, got {self.confidence!r}")
        if not isinstance(self.safety_layer, bool):
            raise InputError(f"safety_layer: must be true or false, got {self.safety_layer!r}")
        if self.session_laps is not None:
            laps = tuple(self.session_laps)
            if (len(laps) != len(EXPERIMENT_TRACKS)
                    or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in laps)):
                raise InputError(f"session_laps: must be {len(EXPERIMENT_TRACKS)} positive lap counts "
                                 f"({', '.join(t for t, _ in EXPERIMENT_TRACKS)}), got {self.session_laps!r}")
            object.__setattr__(self, "session_laps", None if laps == tuple(n for _, n in EXPERIMENT_TRACKS) else laps)
        if self.order not in ORDERS:
            raise InputError(f"order: must be one of {ORDERS}, got {self.order!r}")

    def _seed(self, k: int) -> int:
        """Session k's noise seed: independent per (study seed, subject, session)."""
        return int(np.random.SeedSequence([self.study_seed, self.subject, k]).generate_state(1)[0])

    @property
    def feedback_order(self) -> tuple[str, str]:
        """SessionConfig.feedback of experimental sessions 1 and 2."""
        first, second = self.order.split("-")
        return FEEDBACK_OF_CODE[first], FEEDBACK_OF_CODE[second]

    @property
    def sessions(self) -> tuple[SessionSpec, ...]:
        specs = [
            ("practice_rectangle", "practice", "rectangle", 1, "none", "haptic"),
            ("practice_figure8", "practice", "figure8", 1, "none", "haptic"),
            ("demonstration", "demonstration", "figure8", 1, "human", "haptic"),
        ]
        assist = "human" if self.group == "HHI" else "learned"
        for k, feedback in enumerate(self.feedback_order, start=1):
            specs += [(f"session{k}_{track}", f"session{k}", track, laps, assist, feedback)
                      for track, laps in experiment_tracks(self.session_laps)]
        out = [SessionSpec(*s, seed=self._seed(i)) for i, s in enumerate(specs)]
        if self.group == "HRI" and self.rounds:  # after the demonstration; seeds of their own, so the
            rounds = [(f"round{r}_{track}", f"round{r}", track, 1, "learned", "haptic")  # sessions keep theirs
                      for r in range(1, self.rounds + 1) for track, _ in EXPERIMENT_TRACKS]
            out[3:3] = [SessionSpec(*s, seed=self._seed(ROUND_SEED_BASE + j), supervised=True)
                        for j, s in enumerate(rounds)]
        return tuple(out)

    @property
    def total_laps(self) -> int:
        return sum(s.laps for s in self.sessions)


def plan_study(n_subjects: int, seed: int, *, scaling: str = DEFAULT_SCALING, every: int = 1,
               confidence: bool = False, safety_layer: bool = False,
               session_laps: tuple[int, ...] | None = None, rounds: int = 0, features: str = "paper",
               kernel: str = "isotropic", overrides: Mapping[str, float] | None = None) -> list[SubjectPlan]:
    """Balanced random assignment of subjects 0 … n−1 to the four group × order cells."""
    if n_subjects < 4 or n_subjects % 4:
        raise InputError(f"--subjects: must be a positive multiple of 4 (2 groups × 2 orders), got {n_subjects}")
    if seed < 0:
        raise InputError(f"--seed: must be >= 0, got {seed}")
    cells = [(g, o) for o in ORDERS for g in GROUPS] * (n_subjects // 4)
    perm = np.random.default_rng([seed, 0x5747]).permutation(n_subjects)
    return [SubjectPlan(subject=i, group=cells[perm[i]][0], order=cells[perm[i]][1], study_seed=seed,
                        scaling=scaling, every=every, confidence=confidence, safety_layer=safety_layer,
                        session_laps=session_laps, rounds=rounds, features=features, kernel=kernel,
                        overrides=tuple((overrides or {}).items()))
            for i in range(n_subjects)]


def subject_dir(root: Path, subject: int) -> Path:
    return Path(root) / "subjects" / f"{subject:02d}"


def write_json_atomic(path: Path, data: object) -> None:
    """Write JSON so a reader (or a resumed run) sees the whole file or none of it."""
    text = json.dumps(data, indent=1, allow_nan=True) + "\n"
    atomic_write(path, lambda stream: stream.write(text.encode()))


def load_done(root: Path, subject: int) -> dict | None:
    path = subject_dir(root, subject) / DONE_FILE
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: unreadable ({exc}); delete it to redo the subject") from None


def rescore_if_stale(plan: SubjectPlan, root: Path, record: dict) -> dict:
    """A finished subject scored by an older tandem (a lap-table or model-evaluation column
    missing) is scored again from its session logs and model, and its done.json rewritten; the
    driving is not redone."""
    rows = record.get("laps") or [{}]
    evals = record.get("model_eval") or []
    if all(set(laps_columns()) <= set(row) for row in rows) and all(set(EVAL_COLUMNS) <= set(row) for row in evals):
        return record
    d = subject_dir(root, plan.subject)
    try:
        record["laps"], record["model_eval"] = subject_results(plan, d, load_model(d / MODEL_FILE))
    except (OSError, InputError) as exc:
        raise InputError(f"{d / DONE_FILE}: from an older tandem and cannot be re-scored ({exc}); "
                         "delete it to redo the subject") from None
    write_json_atomic(d / DONE_FILE, plain_json(record))
    return record


def plan_defaults() -> dict[str, object]:
    """SubjectPlan's optional fields and their defaults: what a plan written before a field
    existed ran with."""
    return {f.name: f.default for f in fields(SubjectPlan) if f.default is not MISSING}


def _with_defaults(study: object) -> object:
    """A study.json read back, each subject completed with ``plan_defaults``: a study written
    before a plan field existed is still itself."""
    if not isinstance(study, dict) or not isinstance(study.get("subjects"), list):
        return study
    defaults = json.loads(json.dumps(plan_defaults()))  # as they read back: () is []
    return {**study, "subjects": [{**defaults, **s} if isinstance(s, dict) else s for s in study["subjects"]]}


def prepare_root(root: Path, plans: Sequence[SubjectPlan]) -> None:
    """Create ``root`` or check that it holds this very study (same subjects, seed, assignment)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    study = json.loads(json.dumps({"subjects": [asdict(p) for p in plans]}))  # as it reads back
    path = root / STUDY_FILE
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: unreadable ({exc})") from None
        if _with_defaults(old) != study:
            raise InputError(f"--out {root}: holds a different study (other --subjects, --seed or model "
                             "options); use a new directory")
    else:
        write_json_atomic(path, study)


# ------------------------------------------------------------------------------------------
# Running one subject
# ------------------------------------------------------------------------------------------
def run_subject(plan: SubjectPlan, root: Path, *, on_laps: Callable[[int], None] | None = None) -> dict:
    """Drive every session of ``plan``, train the model, score the laps, then write done.json.

    A partly filled subject directory is an interrupted run: it is wiped first. ``on_laps(n)``
    is told how many planned laps each session has used up (driven, timed out or abandoned).
    """
    wall0 = time.perf_counter()
    d = subject_dir(root, plan.subject)
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    policy, fit_s = None, 0.0
    options = FeatureOptions(scaling=plan.scaling, sets=parse_sets(plan.features))
    runs: list[dict] = []
    rounds: list[dict] = []
    sessions = plan.sessions
    for i, spec in enumerate(sessions):
        path = d / f"{spec.name}.mcap"
        learned = spec.assist == "learned"
        model = d / (round_model_file(spec.round - 1) if spec.supervised else MODEL_FILE)
        config = SessionConfig(
            track=spec.track, laps=spec.laps, assist=spec.assist, feedback=spec.feedback, subject=plan.subject,
            assistant_id=ASSISTANT_ID, seed=spec.seed, phase=spec.phase,
            model_path=str(model) if learned else None, safety_layer=plan.safety_layer, supervised=spec.supervised,
            overrides=Overrides(plan.overrides),
        )
        result = run_session(config, out=path, policy=policy if learned else None)
        runs.append({
            "name": spec.name, "phase": spec.phase, "track": spec.track, "planned_laps": spec.laps,
            "laps": len(result.laps), "completed": result.completed, "sim_time_s": result.sim_time_s,
            "wall_time_s": result.wall_time_s, "collisions": result.collisions,
        })
        if on_laps is not None:
            on_laps(spec.laps)
        if spec.phase == "demonstration":
            t0 = time.perf_counter()
            policy = train_policy(demonstration([read_session(path)], options, every=plan.every),
                                  feature_options=options, confidence=ConfidenceOptions(enabled=plan.confidence),
                                  kernel=plan.kernel)
            fit_s = time.perf_counter() - t0
            save_model(d / MODEL_FILE, policy)
            if plan.rounds and plan.group == "HRI":
                save_model(d / round_model_file(0), policy)
        last_of_round = spec.supervised and (i + 1 == len(sessions) or sessions[i + 1].phase != spec.phase)
        if last_of_round:
            done_round = [(s, r) for s, r in zip(sessions[:i + 1], runs) if s.phase == spec.phase]
            policy, record = refine_round(policy, [d / f"{s.name}.mcap" for s, _ in done_round],
                                          [r for _, r in done_round], options=options, every=plan.every)
            rounds.append({"round": spec.round, **record})
            save_model(d / round_model_file(spec.round), policy)
            save_model(d / MODEL_FILE, policy)  # what the experimental sessions drive with
    laps, model_eval = subject_results(plan, d, policy)
    done = {
        "plan": asdict(plan),
        "sessions": runs,
        "rounds": rounds,
        "laps": laps,
        "model_eval": model_eval,
        "model": {"n_samples": int(policy.gp.X_train_.shape[0]), "length_scale": policy.gp.length_scale_,
                  "signal_variance": policy.gp.signal_variance_, "noise_variance": policy.gp.noise_variance_,
                  "fit_time_s": fit_s},
        "wall_time_s": time.perf_counter() - wall0,
    }
    write_json_atomic(d / DONE_FILE, plain_json(done))
    return done


def round_model_file(r: int) -> str:
    """The model an HRI subject drove round r + 1 with (0: the demonstration's)."""
    return f"model_round{r}.npz"


def refine_round(policy, paths: Sequence[Path], runs: Sequence[dict], *, options: FeatureOptions,
                 every: int = 1) -> tuple[object, dict]:
    """One round of learning from interventions: what the round's supervised sessions (``paths``,
    their ``runs`` records) say of the model that drove them, and that model grown by their
    take-overs (``train_policy``: its prior kept, conditioned on them; unchanged without any).

    The record: the share of ticks she held HIP₂, her take-overs, collisions, time-outs (sessions
    not completed), mean clearance and lap time of completed laps, the driving model's RMSE
    against what she did while she held HIP₂ (None without a take-over), and the rows of the
    model after the round."""
    logs = [read_session(p) for p in paths]
    found = [intervention_samples(log, options) for log in logs]
    ticks = sum(len(log.haptics["t"]) for log in logs)
    held = sum(f.rows.size for f in found)
    features = np.concatenate([f.features for f in found])
    commands = np.concatenate([f.commands for f in found])
    rmse = rmse_per_axis(policy.predict(features), commands) if held else (None, None)
    laps = [lap for log in logs for lap in session_metrics(log)]
    record = {
        "takeover_share": held / max(ticks, 1),
        "takeovers": sum(len(f.segments) for f in found),
        "collisions": int(sum(r["collisions"] for r in runs)),
        "timeouts": sum(1 for r in runs if not r["completed"]),
        "proximity_m": float(np.mean([m.proximity_m for m in laps])) if laps else float("nan"),
        "lap_time_s": float(np.mean([m.lap_time_s for m in laps])) if laps else float("nan"),
        "rmse_linear": None if rmse[0] is None else float(rmse[0]),
        "rmse_angular": None if rmse[1] is None else float(rmse[1]),
    }
    if held:
        policy = train_policy(Demonstration.of_interventions(found, every=every), feature_options=options, base=policy)
    record["n_samples"] = int(policy.gp.X_train_.shape[0])
    return policy, record


def plain_json(obj: object, *, finite_only: bool = False) -> object:
    """numpy scalars and arrays → plain Python, keys → str, for json.dump. ``finite_only`` turns
    NaN and ±inf into None (strict JSON for summary.json); done.json keeps them, so a resumed
    study reads back exactly the metrics it wrote."""
    if isinstance(obj, dict):
        return {str(k): plain_json(v, finite_only=finite_only) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [plain_json(v, finite_only=finite_only) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if finite_only and isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# ------------------------------------------------------------------------------------------
# Running the study
# ------------------------------------------------------------------------------------------
_QUEUE = None  # the worker's end of the progress queue (set by _init_worker)
_BLAS_LIMIT = None  # keeps threadpoolctl's limit alive for the worker's lifetime


def _init_worker(queue) -> None:
    """One BLAS thread per worker: two processes on two cores must not oversubscribe them.

    threadpoolctl limits only the libraries already loaded, and scipy brings its own OpenBLAS
    when first imported: the environment covers libraries loaded later, and this module's
    import of scipy.linalg has loaded scipy's already. (Without both, the first GP fit of a
    worker ran ~8× slower.)
    """
    global _QUEUE, _BLAS_LIMIT
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    _QUEUE = queue
    _BLAS_LIMIT = threadpool_limits(limits=1)


AfterSubject = Callable[[SubjectPlan, Path], None]
"""Run in a subject's worker once it is done (e.g. its learnability ceiling, into its cache)."""


def _worker(plan: SubjectPlan, root: str, then: AfterSubject | None = None,
            on_laps: Callable[[int], None] | None = None) -> dict:
    """One subject wherever it runs: in this process, a local pool's process (its laps reported
    on the progress queue) or a Dask worker; one BLAS thread each, so that a result does not
    depend on where it was computed. ``then(plan, root)`` follows, in the same worker."""
    with threadpool_limits(limits=1):
        record = run_subject(plan, Path(root), on_laps=on_laps or (_QUEUE.put if _QUEUE is not None else None))
        if then is not None:
            then(plan, Path(root))
    return record


def _completed(tasks: Sequence[tuple[SubjectPlan, Path]], *, jobs: int, scheduler: str | None,
               then: AfterSubject | None, on_laps: Callable[[int], None]) -> Iterator[tuple[int, dict]]:
    """(index into ``tasks``, done record) of each subject as it finishes: in this process, in
    ``jobs`` local processes, or on the Dask cluster at ``scheduler``."""
    if scheduler is not None:
        from tandem.analysis.study.cluster import run_on_cluster

        yield from run_on_cluster(scheduler, _worker, [(plan, str(root), then) for plan, root in tasks],
                                  shared=sorted({str(root / STUDY_FILE) for _, root in tasks}),
                                  laps=[plan.total_laps for plan, _ in tasks], on_laps=on_laps)
    elif jobs == 1 or len(tasks) <= 1:
        for i, (plan, root) in enumerate(tasks):
            yield i, _worker(plan, str(root), then, on_laps)
    else:
        ctx = mp.get_context("fork")
        queue = ctx.Queue()
        with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(queue,)) as pool:
            pending = {pool.submit(_worker, plan, str(root), then): i for i, (plan, root) in enumerate(tasks)}
            while pending:
                finished, _ = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                while not queue.empty():
                    on_laps(queue.get())
                for fut in finished:
                    yield pending.pop(fut), fut.result()


def run_studies(
    studies: Sequence[tuple[Sequence[SubjectPlan], Path]], *, jobs: int = 1, scheduler: str | None = None,
    then: AfterSubject | None = None, progress: bool = True,
) -> list[tuple[list[dict], list[int]]]:
    """Run every unfinished subject of every study (one study, or a sweep's points, all in one
    queue so that no process waits for a point to finish): in this process, ``jobs`` in parallel
    processes, or on the Dask cluster at ``scheduler``, each followed in its worker by ``then``.
    Per study: all done records in subject order, and the ids of the subjects computed in this
    call."""
    if jobs < 1:
        raise InputError(f"--jobs: must be at least 1, got {jobs}")
    roots = [Path(root).absolute() for _, root in studies]  # a cluster's workers have other working directories
    for (plans, _), root in zip(studies, roots):
        prepare_root(root, plans)
    done = [{p.subject: rescore_if_stale(p, root, rec) for p in plans if (rec := load_done(root, p.subject)) is not None}
            for (plans, _), root in zip(studies, roots)]
    todo = [(k, p) for k, (plans, _) in enumerate(studies) for p in plans if p.subject not in done[k]]
    disable = None if progress else True
    subjects_bar = tqdm(total=sum(len(plans) for plans, _ in studies), initial=sum(map(len, done)), desc="subjects",
                        unit="subj", position=0, disable=disable)
    laps_bar = tqdm(total=sum(p.total_laps for _, p in todo), desc="laps", unit="lap", position=1, leave=False,
                    disable=disable)
    try:
        for i, record in _completed([(p, roots[k]) for k, p in todo], jobs=jobs, scheduler=scheduler, then=then,
                                    on_laps=laps_bar.update):
            k, plan = todo[i]
            done[k][plan.subject] = record
            subjects_bar.update(1)
    finally:
        laps_bar.close()
        subjects_bar.close()
    return [([done[k][p.subject] for p in plans], [p.subject for j, p in todo if j == k])
            for k, (plans, _) in enumerate(studies)]


def run_study(
    plans: Sequence[SubjectPlan], root: Path, *, jobs: int = 1, scheduler: str | None = None, progress: bool = True,
) -> tuple[list[dict], list[int]]:
    """Run every unfinished subject (``jobs`` in parallel processes, or on the Dask cluster at
    ``scheduler``); return all done records in subject order, and the ids of the subjects
    computed in this call."""
    return run_studies([(plans, root)], jobs=jobs, scheduler=scheduler, progress=progress)[0]
