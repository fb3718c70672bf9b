"""The chair runtime's 1 kHz haptic loop: period error with everything running, beside a bare loop.

Peer: the same deadline loop (``run_periodic``, plain sleep) with an empty step, alone in this
process. Ours: the haptic loop of a full simulated chair runtime (physics, lasers, AMCL when
available, camera, state publishing) — which runs in its own process (``chair_runtime.haptic_process``:
sleep + spin, pinned, SCHED_FIFO when granted) — with a console connected from another process
(``tandem console``), measured after the console is up. Period error is |Δt − 1 ms| between
successive wake-ups. Also: the state rate a console sees (a subscriber in this process), against the
nominal 20 Hz. The notes carry the 1-minute load average: other work on the machine moves the numbers.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

from chair_runtime.haptic_process import HapticProcessConfig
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


@dataclass(frozen=True)
class LoopRun:
    """What one runtime run measured (read before the runtime closes its shared memory)."""

    p50: float
    p99: float
    ticks: int
    overruns: int
    state_rate: float
    console_up: bool
    scheduling: str
    cpu_share: float  # of one core, used by the haptic process over the window (NaN off Linux)


def cpu_seconds(pid: int | None) -> float:
    """User + system CPU time of a live process, from /proc (NaN when unavailable)."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except (OSError, IndexError, TypeError):
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def runtime_loop(seconds: float, haptic: HapticProcessConfig | None = None) -> LoopRun:
    """The haptic loop's period error over ``seconds`` with a console connected (``haptic``: how
    the loop's process is scheduled, the default when None)."""
    zport, wport = free_tcp_port(), free_tcp_port()
    config = RuntimeConfig(session=SessionConfig(laps=1_000_000), camera=True, recordings_dir="/tmp",
                           haptic_process=haptic if haptic is not None else HapticProcessConfig())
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
                n0, t0, c0 = state.count, time.perf_counter(), cpu_seconds(chair.haptic_pid)
                time.sleep(seconds)
                elapsed = time.perf_counter() - t0
                rate = (state.count - n0) / elapsed
                cpu = (cpu_seconds(chair.haptic_pid) - c0) / elapsed
                p50, p99 = stats.percentiles()
                c = chair.health().counters
                sched = (("SCHED_FIFO" if c.get("haptic_fifo") else f"nice {c.get('haptic_nice')}")
                         + (f", pinned to CPU {c['haptic_cpu']}" if c.get("haptic_cpu", -1) >= 0 else ", not pinned"))
                run = LoopRun(p50, p99, stats.ticks, stats.overruns, rate, up, sched, cpu)
        finally:
            console.terminate()
            console.wait(timeout=10)
    return run


def run(*, quick: bool) -> list[BenchResult]:
    seconds = 3.0 if quick else 15.0
    previous = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        load = os.getloadavg()[0]
        peer = bare_loop(seconds)
        ours = runtime_loop(seconds)
        load = max(load, os.getloadavg()[0])
    finally:
        sys.setswitchinterval(previous)
    b50, b99 = peer.percentiles()
    note = ("console connected from another process" if ours.console_up else "console failed to start: runtime alone")
    note += (f"; {ours.overruns} skipped deadlines of {ours.ticks + ours.overruns} (gaps are not periods: read"
             f" with the errors); {ours.scheduling}; haptic process uses {ours.cpu_share:.0%} of a core")
    where = f"load average {load:.1f} on {os.cpu_count()} CPUs"
    return [
        BenchResult("runtime: 1 kHz loop period error p50", ours.p50 * 1e3, b50 * 1e3, "ms",
                    peer_name="bare time.sleep deadline loop", note=f"{note}; {where}"),
        BenchResult("runtime: 1 kHz loop period error p99", ours.p99 * 1e3, b99 * 1e3, "ms",
                    peer_name="bare time.sleep deadline loop", note=f"target ≤ 0.5 ms; {where}"),
        BenchResult("runtime: state rate seen by a console", ours.state_rate, 20.0, "Hz", better="higher",
                    peer_name="nominal control rate"),
    ]


if __name__ == "__main__":
    for r in run(quick="--quick" in sys.argv):
        print(r.as_dict())
