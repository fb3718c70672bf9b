"""The chair runtime's 1 kHz haptic loop: period error with everything running, beside a bare loop.

Peer: the same deadline loop (``run_periodic``) with an empty step, alone in this process. Ours:
the haptic loop of a full simulated chair runtime (physics, lasers, AMCL when available, camera,
state publishing) with a console connected from another process (``tandem console``), measured
after the console is up. Period error is |Δt − 1 ms| between successive wake-ups. Also: the state
rate a console sees (a subscriber in this process), against the nominal 20 Hz.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from chair_runtime.runtime import ChairRuntime, PeriodStats, RuntimeConfig, run_periodic
from chair_runtime.session import HAPTIC_DT, SessionConfig
from chair_runtime.transport import ConsoleLink, Latest, TransportConfig, free_tcp_port
from console.benchmarks import BenchResult
from webui.live_sim import SWITCH_INTERVAL_S


def bare_loop(seconds: float) -> PeriodStats:
    stats, stop = PeriodStats(HAPTIC_DT, window=int(seconds / HAPTIC_DT) + 10), threading.Event()
    th = threading.Thread(target=run_periodic, args=(HAPTIC_DT, lambda _: None, stop, stats))
    th.start()
    time.sleep(seconds)
    stop.set()
    th.join()
    return stats


def _first_lines(proc: subprocess.Popen, n: int):
    """Lines of the child's stdout until it announces itself (or ``n`` lines, or EOF)."""
    for _ in range(n):
        line = proc.stdout.readline() if proc.stdout else ""
        if not line:
            return
        yield line
        if "console for chair" in line:
            return


def runtime_loop(seconds: float) -> tuple[PeriodStats, float, bool]:
    """(haptic stats over the window, state rate seen by a subscriber, console process was up)."""
    zport, wport = free_tcp_port(), free_tcp_port()
    config = RuntimeConfig(session=SessionConfig(laps=1_000_000), camera=True, recordings_dir="/tmp")
    with ChairRuntime(config, TransportConfig.loopback("bench", listen_port=zport)) as chair:
        console = subprocess.Popen(
            [sys.executable, "-m", "console", "console", "--connect", f"tcp/127.0.0.1:{zport}", "--chair-id", "bench",
             "--port", str(wport), "--duration", str(seconds + 30)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            up = any("console for chair" in line for line in _first_lines(console, 40))
            with ConsoleLink(TransportConfig.loopback("bench", connect_port=zport)) as watcher:
                state: Latest = Latest()
                watcher.subscribe("state", state)
                stats = chair.haptic_stats
                stats.reset()
                n0, t0 = state.count, time.perf_counter()
                time.sleep(seconds)
                rate = (state.count - n0) / (time.perf_counter() - t0)
        finally:
            console.terminate()
            console.wait(timeout=10)
    return stats, rate, up


def run(*, quick: bool) -> list[BenchResult]:
    seconds = 3.0 if quick else 15.0
    previous = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        peer = bare_loop(seconds)
        ours, rate, console_up = runtime_loop(seconds)
    finally:
        sys.setswitchinterval(previous)
    (p50, p99), (b50, b99) = ours.percentiles(), peer.percentiles()
    note = ("console connected from another process" if console_up else "console failed to start: runtime alone")
    note += f"; {ours.overruns} skipped deadlines of {ours.ticks + ours.overruns}"
    return [
        BenchResult("runtime: 1 kHz loop period error p50", p50 * 1e3, b50 * 1e3, "ms",
                    peer_name="bare time.sleep deadline loop", note=note),
        BenchResult("runtime: 1 kHz loop period error p99", p99 * 1e3, b99 * 1e3, "ms",
                    peer_name="bare time.sleep deadline loop", note="target ≤ 0.5 ms"),
        BenchResult("runtime: state rate seen by a console", rate, 20.0, "Hz", better="higher",
                    peer_name="nominal control rate"),
    ]


if __name__ == "__main__":
    for r in run(quick="--quick" in sys.argv):
        print(r.as_dict())
