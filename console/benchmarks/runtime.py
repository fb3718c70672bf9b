"""The chair runtime's 1 kHz haptic loop: period error with everything running, beside a bare loop.

Peer: the same deadline loop (``run_periodic``, plain sleep) with an empty step, alone in this
process. Ours: the haptic loop of a full simulated chair runtime (physics, lasers, AMCL when
available, camera, state publishing) — which runs in its own process (``chair_runtime.haptic_process``:
sleep + spin, pinned, SCHED_FIFO when granted) — with a console connected from another process
(``tandem console``), measured after the console is up. Period error is |Δt − 1 ms| between
successive wake-ups. Also: the state rate a console sees (a subscriber in this process), against a
bare 20 Hz deadline loop putting a payload of the same size on a loopback Zenoh link, measured the
same way right after. The notes carry the 1-minute load average: other work moves the numbers.

Joystick-to-chair latency: a console and a chair runtime in this process over Zenoh loopback; from
the pad being moved on the console (``JoystickPad.move``, what a drag in the page calls) to the
chair's 1 kHz loop handing the new HIP₂ to the negotiation (stamped by the chair, ``ChairRuntime.hip2_handed``): the
console's send, zenoh, the chair's intake and decode on arrival, and the write to the haptic
process's shared memory (its next 1 ms tick reads it). Peer: a
raw Zenoh put → subscriber callback on a loopback link between two sessions in the same process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import zenoh

from tandem.chair_runtime.haptic_process import HapticProcessConfig
from tandem.chair_runtime.periodic import SWITCH_INTERVAL_S, PeriodStats, run_periodic
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
from tandem.chair_runtime.protocol import encode
from tandem.chair_runtime.session import CONTROL_DT, HAPTIC_DT, SessionConfig
from tandem.chair_runtime.transport import ConsoleLink, Latest, TransportConfig, free_tcp_port
from tandem.console.benchmarks import BenchResult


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
    state_bytes: int  # size of the last state message on the wire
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
            [sys.executable, "-m", "tandem.console", "console", "--connect", f"tcp/127.0.0.1:{zport}", "--chair-id", "bench",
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
                last = state.get()
                size = len(encode(last)) if last is not None else 0
                run = LoopRun(p50, p99, stats.ticks, stats.overruns, rate, size, up, sched, cpu)
        finally:
            console.terminate()
            console.wait(timeout=10)
    return run


def _wait_for(done, timeout_s: float, poll_s: float = 1e-4) -> float:
    """perf_counter time at which ``done()`` first held (polled every ``poll_s``); NaN on timeout."""
    deadline = time.perf_counter() + timeout_s
    while time.perf_counter() < deadline:
        if done():
            return time.perf_counter()
        time.sleep(poll_s)
    return float("nan")


def joystick_latency(chair: ChairRuntime, app, trials: int) -> np.ndarray:
    """Seconds from ``app.pad.move(hip)`` to ``hip`` handed to the 1 kHz loop at ``chair``, one per
    trial (NaN: not seen within 1 s), on the chair's clock. ``app`` (a started
    ``webui.console_app.ConsoleApp``) must be the controlling assistant. The chair stamps the
    hand-over itself (``ChairRuntime.hip2_handed``) and this thread sleeps until it: a poll would
    take, every few µs, the GIL the chair's intake needs."""
    out = np.full(trials, np.nan)
    handed = chair.hip2_handed
    for i in range(trials):
        hip = np.array([0.2 + 0.6 * ((i * 0.37) % 1.0), 0.5 - 0.01 * (i % 50)])  # a new value each trial
        time.sleep(0.003 * (i % 7))  # spread the moves over the held pad's 20 ms repeat and the 1 ms tick
        n = handed.count
        t0 = chair.now()
        app.pad.move(hip)
        while (got := handed.wait(timeout_s=max(0.0, t0 + 1.0 - chair.now()), after=n)) is not None:
            if np.allclose(got[1], hip, atol=1e-9):
                out[i] = got[0] - t0
                break
            n = handed.count
    app.pad.release()
    return out


@contextmanager
def _zenoh_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two raw Zenoh sessions on a loopback link (the transport's own configuration)."""
    port = free_tcp_port()
    with TransportConfig.loopback("bench", listen_port=port).zenoh_config() as a_conf, \
            TransportConfig.loopback("bench", connect_port=port).zenoh_config() as b_conf:
        a, b = zenoh.open(a_conf), zenoh.open(b_conf)
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def zenoh_periodic_rate(seconds: float, *, rate_hz: float, payload_bytes: int) -> float:
    """Messages per second a subscriber sees from a bare ``rate_hz`` deadline loop of raw puts."""
    with _zenoh_pair() as (a, b):
        got: Latest = Latest()
        sub = a.declare_subscriber("tandem/bench/rate", lambda s: got(None))
        pub = b.declare_publisher("tandem/bench/rate")
        payload = b"x" * max(1, payload_bytes)
        _wait_for(lambda: (pub.put(payload) or True) and got.count > 0, 5.0, poll_s=0.01)
        stop = threading.Event()
        th = threading.Thread(target=run_periodic, args=(1.0 / rate_hz, lambda _: pub.put(payload), stop,
                                                          PeriodStats(1.0 / rate_hz)))
        n0, t0 = got.count, time.perf_counter()
        th.start()
        time.sleep(seconds)
        rate = (got.count - n0) / (time.perf_counter() - t0)
        stop.set()
        th.join()
        sub.undeclare()
    return rate


def zenoh_put_latency(trials: int) -> np.ndarray:
    """Seconds from a raw Zenoh put to its subscriber's callback, two sessions on a loopback link."""
    with _zenoh_pair() as (a, b):
        got: Latest = Latest()
        sub = a.declare_subscriber("tandem/bench/latency", lambda s: got((time.perf_counter(), bytes(s.payload))))
        pub = b.declare_publisher("tandem/bench/latency", congestion_control=zenoh.CongestionControl.BLOCK)
        _wait_for(lambda: (pub.put(b"warm-up") or True) and got.count > 0, 5.0, poll_s=0.01)
        out = np.full(trials, np.nan)
        payload = b"x" * 200  # the size of an AssistantInput
        for i in range(trials):
            n = got.count
            t0 = time.perf_counter()
            pub.put(payload)
            msg = got.wait(timeout_s=1.0, after=n)
            out[i] = msg[0] - t0 if msg is not None else np.nan
            time.sleep(0.002)
        sub.undeclare()
    return out


def joystick_run(trials: int) -> np.ndarray:
    """Start a simulated chair and a console (as assistant) on loopback, measure ``joystick_latency``."""
    from tandem.webui.console_app import ConsoleApp

    zport, wport = free_tcp_port(), free_tcp_port()
    config = RuntimeConfig(session=SessionConfig(laps=1_000_000), camera=False, localise=False, recordings_dir="/tmp")
    with ChairRuntime(config, TransportConfig.loopback("benchjoy", listen_port=zport)) as chair, \
            ConsoleApp(TransportConfig.loopback("benchjoy", connect_port=zport), port=wport, sender="bench",
                       connect_timeout_s=10.0) as app:
        app.take_over()
        return joystick_latency(chair, app, trials)


def run(*, quick: bool) -> list[BenchResult]:
    seconds = 3.0 if quick else 15.0
    previous = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    try:
        load = os.getloadavg()[0]
        peer = bare_loop(seconds)
        ours = runtime_loop(seconds)
        load = max(load, os.getloadavg()[0])
        trials = 50 if quick else 300
        joy, put = joystick_run(trials), zenoh_put_latency(trials)  # as `tandem chair` runs: same hand-over
    finally:
        sys.setswitchinterval(previous)
    b50, b99 = peer.percentiles()
    state_peer = zenoh_periodic_rate(seconds, rate_hz=1.0 / CONTROL_DT, payload_bytes=ours.state_bytes)
    lost = int(np.isnan(joy).sum())
    joy_note = (f"{trials} moves, {lost} not seen within 1 s; to the 1 kHz loop's input (its next tick, "
                "≤ 1 ms, reads it); console and chair in one process over Zenoh loopback; stamped by the chair "
                "(no poll); target p50 ≤ 2 ms, p99 ≤ 5 ms")
    j50, j99, z50, z99 = (float(np.nanpercentile(x, q)) * 1e3 for x in (joy, put) for q in (50, 99))
    note = ("console connected from another process" if ours.console_up else "console failed to start: runtime alone")
    note += (f"; {ours.overruns} skipped deadlines of {ours.ticks + ours.overruns} (gaps are not periods: read"
             f" with the errors); {ours.scheduling}; haptic process uses {ours.cpu_share:.0%} of a core")
    where = f"load average {load:.1f} on {os.cpu_count()} CPUs"
    return [
        BenchResult("runtime: 1 kHz loop period error p50", ours.p50 * 1e3, b50 * 1e3, "ms",
                    peer_name="bare time.sleep deadline loop", note=f"{note}; {where}"),
        BenchResult("runtime: 1 kHz loop period error p99", ours.p99 * 1e3, b99 * 1e3, "ms",
                    peer_name="bare time.sleep deadline loop", note=f"target ≤ 0.5 ms; {where}"),
        BenchResult("runtime: state rate seen by a console", ours.state_rate, state_peer, "Hz", better="higher",
                    peer_name=f"bare 20 Hz loop of raw zenoh puts ({ours.state_bytes} B), loopback",
                    note=f"{seconds:.0f} s each; {where}"),
        BenchResult("runtime: joystick-to-chair latency p50", j50, z50, "ms",
                    peer_name="raw zenoh put → subscriber, loopback", note=joy_note),
        BenchResult("runtime: joystick-to-chair latency p99", j99, z99, "ms",
                    peer_name="raw zenoh put → subscriber, loopback", note=f"{where}"),
    ]


if __name__ == "__main__":
    for r in run(quick="--quick" in sys.argv):
        print(r.as_dict())
