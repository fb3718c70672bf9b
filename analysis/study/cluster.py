"""Subjects on a Dask distributed cluster (``tandem experiment --scheduler tcp://HOST:8786``).

The cluster runs the very function the local process pool runs, one subject a task, and each
worker writes the subject's logs, model and ``done.json`` into the study directory itself, as a
local worker does. So the study directory must be on a filesystem every worker mounts at the same
path (NFS, a cluster's shared home): a subject's logs are megabytes, the re-analysis, the ceiling
and a resumed run read them from there, and ``done.json`` written last by the subject's own
worker keeps resuming exactly as it is locally. What comes back to this process is only the done
record. Before anything is submitted every worker is asked whether it sees the study's
``study.json`` files and runs this tandem version: a one-line error otherwise.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from tandem.common.errors import InputError
from tandem.common.extras import require
from tandem.common.version import __version__

CONNECT_TIMEOUT_S = 20.0
WORKERS_TIMEOUT_S = 60.0


def _worker_view(files: Sequence[str]) -> dict:
    """Run on each worker: its tandem version, and which of ``files`` it cannot see."""
    from tandem.common.version import __version__ as version

    return {"version": version, "missing": [f for f in files if not Path(f).is_file()]}


def check_workers(client, address: str, files: Sequence[str]) -> int:
    """The number of workers, each checked to run this tandem and to see ``files``."""
    try:
        client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
    except TimeoutError:
        raise InputError(f"--scheduler {address}: no worker joined within {WORKERS_TIMEOUT_S:.0f} s "
                         f"(start one with: dask worker {address} --nthreads 1)") from None
    views = client.run(_worker_view, list(files))
    for address, view in sorted(views.items()):
        if view["version"] != __version__:
            raise InputError(f"--scheduler: worker {address} runs tandem {view['version']}, this is {__version__}: "
                             "install the same version on every worker")
        if view["missing"]:
            raise InputError(f"--scheduler: worker {address} cannot see {view['missing'][0]}: the study directory "
                             "must be on a filesystem shared by the workers, at the same path")
    return len(views)


def run_on_cluster(address: str, function: Callable[..., dict], args: Sequence[tuple], *, shared: Sequence[str],
                   laps: Sequence[int], on_laps: Callable[[int], None]) -> Iterator[tuple[int, dict]]:
    """``function(*args[i])`` for every i on the cluster at ``address``; yield (i, its result) as
    each finishes, telling ``on_laps`` a task's ``laps[i]`` then (a worker streams no progress).
    ``shared``: files every worker must see first (the studies' ``study.json``)."""
    require("cluster", purpose="tandem experiment --scheduler")
    from distributed import Client, as_completed

    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {address}: cannot connect ({' '.join(str(exc).split())[:200]})") from None
    with client:
        check_workers(client, address, shared)
        futures = {client.submit(function, *a, pure=False): i for i, a in enumerate(args)}
        try:
            for future in as_completed(futures, loop=client.loop):
                i = futures[future]
                result = future.result()  # a worker's exception is raised here, as the pool's is
                on_laps(laps[i])
                yield i, result
        finally:
            client.cancel(list(futures))  # an interrupted run leaves no queued subject behind
