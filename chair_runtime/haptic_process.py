"""The 1 kHz negotiation loop in a process of its own, fed through shared memory.

In the runtime's process the loop shares the GIL with laser casting (~3 ms a call) and camera
rendering (~19 ms a frame), so its period error reaches milliseconds. Here it runs alone in a
spawned process (never forked: the runtime holds Zenoh sessions and threads), sleeps to ~0.3 ms
before each deadline and spins the rest, pinned to one CPU under ``SCHED_FIFO`` when allowed.

The two processes exchange only the latest values, in one ``multiprocessing.shared_memory``
segment of float64:

- **inputs** (runtime → loop, seqlocked): intents, assistant grip, HIP₂ velocity (LEARNED mode),
  assistant mode, feedback condition, the safety flags the runtime's supervisor decided, and until
  when the user's and the assistant's inputs are fresh (from their arrival stamps, on the shared
  monotonic clock): the loop stops the chair and releases the assistant itself when those pass,
  so a stalled runtime (a busy GIL, a flood) can only make it stop early, never late;
- **outputs** (loop → runtime, seqlocked): every :class:`CoupledState` field, the chair command,
  the mode actually running, error and scheduling counters;
- **stats** (loop → runtime): the loop's period errors in a ring, read as a :class:`PeriodStats`;
- **control** (runtime → loop): stop and stats-reset requests, single slots.

Each seqlocked record has one writer. A writer makes the counter odd, writes, makes it even; a
reader copies and keeps the copy only if the counter was even and unchanged across the copy. The
loop never waits for the runtime: a record it cannot read cleanly in a few tries keeps the last
one. Aligned 8-byte stores are atomic and stores are seen in program order on x86-64 (TSO); a
weakly ordered CPU would need barriers that NumPy does not expose.

Fail-safe both ways: the loop commands zero when its inputs stop changing for ``input_timeout_s``
and exits when its parent goes away (``os.getppid`` changes); the runtime treats a dead loop, or
one whose outputs stopped changing for ``output_timeout_s``, as "chair stopped".
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np
import numpy.typing as npt

from tandem.chair_runtime.hands import CoupledState, HandParams, NegotiationTick
from tandem.chair_runtime.modes import AssistSource, Feedback
from tandem.chair_runtime.negotiation import NegotiationParams, applied_command, velocity_command
from tandem.chair_runtime.periodic import run_periodic
from tandem.common.errors import InputError

MODES: tuple[AssistSource, ...] = tuple(AssistSource)  # coded by index in the records
FEEDBACKS: tuple[Feedback, ...] = tuple(Feedback)
STATE_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(CoupledState))

INPUT_FIELDS: tuple[tuple[str, int], ...] = (
    ("intent1", 2), ("intent2", 2), ("hip2_vel", 2), ("grip", 1), ("mode", 1), ("feedback", 1),
    ("chair_stopped", 1), ("assistant_released", 1), ("user_fresh_until", 1), ("assistant_fresh_until", 1),
)
OUTPUT_FIELDS: tuple[tuple[str, int], ...] = tuple((name, 2) for name in STATE_FIELDS) + (
    ("command", 2), ("mode", 1), ("inputs_stale", 1), ("errors", 1),
    ("fifo", 1), ("cpu", 1), ("nice", 1), ("user_stale", 1), ("assistant_stale", 1),
)
_CONTROL = ("stop", "reset_request", "reset_ack", "ticks", "overruns", "count")  # stats header slots


class Record:
    """Named fields laid out over a flat float64 vector (the wire format of one seqlocked block)."""

    def __init__(self, fields: Sequence[tuple[str, int]]) -> None:
        self.slices: dict[str, slice] = {}
        offset = 0
        for name, size in fields:
            self.slices[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def views(self, vec: np.ndarray) -> dict[str, np.ndarray]:
        """Writable views of every field into ``vec`` (fill them, then write ``vec`` at once)."""
        return {name: vec[sl] for name, sl in self.slices.items()}


INPUTS, OUTPUTS = Record(INPUT_FIELDS), Record(OUTPUT_FIELDS)


class SeqlockBlock:
    """A float64 record with one writer and any readers, behind a sequence counter (seqlock).

    ``buf[0]`` is the counter (odd while a write is in progress), ``buf[1:]`` the record."""

    def __init__(self, buf: np.ndarray) -> None:
        if buf.dtype != np.float64 or buf.ndim != 1 or len(buf) < 2:
            raise ValueError(f"seqlock: needs a 1-D float64 buffer of length >= 2, got {buf.dtype} {buf.shape}")
        self._seq = buf[:1]
        self._data = buf[1:]
        self.size = len(self._data)

    @property
    def seq(self) -> int:
        """Completed writes so far ×2 (odd during a write)."""
        return int(self._seq[0])

    def write(self, values: npt.ArrayLike) -> None:
        s = self._seq[0]
        self._seq[0] = s + 1.0
        self._data[:] = values
        self._seq[0] = s + 2.0

    def read(self, out: np.ndarray, *, tries: int = 16) -> int | None:
        """Copy the latest complete record into ``out``; its counter, or None when every try
        overlapped a write (``out`` may then hold a torn copy: discard it)."""
        for _ in range(tries):
            s = self._seq[0]
            if s % 2.0:
                continue
            out[:] = self._data
            if self._seq[0] == s:
                return int(s)
        return None


class SharedPeriodStats:
    """A :class:`chair_runtime.runtime.PeriodStats` whose ring lives in shared memory.

    The loop's process writes (``wake``/``skipped``); any process reads (``ticks``, ``overruns``,
    ``percentiles``) and may ask for a new window (``reset``), which the writer applies on its
    next wake-up so that every slot keeps a single writer."""

    def __init__(self, header: np.ndarray, ring: np.ndarray, period_s: float) -> None:
        self.period_s = float(period_s)
        self._h = {name: header[i:i + 1] for i, name in enumerate(_CONTROL)}
        self._ring = ring
        self._last: float | None = None  # writer side

    # -- writer (the loop) ----------------------------------------------------------------------
    def wake(self, t: float) -> None:
        h = self._h
        if h["reset_request"][0] != h["reset_ack"][0]:
            h["ticks"][0] = h["overruns"][0] = h["count"][0] = 0.0
            self._last = None
            h["reset_ack"][0] = h["reset_request"][0]
        if self._last is not None:
            n = int(h["count"][0])
            self._ring[n % len(self._ring)] = abs((t - self._last) - self.period_s)
            h["count"][0] = n + 1
        self._last = t
        h["ticks"][0] += 1.0

    def skipped(self, n: int) -> None:
        self._h["overruns"][0] += n
        self._last = None  # the next interval spans the gap: not a period

    # -- readers (the runtime) --------------------------------------------------------------------
    @property
    def ticks(self) -> int:
        return int(self._h["ticks"][0])

    @property
    def overruns(self) -> int:
        return int(self._h["overruns"][0])

    def reset(self, *, timeout_s: float = 0.1) -> None:
        """Start a new window; waits (up to ``timeout_s``) until the loop has applied it."""
        h = self._h
        h["reset_request"][0] += 1.0
        deadline = time.perf_counter() + timeout_s
        while h["reset_ack"][0] != h["reset_request"][0] and time.perf_counter() < deadline:
            time.sleep(1e-3)

    def percentiles(self, q: tuple[float, ...] = (50.0, 99.0)) -> tuple[float, ...]:
        """Period error percentiles in seconds over the window (NaN before two wake-ups)."""
        n = min(int(self._h["count"][0]), len(self._ring))
        if n == 0:
            return tuple(math.nan for _ in q)
        return tuple(float(v) for v in np.percentile(self._ring[:n], q))


class HapticChannel:
    """The shared-memory segment between the runtime and its haptic process (see the module doc)."""

    def __init__(self, shm: shared_memory.SharedMemory, *, window: int, period_s: float, owner: bool) -> None:
        self.shm, self.window, self._owner = shm, int(window), owner
        n_in, n_out = 1 + INPUTS.size, 1 + OUTPUTS.size
        buf = np.ndarray((self.words(window),), dtype=np.float64, buffer=shm.buf)
        self._buf = buf
        self.inputs = SeqlockBlock(buf[:n_in])
        self.outputs = SeqlockBlock(buf[n_in:n_in + n_out])
        header = buf[n_in + n_out:n_in + n_out + len(_CONTROL)]
        self.stats = SharedPeriodStats(header, buf[n_in + n_out + len(_CONTROL):], period_s)
        self._stop = header[:1]

    @staticmethod
    def words(window: int) -> int:
        return 2 + INPUTS.size + OUTPUTS.size + len(_CONTROL) + int(window)

    @classmethod
    def create(cls, *, window: int = 10_000, period_s: float = 1e-3) -> HapticChannel:
        if window < 1:
            raise InputError(f"haptic channel: window must be >= 1, got {window}")
        shm = shared_memory.SharedMemory(create=True, size=8 * cls.words(window))
        channel = cls(shm, window=window, period_s=period_s, owner=True)
        channel._buf[:] = 0.0
        return channel

    @classmethod
    def attach(cls, name: str, *, window: int, period_s: float) -> HapticChannel:
        return cls(shared_memory.SharedMemory(name=name), window=window, period_s=period_s, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    @property
    def stop_requested(self) -> bool:
        return bool(self._stop[0])

    def request_stop(self) -> None:
        self._stop[0] = 1.0

    def close(self) -> None:
        """Unmap (and, for the creator, unlink) the segment; views still held elsewhere stay valid."""
        self.inputs = self.outputs = self.stats = self._stop = self._buf = None  # type: ignore[assignment]
        try:
            self.shm.close()
        except BufferError:  # a reader still holds a view (e.g. the stats): unmapped when it lets go
            pass
        if self._owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:  # already unlinked (the resource tracker after a crash)
                pass


# --- scheduling ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class HapticProcessConfig:
    """How the loop is scheduled. Each knob falls back cleanly when the OS refuses it.

    ``cpu``: pin to this CPU (−1: the last one this process may use; None: no pinning).
    ``fifo_priority``: ``SCHED_FIFO`` priority (None: stay in the normal class); when refused,
    ``nice`` is tried instead. ``spin_s``: busy-wait this long before each deadline (the sleep's
    own wake-up latency is what it hides)."""

    spin_s: float = 3e-4
    cpu: int | None = -1
    fifo_priority: int | None = 50
    nice: int = -10
    input_timeout_s: float = 0.1  # inputs unchanged this long → the loop commands zero
    output_timeout_s: float = 0.1  # outputs unchanged this long → the runtime stops the chair
    start_timeout_s: float = 60.0  # how long ``start`` waits for the first output (spawn imports: slow on a loaded machine)
    window: int = 10_000

    def __post_init__(self) -> None:
        for name in ("spin_s", "input_timeout_s", "output_timeout_s", "start_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise InputError(f"haptic process: {name} must be finite and >= 0, got {v}")
        if self.window < 1:
            raise InputError(f"haptic process: window must be >= 1, got {self.window}")


def apply_scheduling(config: HapticProcessConfig) -> dict[str, int]:
    """Pin / raise this process as configured; what was granted (fifo 0/1, cpu or −1, nice)."""
    granted = {"fifo": 0, "cpu": -1, "nice": os.nice(0)}
    if config.cpu is not None:
        allowed = sorted(os.sched_getaffinity(0))
        cpu = allowed[-1] if config.cpu < 0 else config.cpu
        try:
            os.sched_setaffinity(0, {cpu})
            granted["cpu"] = cpu
        except OSError:
            pass
    if config.fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.fifo_priority))
            granted["fifo"] = 1
        except (OSError, AttributeError):  # not permitted, or not Linux
            pass
    if not granted["fifo"] and config.nice:
        try:
            granted["nice"] = os.nice(config.nice)
        except OSError:
            pass
    return granted


# --- the loop (the child process) --------------------------------------------------------------


class HapticLoop:
    """One tick of the child: read the inputs, step the negotiation, write the outputs.

    Pure of clocks: ``tick(now)`` takes the time, so it can be driven in-process too."""

    def __init__(self, channel: HapticChannel, *, user: HandParams, assistant_hand: HandParams,
                 mode: AssistSource, parent_pid: int | None, input_timeout_s: float,
                 granted: Mapping[str, int] | None = None, params: NegotiationParams | None = None) -> None:
        self.channel = channel
        self.negotiate = NegotiationTick(user=user, assistant_hand=assistant_hand, mode=mode, params=params)
        self.parent_pid = parent_pid
        self.input_timeout_s = float(input_timeout_s)
        self.stop = threading.Event()
        self._in = np.zeros(INPUTS.size)
        self._fresh = np.zeros(INPUTS.size)
        self._inv = INPUTS.views(self._in)
        self._inv["mode"][0] = MODES.index(mode)
        self._out = np.zeros(OUTPUTS.size)
        self._outv = OUTPUTS.views(self._out)
        for key, value in (granted or {}).items():
            self._outv[key][0] = value
        self._seen: int | None = None
        self._last_input = -math.inf

    def tick(self, now: float) -> None:
        if self.channel.stop_requested or (self.parent_pid is not None and os.getppid() != self.parent_pid):
            self.stop.set()  # asked to, or orphaned: the runtime is gone
            return
        seq = self.channel.inputs.read(self._fresh)
        if seq and seq != self._seen:  # a new record (0: the runtime has written nothing yet)
            self._in[:] = self._fresh
            self._seen, self._last_input = seq, now
        stale = now - self._last_input > self.input_timeout_s
        v, out = self._inv, self._outv
        user_stale = now > v["user_fresh_until"][0]
        assistant_stale = now > v["assistant_fresh_until"][0]
        try:
            command = self._step(stopped=stale or user_stale, released=assistant_stale)
        except Exception:  # noqa: BLE001 — a bad tick commands zero and is counted; the loop goes on
            command = np.zeros(2)
            out["errors"][0] += 1.0
        out["command"][:] = command
        out["inputs_stale"][0] = float(stale)
        out["user_stale"][0] = float(user_stale)
        out["assistant_stale"][0] = float(assistant_stale)
        out["mode"][0] = MODES.index(self.negotiate.mode)
        self.channel.outputs.write(self._out)

    def _step(self, *, stopped: bool, released: bool) -> np.ndarray:
        v = self._inv
        h = self.negotiate(mode=MODES[int(v["mode"][0])], intent1=v["intent1"], intent2=v["intent2"],
                           grip=float(v["grip"][0]), hip2_vel=v["hip2_vel"], feedback=FEEDBACKS[int(v["feedback"][0])],
                           assistant_released=released or bool(v["assistant_released"][0]))
        out = self._outv
        for name in STATE_FIELDS:
            out[name][:] = getattr(h, name)
        return applied_command(velocity_command(h.nip), chair_stopped=stopped or bool(v["chair_stopped"][0]))


def serve(channel_name: str, *, window: int, period_s: float, config: HapticProcessConfig,
          user: HandParams, assistant_hand: HandParams, mode: AssistSource, parent_pid: int,
          params: NegotiationParams | None = None) -> None:
    """The child's main: attach, schedule, run the deadline loop until stopped or orphaned."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the runtime stops us
    channel = HapticChannel.attach(channel_name, window=window, period_s=period_s)
    try:
        loop = HapticLoop(channel, user=user, assistant_hand=assistant_hand, mode=mode, parent_pid=parent_pid,
                          input_timeout_s=config.input_timeout_s, granted=apply_scheduling(config), params=params)
        run_periodic(period_s, loop.tick, loop.stop, channel.stats, spin_s=config.spin_s)  # type: ignore[arg-type]
    finally:
        channel.close()


# --- the runtime's side ------------------------------------------------------------------------


class HapticProcess:
    """Starts, feeds, reads and stops the haptic loop's process (the runtime's handle on it)."""

    def __init__(self, *, user: HandParams, assistant_hand: HandParams, mode: AssistSource,
                 period_s: float = 1e-3, config: HapticProcessConfig | None = None,
                 params: NegotiationParams | None = None) -> None:
        self.config = config if config is not None else HapticProcessConfig()
        self.period_s = float(period_s)
        self._args = {"user": user, "assistant_hand": assistant_hand, "mode": mode, "params": params}
        self.channel: HapticChannel | None = None
        self.process: mp.process.BaseProcess | None = None
        self._in = np.zeros(INPUTS.size)
        self._inv = INPUTS.views(self._in)
        self._out = np.zeros(OUTPUTS.size)
        self._fresh = np.zeros(OUTPUTS.size)
        self._outv = OUTPUTS.views(self._out)
        self._seen: int | None = None
        self._seen_t = -math.inf

    # -- lifetime -----------------------------------------------------------------------------------
    def start(self) -> None:
        """Spawn the loop and wait for its first output (RuntimeError when it dies or hangs first)."""
        cfg = self.config
        self.channel = HapticChannel.create(window=cfg.window, period_s=self.period_s)
        ctx = mp.get_context("spawn")  # never fork a process holding Zenoh sessions and threads
        self.process = ctx.Process(
            target=serve, name="tandem-haptics", daemon=True, args=(self.channel.name,),
            kwargs={"window": cfg.window, "period_s": self.period_s, "config": cfg,
                    "parent_pid": os.getpid(), **self._args})
        self.process.start()
        deadline = time.perf_counter() + cfg.start_timeout_s
        while self.channel.outputs.seq == 0:
            if not self.process.is_alive() or time.perf_counter() > deadline:
                code = self.process.exitcode
                self.close()
                why = f"exited (exit code {code})" if code is not None else f"gave no output in {cfg.start_timeout_s:g} s"
                raise RuntimeError(f"haptic process {why} during start-up (a script that starts the runtime "
                                   "needs an `if __name__ == '__main__':` guard: the process is spawned)")
            time.sleep(0.005)
        self.receive()

    def close(self, timeout_s: float = 2.0) -> None:
        """Ask the loop to stop, then terminate / kill it if it does not; free the segment."""
        proc, channel = self.process, self.channel
        if proc is not None:
            if channel is not None:
                channel.request_stop()
            proc.join(timeout_s)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout_s)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout_s)
        if channel is not None:
            channel.close()
        self.channel = None

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self.process is None else self.process.pid

    # -- exchange -----------------------------------------------------------------------------------
    def send(self, *, intent1: npt.ArrayLike, intent2: npt.ArrayLike | None, grip: float,
             hip2_vel: npt.ArrayLike | None, mode: AssistSource, feedback: Feedback,
             chair_stopped: bool, assistant_released: bool,
             user_fresh_s: float = math.inf, assistant_fresh_s: float = math.inf) -> None:
        """Publish the latest inputs (one writer: call from one thread). ``*_fresh_s``: how much
        longer that input stays fresh (its watchdog's timeout minus its age; ≤ 0 when stale) —
        the loop stops or releases by itself once that time has passed."""
        v = self._inv
        now = time.perf_counter()  # the loop's clock (CLOCK_MONOTONIC: one for every process)
        v["user_fresh_until"][0] = now + user_fresh_s
        v["assistant_fresh_until"][0] = now + assistant_fresh_s
        v["intent1"][:] = intent1
        v["intent2"][:] = 0.0 if intent2 is None else intent2
        v["hip2_vel"][:] = 0.0 if hip2_vel is None else hip2_vel
        v["grip"][0] = grip
        v["mode"][0] = MODES.index(mode)
        v["feedback"][0] = FEEDBACKS.index(feedback)
        v["chair_stopped"][0] = float(chair_stopped)
        v["assistant_released"][0] = float(assistant_released)
        if self.channel is not None:
            self.channel.inputs.write(self._in)

    def receive(self) -> bool:
        """Read the latest outputs; True when they are new since the last call."""
        if self.channel is None:
            return False
        seq = self.channel.outputs.read(self._fresh)
        if seq is None or seq == 0 or seq == self._seen:  # overlapped a write, none yet, or nothing new
            return False
        self._out[:] = self._fresh
        self._seen, self._seen_t = seq, time.perf_counter()
        return True

    def state(self) -> CoupledState | None:
        """The last tick's coupled state as received (None before the first output)."""
        if self._seen is None:
            return None
        return CoupledState(**{name: self._outv[name].copy() for name in STATE_FIELDS})

    @property
    def command(self) -> np.ndarray:
        return self._outv["command"].copy()

    @property
    def mode(self) -> AssistSource:
        """The mode the loop is running (a switch shows here once applied)."""
        return MODES[int(self._outv["mode"][0])]

    @property
    def stats(self) -> SharedPeriodStats | None:
        return None if self.channel is None else self.channel.stats

    def watchdogs(self) -> tuple[bool, bool]:
        """(user stale, assistant stale) as the loop applied them on its last tick."""
        o = self._outv
        return bool(o["user_stale"][0]), bool(o["assistant_stale"][0])

    def counters(self) -> dict[str, int]:
        o = self._outv
        return {"haptic_errors": int(o["errors"][0]), "haptic_inputs_stale": int(o["inputs_stale"][0]),
                "haptic_fifo": int(o["fifo"][0]), "haptic_cpu": int(o["cpu"][0]), "haptic_nice": int(o["nice"][0]),
                "haptic_process_alive": int(self.alive)}

    def fault(self) -> str:
        """Why the chair must stop on the loop's account ("" when it runs). Call after ``receive``."""
        if self.process is None or self.channel is None:
            return "haptic process not running"
        if not self.process.is_alive():
            return f"haptic process died (exit code {self.process.exitcode})"
        age = time.perf_counter() - self._seen_t
        if age > self.config.output_timeout_s:
            return ("haptic process starting" if self._seen is None
                    else f"haptic process output stale ({age * 1e3:.0f} ms > {self.config.output_timeout_s * 1e3:.0f} ms)")
        return ""


class InlineHaptics:
    """The haptic loop stepped in the caller's thread when asked: the lockstep twin of
    :class:`HapticProcess` (same exchange calls, same :class:`NegotiationTick`), so a test can drive
    the live runtime tick for tick against the simulator. Never for a chair someone sits in."""

    alive = True
    pid = None
    stats = None

    def __init__(self, *, user: HandParams, assistant_hand: HandParams, mode: AssistSource,
                 params: NegotiationParams | None = None) -> None:
        self.negotiate = NegotiationTick(user=user, assistant_hand=assistant_hand, mode=mode, params=params)
        self._inputs: dict | None = None
        self._state: CoupledState | None = None
        self._command = np.zeros(2)
        self._fresh = False

    def start(self) -> None:
        pass

    def close(self, timeout_s: float = 0.0) -> None:
        pass

    def send(self, *, intent1: npt.ArrayLike, intent2: npt.ArrayLike | None, grip: float,
             hip2_vel: npt.ArrayLike | None, mode: AssistSource, feedback: Feedback,
             chair_stopped: bool, assistant_released: bool,
             user_fresh_s: float = math.inf, assistant_fresh_s: float = math.inf) -> None:
        """As :meth:`HapticProcess.send`; the freshness is the caller's own decision at this very
        instant (one thread steps both), so the flags already hold it."""
        self._inputs = {"intent1": np.asarray(intent1, dtype=float),
                        "intent2": np.zeros(2) if intent2 is None else np.asarray(intent2, dtype=float),
                        "hip2_vel": None if hip2_vel is None else np.asarray(hip2_vel, dtype=float),
                        "grip": grip, "mode": mode, "feedback": feedback,
                        "chair_stopped": chair_stopped, "assistant_released": assistant_released}

    def advance(self, n_steps: int) -> None:
        """``n_steps`` haptic ticks on the inputs last sent (the exact multi-step transition)."""
        if self._inputs is None:
            raise RuntimeError("InlineHaptics.advance before any inputs were sent")
        i = dict(self._inputs)
        stopped = i.pop("chair_stopped")
        self._state = self.negotiate(**i, n_steps=n_steps)
        self._command = applied_command(velocity_command(self._state.nip), chair_stopped=stopped)
        self._fresh = True

    def receive(self) -> bool:
        fresh, self._fresh = self._fresh, False
        return fresh

    def state(self) -> CoupledState | None:
        return self._state

    @property
    def command(self) -> np.ndarray:
        return self._command.copy()

    @property
    def mode(self) -> AssistSource:
        return self.negotiate.mode

    def watchdogs(self) -> tuple[bool, bool]:
        return False, False

    def counters(self) -> dict[str, int]:
        return {}

    def fault(self) -> str:
        return ""

