"""Test-wide settings, and how the suite runs on two pytest-xdist workers (``-n 2 --dist loadgroup``).

Tests that run in real time — the 1 kHz haptic process (``SCHED_FIFO``, pinned to the last CPU),
Zenoh on loopback, headless chromium, CLIs killed or polled on a wall clock — form one xdist
group, ``realtime``: they run one after another on one worker, never two at once, as they did
when the suite was serial. The other worker runs everything else (pure computation, and the
simulated study of ``test_experiment.py`` in its own group, so that its module fixture is built
once), at a lower CPU priority while it can raise it back (root, as on the CI machines): when
both want the CPU, the real-time test gets it, as it did alone. No test's assertions depend on
this; it only keeps a computation on the other core from starving a real-time loop.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits

# Test files whose tests run in real time (see the module docstring): one xdist group.
REALTIME_FILES = frozenset({
    "test_bench_cli.py",  # tandem bench: the 1 kHz loop, Zenoh round trips, the runtime
    "test_console.py",  # a chair runtime, the console over Zenoh, chromium
    "test_console_switch.py",  # two chairs through a router, the console
    "test_crash_logs.py",  # recorders killed, terminated and interrupted on a wall clock
    "test_demo_devices.py",  # tandem demo with fake gamepads
    "test_demo_laps.py",  # tandem demo in a subprocess, chromium
    "test_devices.py",  # device publishers over Zenoh
    "test_faults.py",  # a chair and its devices in processes of their own, killed and timed
    "test_haptic_process.py",  # the 1 kHz process itself
    "test_lockstep.py",  # chair runtimes with Zenoh services
    "test_many_chairs.py",  # several chair runtimes through a router
    "test_ros2.py",  # Zenoh on loopback
    "test_ros2_runtime.py",  # chair runtimes on a ROS 2 bridge over Zenoh
    "test_runtime.py",  # chair runtimes
    "test_screenshot.py",  # chromium
    "test_transport.py",  # Zenoh on loopback
})
REALTIME = "realtime"
NICE = 10  # the non-real-time worker's priority offset while a real-time test may be running


FIRST = ("test_experiment.py",)  # the longest file after the real-time group: started at once on the other worker


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every test gets an xdist group: ``realtime`` for the real-time files, else its file's name
    (a file runs on one worker, so its module fixtures are built once). Under xdist the real-time
    group is queued first and the study next (``--no-loadscope-reorder`` keeps this order), so the
    two longest units start at once on the two workers and the short files fill in after."""
    for item in items:
        name = Path(str(item.path)).name
        item.add_marker(pytest.mark.xdist_group(REALTIME if name in REALTIME_FILES else name))
    if os.environ.get("PYTEST_XDIST_WORKER") is not None:
        def rank(item: pytest.Item) -> int:
            name = Path(str(item.path)).name
            return 0 if name in REALTIME_FILES else 1 if name in FIRST else 2

        items.sort(key=rank)  # stable: each file keeps its order


def _is_realtime(item: pytest.Item) -> bool:
    return Path(str(item.path)).name in REALTIME_FILES


def _can_renice() -> bool:
    """Raising the priority back needs root (CAP_SYS_NICE); without it the worker stays as it is."""
    return hasattr(os, "setpriority") and os.geteuid() == 0


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    """Under xdist, a test outside the real-time group runs (setup, call, teardown, and the
    processes it starts) at nice +NICE, and the worker returns to its priority after it."""
    lower = (os.environ.get("PYTEST_XDIST_WORKER") is not None and not _is_realtime(item) and _can_renice())
    if lower:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, before + NICE)
    try:
        yield
    finally:
        if lower:
            os.setpriority(os.PRIO_PROCESS, 0, before)


@pytest.fixture(autouse=True, scope="session")
def _one_blas_thread():
    """One BLAS thread: on a 2-core shared machine OpenBLAS threads slow small solves 10–100×."""
    with threadpool_limits(limits=1):
        yield
