"""Fail-safe bounds measured from outside the chair: kill an input's process, time the stop.

A simulated chair (``tandem chair --sim --user-input network``) runs in a process of its own; the
user's device (100 Hz) and the remote assistant's (50 Hz, after a take-over) each run in another;
this process watches the chair's ``safety`` key, which the chair's 1 kHz loop sends the moment its
decision changes. One trial SIGKILLs a device at a random phase of its period and takes the time
from the kill to the arrival of ``chair_stopped`` (user) or ``assistant_released`` (assistant).
With ``load`` a fourth process floods the chair the whole time: 5 000 messages a second across the
command keys (garbage, a non-controller's valid inputs, inputs forging the user's name) and five payloads a second of
just under 4 MB on the user's key. Also checked: no state after the stop carries a non-zero
command (one chair I/O period of grace: the command is applied at 40 Hz), and the state rate a
console sees while all this runs.

Peer: the watchdog timeouts themselves (80 ms user, 150 ms assistant); the documented bounds are
100 ms and 200 ms.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tandem.chair_runtime.control import PHYSICS_DT
from tandem.chair_runtime.protocol import MAX_PAYLOAD_BYTES, ChairState, SafetyTransition, encode
from tandem.chair_runtime.transport import ConsoleLink, TransportConfig, free_tcp_port
from tandem.console.benchmarks import BenchResult

USER_STOP_BOUND_S = 0.100
ASSISTANT_RELEASE_BOUND_S = 0.200
FLOOD_PER_S = 5000
BIG_PER_S = 5
BIG_BYTES = MAX_PAYLOAD_BYTES - 64 * 1024
_CHAIR_ID = "faults"
ASSISTANT_SENDER = "faults-assistant"
USER_SENDER = "faults-user"  # the chair takes HIP1 from this sender only (--user-sender)
VOID = float("-inf")  # a trial whose device went silent before the kill
_DEVICE_RATE_HZ = {"user": 100.0, "assistant": 50.0}


@dataclass
class FaultRun:
    """Seconds from each kill to the chair's reaction, as this process saw it (NaN: not seen)."""

    user_stop_s: list[float] = field(default_factory=list)
    assistant_release_s: list[float] = field(default_factory=list)
    late_commands: int = 0  # states after a stop that still carried a non-zero command
    state_rate_hz: float = float("nan")  # steady: both devices driving, nothing started or killed
    published_rate_hz: float = float("nan")  # meanwhile by the states' seq over the chair's clock: what it sent
    chair_overruns: int = 0  # deadlines the chair's 40 Hz I/O loop missed meanwhile
    trials_rate_hz: float = float("nan")  # over the kill trials, a device process started for each
    steady_s: float = 10.0
    refused: int = 0  # payloads the chair refused or dropped unread (the flood, when there is one)
    void: int = 0  # trials run again: the device fell silent before it was killed
    load: bool = False


class _Watcher:
    """The observer: every safety transition and state with its arrival time here."""

    def __init__(self, link: ConsoleLink) -> None:
        self._cond = threading.Condition()
        self.transitions: list[tuple[float, SafetyTransition]] = []
        self.states: list[tuple[float, ChairState]] = []
        link.subscribe("safety", self._on_transition, stamped=True)
        link.subscribe("state", self._on_state, stamped=True)

    def _on_transition(self, msg: SafetyTransition, t: float) -> None:
        with self._cond:
            self.transitions.append((t, msg))
            self._cond.notify_all()

    def _on_state(self, msg: ChairState, t: float) -> None:
        with self._cond:
            self.states.append((t, msg))
            self._cond.notify_all()

    def wait_for(self, kind: str, *, after: float, timeout_s: float) -> tuple[float, SafetyTransition] | None:
        """The first ``kind`` transition that arrived after ``after`` (monotonic), or None."""
        def found() -> tuple[float, SafetyTransition] | None:
            return next(((t, m) for t, m in self.transitions if t > after and m.kind == kind), None)

        with self._cond:
            self._cond.wait_for(lambda: found() is not None, timeout=timeout_s)
            return found()

    def driven_by(self, role: str) -> bool:
        """The newest state says the chair runs on the ``role`` device: the user's keeps it moving,
        the assistant's is the controller and engaged."""
        with self._cond:
            if not self.states:
                return False
            h = self.states[-1][1].health
        if role == "user":
            return not h.chair_stopped
        return h.controller == ASSISTANT_SENDER and not h.assistant_released

    def last_before(self, kinds: tuple[str, str], t: float) -> str | None:
        """The newest of ``kinds`` that arrived before ``t`` (monotonic), or None."""
        with self._cond:
            return next((m.kind for at, m in reversed(self.transitions) if at < t and m.kind in kinds), None)

    def late_commands(self, stopped: SafetyTransition, until: float) -> int:
        """States stamped (chair clock) more than one I/O period after the stop, before ``until``
        (chair clock), that carry a non-zero command."""
        with self._cond:
            late = [m for _, m in self.states if stopped.t + PHYSICS_DT < m.t < until]
        return sum(1 for m in late if any(abs(c) > 0.0 for c in m.command))


# --- the processes -------------------------------------------------------------------------------


def _python(*args: str) -> list[str]:
    return [sys.executable, "-m", "tandem.console.benchmarks.faults", *args]


def _spawn(cmd: list[str], log: Path) -> subprocess.Popen:
    """Start ``cmd`` with its stderr in ``log``: a pipe nobody reads while it runs would fill and
    block a long-running chair."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log, "ab") as err:  # SIGINT as at a terminal: a rig started in the background ignores it
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err, env=env,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextmanager
def fault_rig(recordings: Path, *, load: bool) -> Iterator[tuple[int, _Watcher]]:
    """A simulated chair in its own process (and the flood, with ``load``), watched from here."""
    port = free_tcp_port()
    chair_log = recordings / "chair.stderr.txt"
    chair = _spawn([sys.executable, "-m", "tandem.console", "chair", "--sim", "--user-input", "network",
                    "--user-sender", USER_SENDER, "--chair-id", _CHAIR_ID, "--listen", f"tcp/127.0.0.1:{port}",
                    "--recordings", str(recordings), "--duration", "900"], chair_log)
    procs = [chair]
    try:
        with ConsoleLink(TransportConfig.loopback(_CHAIR_ID, connect_port=port)) as link:
            watcher = _Watcher(link)
            if not link.wait_for_chair(timeout_s=90.0):
                raise RuntimeError(f"fault rig: the chair did not come up: {_stderr(chair, chair_log)}")
            if load:
                procs.append(_spawn(_python("load", str(port)), recordings / "load.stderr.txt"))
            yield port, watcher
    finally:
        for proc in reversed(procs):
            _stop(proc)


def _stderr(proc: subprocess.Popen, log: Path) -> str:
    state = "still running" if proc.poll() is None else f"exit {proc.returncode}"
    return f"{state}: " + " ".join(log.read_text(errors="replace").split())[-400:]


def _kill_trial(port: int, watcher: _Watcher, role: str, rng: np.random.Generator,
                logs: Path) -> tuple[float, int]:
    """Start the ``role`` device, wait until the chair runs on it, kill it; (seconds to react, late)."""
    device_log = logs / f"{role}.stderr.txt"
    device = _spawn(_python("device", role, str(port)), device_log)
    try:
        deadline = time.monotonic() + 30.0
        while not watcher.driven_by(role):
            if time.monotonic() > deadline or device.poll() is not None:
                raise RuntimeError(f"fault rig: the {role} device never drove the chair: {_stderr(device, device_log)}")
            time.sleep(0.01)
        time.sleep(0.2 + rng.uniform(0.0, 1.0 / _DEVICE_RATE_HZ[role]))  # a random phase of its period
        t_kill = time.monotonic()
        device.kill()
        kind, back = ("chair_stopped", "chair_moving") if role == "user" else ("assistant_released", "assistant_engaged")
        time.sleep(0.01)  # a transition sent just before the kill is here by now (loopback)
        if watcher.last_before((kind, back), t_kill) == kind:
            return VOID, 0  # the device had already fallen silent (starved of CPU): no trial
        seen = watcher.wait_for(kind, after=t_kill, timeout_s=5.0)
        if seen is None:
            return float("nan"), 0
        time.sleep(0.3)  # states keep coming: none may carry a command after the stop
        late = watcher.late_commands(seen[1], until=seen[1].t + 0.3) if role == "user" else 0
        return seen[0] - t_kill, late
    finally:
        if device.poll() is None:
            device.kill()
        device.wait()


def _steady_rate(port: int, watcher: _Watcher, run: FaultRun, *, seconds: float, logs: Path) -> None:
    """The state rate with both devices driving and nothing started or killed (the flood on, with
    load): what a console sees, what the chair sent, and the deadlines its I/O loop missed."""
    devices = {role: _spawn(_python("device", role, str(port)), logs / f"steady-{role}.stderr.txt")
               for role in ("user", "assistant")}
    try:
        deadline = time.monotonic() + 30.0
        while not (watcher.driven_by("user") and watcher.driven_by("assistant")):
            if time.monotonic() > deadline:
                raise RuntimeError("fault rig: the devices never drove the chair together")
            time.sleep(0.05)
        time.sleep(1.0)  # settled
        n0, t0 = len(watcher.states), time.monotonic()
        time.sleep(seconds)
        n1, t1 = len(watcher.states), time.monotonic()
        first, last = watcher.states[n0][1], watcher.states[n1 - 1][1]
        run.state_rate_hz = (n1 - n0) / (t1 - t0)
        run.published_rate_hz = (last.seq - first.seq) / max(last.t - first.t, 1e-9)
        run.chair_overruns = int(last.health.counters.get("chair_overruns", 0)
                                 - first.health.counters.get("chair_overruns", 0))
    finally:
        for device in devices.values():
            device.kill()
            device.wait()


def measure(trials: int, *, load: bool, recordings: Path, seed: int = 0, steady_s: float = 10.0) -> FaultRun:
    """``trials`` kills of the user's device, then of the assistant's, against one chair. A trial
    whose device had fallen silent before the kill (the chair had already reacted) is void and
    run again, at most ``trials`` times in all; the count is in ``void``. First the state rate over
    ``steady_s`` seconds with both devices driving."""
    rng = np.random.default_rng(seed)
    run = FaultRun(load=load, steady_s=steady_s)
    with fault_rig(recordings, load=load) as (port, watcher):
        _steady_rate(port, watcher, run, seconds=steady_s, logs=recordings)
        n0, t0 = len(watcher.states), time.monotonic()
        for role, out in (("user", run.user_stop_s), ("assistant", run.assistant_release_s)):
            while len(out) < trials:
                latency, late = _kill_trial(port, watcher, role, rng, recordings)
                if latency == VOID and run.void < trials:
                    run.void += 1
                    continue
                out.append(float("nan") if latency == VOID else latency)
                run.late_commands += late
        run.trials_rate_hz = (len(watcher.states) - n0) / (time.monotonic() - t0)
        counters = watcher.states[-1][1].health.counters if watcher.states else {}
        run.refused = sum(v for k, v in counters.items() if k.startswith(("rejected_", "dropped_")))
    return run


# --- what the child processes run ----------------------------------------------------------------


class _HeldDevice:
    """A device held still off-centre: always gives input, renders no force."""

    identifier = "faults:held"
    can_render_force = False

    def read(self):
        from tandem.chair_runtime.devices import HipReading

        return HipReading(np.array([0.4, 0.1]), np.zeros(2), 0.0)

    def render(self, force) -> None:  # pragma: no cover - never asked
        pass


def _device_main(role: str, port: int) -> None:
    from tandem.chair_runtime.devices import HipPublisher
    from tandem.chair_runtime.protocol import TakeOverRequest

    # Each trial restarts the device as itself: a new input session, the same identity (the
    # assistant's take-over is then the controller's own).
    sender = ASSISTANT_SENDER if role == "assistant" else USER_SENDER
    with ConsoleLink(TransportConfig.loopback(_CHAIR_ID, connect_port=port)) as link:
        link.wait_for_chair(timeout_s=30.0)
        if role == "assistant":
            link.query_retry("takeover", TakeOverRequest(sender=sender), timeout_s=10.0)
        with HipPublisher(link, _HeldDevice(), role, sender=sender, rate_hz=_DEVICE_RATE_HZ[role]):
            while True:
                time.sleep(1.0)


def _load_main(port: int) -> None:
    """5 000 messages a second across the command keys, and five near-limit payloads a second."""
    import zenoh

    from tandem.chair_runtime.protocol import AssistantInput, UserInput, key

    with TransportConfig.loopback(_CHAIR_ID, connect_port=port).zenoh_config() as conf:
        session = zenoh.open(conf)
    intruder = AssistantInput(t=0.0, sender="intruder", session=1, seq=1, hip=[-0.9, -0.9], hip_vel=[0.0, 0.0])
    forged = UserInput(t=0.0, sender=USER_SENDER, session=1, seq=1, hip=[-0.9, -0.9], hip_vel=[0.0, 0.0])
    garbage = [b"\xff" * 40, b'{"schema": "tandem.UserInput", "version": 1, "data": {']
    # On the intruder's own keys: garbage, its valid inputs (not the controller's, not the bound
    # user's: refused) and inputs whose body names the user (forged: refused). On the user's and
    # the controller's keys garbage only — without accounts (this rig) a valid message there *is*
    # them, which is the documented exposure of an unauthenticated chair, not a flood.
    flood = [(key(n, _CHAIR_ID, "intruder"), garbage + [encode(intruder), encode(forged)])
             for n in ("assistant_input", "user_input", "estop")]
    flood += [(key(n, _CHAIR_ID, who), garbage) for n in ("assistant_input", "user_input", "estop")
              for who in (USER_SENDER, ASSISTANT_SENDER)]
    pubs = [(session.declare_publisher(k), payloads) for k, payloads in flood]
    big = json.dumps({"schema": "tandem.UserInput", "version": 1, "data": {"pad": "x" * BIG_BYTES}}).encode()
    big_pub = session.declare_publisher(key("user_input", _CHAIR_ID, USER_SENDER),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
    batch, period = 10, 10 / FLOOD_PER_S
    next_t, next_big, i = time.monotonic(), time.monotonic(), 0
    while True:
        for _ in range(batch):
            pub, payloads = pubs[i % len(pubs)]
            pub.put(payloads[(i // len(pubs)) % len(payloads)])
            i += 1
        now = time.monotonic()
        if now >= next_big:
            big_pub.put(big)
            next_big += 1.0 / BIG_PER_S
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))


# --- tandem bench --------------------------------------------------------------------------------


def _pcts(x: list[float]) -> tuple[float, float, float]:
    a = np.asarray(x, dtype=float)
    if np.isnan(a).all():
        return (float("nan"),) * 3
    return float(np.nanpercentile(a, 50)), float(np.nanpercentile(a, 99)), float(np.nanmax(a))


def results(r: FaultRun) -> list[BenchResult]:
    """The bench entries of one run: kill → stop and kill → release p50/p99 beside the watchdog
    timeouts, and the state rate beside the nominal 20 Hz."""
    from tandem.chair_runtime.runtime import RuntimeConfig

    timeouts = RuntimeConfig()
    cond = f"under {FLOOD_PER_S} msg/s + {BIG_PER_S} × {BIG_BYTES / 1e6:.1f} MB/s" if r.load else "no load"
    out: list[BenchResult] = []
    for what, xs, timeout, bound in (
            ("kill → user stop", r.user_stop_s, timeouts.user_timeout_s, USER_STOP_BOUND_S),
            ("kill → assistant release", r.assistant_release_s, timeouts.assistant_timeout_s, ASSISTANT_RELEASE_BOUND_S)):
        p50, p99, worst = _pcts(xs)
        lost = int(np.isnan(np.asarray(xs)).sum())
        within = sum(1 for x in xs if x <= bound)
        note = (f"{within}/{len(xs)} within the {bound * 1e3:.0f} ms bound, {lost} not seen, {r.void} void "
                f"(device silent before the kill); max {worst * 1e3:.1f} ms; "
                f"chair, devices and flood in their own processes, {os.cpu_count()} CPUs")
        for q, v in (("p50", p50), ("p99", p99)):
            out.append(BenchResult(f"faults: {what} {q}, {cond}", v * 1e3, timeout * 1e3, "ms",
                                   peer_name="the watchdog timeout", note=note))
    out.append(BenchResult(f"faults: state rate, {cond}", r.state_rate_hz, 20.0, "Hz", better="higher",
                           peer_name="the nominal 20 Hz",
                           note=f"both devices driving, {r.steady_s:.0f} s: the chair published {r.published_rate_hz:.1f} Hz, "
                                f"its 40 Hz loop missed {r.chair_overruns} deadlines; over the kill trials (a device "
                                f"process started for each) {r.trials_rate_hz:.1f} Hz; {r.late_commands} states with a "
                                f"non-zero command after a stop (must be 0); {r.refused} payloads refused or dropped unread"))
    return out


def run(*, quick: bool) -> list[BenchResult]:
    import tempfile

    trials, steady_s = (5, 3.0) if quick else (20, 10.0)
    out: list[BenchResult] = []
    for load in (False, True):
        with tempfile.TemporaryDirectory(prefix="tandem-faults-") as tmp:
            out += results(measure(trials, load=load, recordings=Path(tmp), steady_s=steady_s))
    return out


def main(argv: list[str]) -> None:
    signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
    if argv[:1] == ["device"]:
        _device_main(argv[1], int(argv[2]))
    elif argv[:1] == ["load"]:
        _load_main(int(argv[1]))
    else:
        for r in run(quick="--quick" in argv):
            print(r.as_dict())


if __name__ == "__main__":
    main(sys.argv[1:])
