"""The learnability ceiling of each HHI subject (``tandem experiment --ceiling``).

For every subject assisted by the simulated human, ``tandem learnability`` on its two figure-8
experimental sessions: how far any learner of the 20-D feature gets, trained in-distribution.
The report's RMSE finding then says whether the paper's bound was reachable on this data at all.
Each subject's result is cached beside its logs (a finished subject's logs never change), with a
version so that a changed measurement is not read from an old cache. A subject driven in this run
is measured in its own worker right after (``after_subject``: local processes or a Dask cluster
share the work), a resumed one here; one thread either way (two OpenMP threads on a loaded
2-core machine took 190 s a subject instead of 8), so the numbers do not depend on where.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from threadpoolctl import threadpool_limits
from tqdm import tqdm

from tandem.analysis.study.protocol import SubjectPlan, subject_dir, write_json_atomic
from tandem.chair_runtime.policy.training import learnability
from tandem.chair_runtime.recording import read_session

SESSIONS: tuple[str, ...] = ("session1_figure8", "session2_figure8")
CACHE = "learnability.json"
CACHE_VERSION = 1  # bump when chair_runtime.policy.learnability changes what it computes


def subject_ceiling(directory: Path) -> dict:
    """``Learnability.as_dict()`` of one subject's figure-8 sessions, from the cache if there."""
    cache = directory / CACHE
    if cache.exists():
        cached = json.loads(cache.read_text())
        if cached.pop("cache_version", None) == CACHE_VERSION:
            return cached
    import sklearn.ensemble  # noqa: F401  (its OpenMP loaded, so threadpool_limits reaches it)

    with threadpool_limits(limits=1):
        result = learnability([read_session(directory / f"{name}.mcap") for name in SESSIONS]).as_dict()
    write_json_atomic(cache, {"cache_version": CACHE_VERSION, **result})
    return result


def after_subject(plan: SubjectPlan, root: Path) -> None:
    """In a subject's worker once it drove: an HHI subject's ceiling, into its cache."""
    if plan.group == "HHI":
        subject_ceiling(subject_dir(root, plan.subject))


def study_ceilings(root: Path, records: Sequence[Mapping], *, progress: bool = True) -> list[dict]:
    """One row per HHI subject: ``subject`` and the learnability numbers, in subject order."""
    hhi = [r["plan"]["subject"] for r in records if r["plan"]["group"] == "HHI"]
    rows = []
    for subject in tqdm(hhi, desc="ceiling", unit="subject", file=sys.stderr, disable=None if progress else True):
        rows.append({"subject": subject, **subject_ceiling(subject_dir(Path(root), subject))})
    return rows
