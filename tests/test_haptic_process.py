"""The haptic loop's process: seqlocked shared memory, the loop against CoupledHaptics, lifetime.

No timing assertions: the loop's period error is measured by ``tandem bench`` (runtime).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np
import pytest

from tandem.chair_runtime.hands import CoupledHaptics, HandParams
from tandem.chair_runtime.haptic_process import (
    STATE_FIELDS,
    HapticChannel,
    HapticLoop,
    HapticProcess,
    SeqlockBlock,
)
from tandem.chair_runtime.modes import AssistSource, Feedback
from tandem.chair_runtime.negotiation import NegotiationParams, velocity_command
from tandem.chair_runtime.periodic import PeriodStats
from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
from tandem.chair_runtime.session import SessionConfig
from tandem.chair_runtime.transport import TransportConfig, free_tcp_port

USER, HELPER = HandParams(stiffness=40.0, damping=3.5), HandParams.weak()


def _until(done: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if done():
            return True
        time.sleep(0.01)
    return done()


def _gone(pid: int) -> bool:
    """Exited: no such process, or a zombie nobody reaped yet."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in status or "\nState:\tX" in status


# --- the seqlock -----------------------------------------------------------------------------------


def test_seqlock_round_trip_and_a_write_in_progress_is_never_returned() -> None:
    block = SeqlockBlock(np.zeros(4))
    out = np.full(3, np.nan)
    assert block.read(out) == 0 and not out.any()  # never written: the zero record, counter 0
    block.write([1.0, -2.5, 3.25])
    assert block.read(out) == 2
    np.testing.assert_array_equal(out, [1.0, -2.5, 3.25])
    block._seq[0] += 1.0  # a writer preempted between its two counter stores
    block._data[:] = [9.0, 9.0, 9.0]
    assert block.read(out, tries=50) is None
    block._seq[0] += 1.0  # ... resumes and completes
    assert block.read(out) == 4
    np.testing.assert_array_equal(out, [9.0, 9.0, 9.0])


def _write_records(name: str, words: int, n: int) -> None:
    """Writer process: record k is (k, k+1, …, k+words−3, checksum) — the checksum is the sum."""
    shm = shared_memory.SharedMemory(name=name)
    block = SeqlockBlock(np.ndarray((words,), dtype=np.float64, buffer=shm.buf))
    ramp = np.arange(words - 2, dtype=float)
    record = np.zeros(words - 1)
    for k in range(1, n + 1):
        record[:-1] = ramp + k
        record[-1] = record[:-1].sum()
        block.write(record)
    del block
    shm.close()


def test_a_reader_never_sees_a_torn_record_from_a_writer_in_another_process() -> None:
    words, n = 4097, 5_000  # 32 kB records: an unsynchronised copy would often straddle a write
    shm = shared_memory.SharedMemory(create=True, size=8 * words)
    try:
        buf = np.ndarray((words,), dtype=np.float64, buffer=shm.buf)
        buf[:] = 0.0
        block = SeqlockBlock(buf)
        writer = mp.get_context("spawn").Process(target=_write_records, args=(shm.name, words, n))
        writer.start()
        out, ramp, seen, clean = np.zeros(words - 1), np.arange(words - 2, dtype=float), set(), 0
        while writer.is_alive() or block.seq < 2 * n:
            seq = block.read(out)
            if seq is None or seq == 0:
                continue
            k = out[0]
            assert seq == 2 * k, (seq, k)  # the counter belongs to the record read
            np.testing.assert_array_equal(out[:-1], ramp + k)
            assert out[-1] == out[:-1].sum()
            seen.add(seq)
            clean += 1
        writer.join(10)
        assert writer.exitcode == 0
        assert block.read(out) == 2 * n and out[0] == n  # the last record, whole
        assert clean > 0 and len(seen) > 1  # the reader really overlapped the writer
        del block, buf
    finally:
        shm.close()
        shm.unlink()


# --- the shared period stats -----------------------------------------------------------------------


def test_shared_period_stats_equal_period_stats_and_reset_through_the_writer() -> None:
    channel = HapticChannel.create(window=16, period_s=0.001)
    try:
        shared, plain = channel.stats, PeriodStats(0.001, window=16)
        for stats in (shared, plain):
            for t in (0.0, 0.001, 0.0025, 0.0035):  # intervals 1.0, 1.5, 1.0 ms → errors 0, 0.5, 0 ms
                stats.wake(t)
            stats.skipped(3)
            stats.wake(0.01)  # after a gap: a new interval starts, no error
            stats.wake(0.0112)  # 1.2 ms → 0.2 ms
        assert shared.percentiles((0.0, 50.0, 100.0)) == pytest.approx(plain.percentiles((0.0, 50.0, 100.0)))
        assert shared.percentiles((100.0,))[0] == pytest.approx(0.0005)
        assert (shared.ticks, shared.overruns) == (plain.ticks, plain.overruns) == (6, 3)
        shared.reset(timeout_s=0.0)  # only asked: the writer applies it on its next wake-up
        assert shared.ticks == 6
        shared.wake(0.02)
        assert (shared.ticks, shared.overruns) == (1, 0) and np.isnan(shared.percentiles()[0])
    finally:
        channel.close()


# --- one tick of the loop against CoupledHaptics ---------------------------------------------------


def test_the_loop_applies_the_inputs_and_safety_flags_like_coupled_haptics() -> None:
    channel = HapticChannel.create(window=8)
    try:
        loop = HapticLoop(channel, user=USER, assistant_hand=HELPER, mode=AssistSource.HUMAN, parent_pid=None,
                          input_timeout_s=0.1)
        feeder = HapticProcess(user=USER, assistant_hand=HELPER, mode=AssistSource.HUMAN)
        feeder.channel = channel  # the runtime's side, without spawning: the loop is ticked here
        ref = CoupledHaptics(user=USER, assistant_hand=HELPER)
        rng = np.random.default_rng(3)
        t = 0.0
        for k in range(300):
            i1, i2 = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
            grip, released, stopped = float(rng.uniform()), 100 <= k < 150, 200 <= k < 220
            feeder.send(intent1=i1, intent2=i2, grip=grip, hip2_vel=None, mode=AssistSource.HUMAN,
                        feedback=Feedback.HAPTIC, chair_stopped=stopped, assistant_released=released)
            t += 0.001
            loop.tick(t)
            assert feeder.receive()
            expected = ref.step(i1, ref.hip2 if released else i2, Feedback.HAPTIC,
                                assistant_grip=0.0 if released else grip)
            got = feeder.state()
            for name in STATE_FIELDS:
                np.testing.assert_allclose(getattr(got, name), getattr(expected, name), rtol=0, atol=1e-12)
            np.testing.assert_array_equal(feeder.command, 0.0 if stopped else velocity_command(expected.nip))
        hip1, nip = ref.hip1, ref.nip
        feeder.send(intent1=(0.5, 0.0), intent2=None, grip=1.0, hip2_vel=None, mode=AssistSource.NONE,
                    feedback=Feedback.NONE, chair_stopped=False, assistant_released=True)
        loop.tick(t + 0.001)
        assert feeder.receive() and feeder.mode is AssistSource.NONE
        ref = CoupledHaptics(assistant=AssistSource.NONE, user=USER, assistant_hand=HELPER)
        ref.reset(nip=nip, hip1=hip1)  # a switch keeps the devices where they are
        np.testing.assert_allclose(feeder.state().nip, ref.step((0.5, 0.0), None, Feedback.NONE).nip,
                                   atol=1e-12)
        assert not feeder.state().hip2.any()
        loop.tick(t + 0.2)  # nothing new for longer than input_timeout_s: the loop commands zero itself
        assert feeder.receive() and not feeder.command.any() and feeder.counters()["haptic_inputs_stale"] == 1
    finally:
        feeder.channel = None
        channel.close()


def test_the_loop_stops_and_releases_by_itself_when_the_inputs_freshness_runs_out() -> None:
    """The runtime hands the loop how long each input stays fresh, then stalls (a busy GIL, a
    flood): the loop releases the assistant and stops the chair on time with no further word."""
    channel = HapticChannel.create(window=8)
    feeder = HapticProcess(user=USER, assistant_hand=HELPER, mode=AssistSource.HUMAN)
    try:
        loop = HapticLoop(channel, user=USER, assistant_hand=HELPER, mode=AssistSource.HUMAN, parent_pid=None,
                          input_timeout_s=10.0)  # the loop's own "runtime silent" rule out of the way
        feeder.channel = channel
        ref = CoupledHaptics(user=USER, assistant_hand=HELPER)
        i1, i2 = np.array([0.8, 0.0]), np.array([0.8, 0.3])
        inputs = dict(intent1=i1, intent2=i2, grip=1.0, hip2_vel=None, mode=AssistSource.HUMAN,
                      feedback=Feedback.HAPTIC, chair_stopped=False, assistant_released=False)
        feeder.send(**inputs)  # fresh for ever: the chair gets going
        t0 = time.perf_counter() - 10.0
        for k in range(1000):
            loop.tick(t0 + 0.001 * k)
            ref.step(i1, i2, Feedback.HAPTIC, assistant_grip=1.0)
        feeder.send(**inputs, user_fresh_s=0.08, assistant_fresh_s=0.03)  # ... and then nothing more
        t1 = time.perf_counter()
        for dt in np.arange(0.001, 0.15, 0.001):  # the loop's clock, as run_periodic gives it
            loop.tick(t1 + dt)
            assert feeder.receive()
            user_stale, assistant_stale = feeder.watchdogs()
            if abs(dt - 0.03) > 2e-3:  # on time, give or take the tick around the send's clock read
                assert assistant_stale == bool(dt > 0.03), dt
            if abs(dt - 0.08) > 2e-3:
                assert user_stale == bool(dt > 0.08), dt
            expected = ref.step(i1, ref.hip2 if assistant_stale else i2, Feedback.HAPTIC,
                                assistant_grip=0.0 if assistant_stale else 1.0)  # released: hands off
            np.testing.assert_allclose(feeder.state().nip, expected.nip, rtol=0, atol=1e-12)
            np.testing.assert_allclose(feeder.state().hip2, expected.hip2, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(feeder.command, 0.0 if user_stale else velocity_command(expected.nip))
        assert user_stale and assistant_stale
    finally:
        feeder.channel = None
        channel.close()


def test_the_loop_steps_the_negotiation_gains_it_is_given() -> None:
    """A damped NIP (``--nip-damping``) reaches the loop: a step to 0.9 settles without ringing."""
    params = NegotiationParams(kd_no=5.0)
    channel = HapticChannel.create(window=8)
    feeder = HapticProcess(user=USER, assistant_hand=HELPER, mode=AssistSource.NONE, params=params)
    try:
        loop = HapticLoop(channel, user=USER, assistant_hand=HELPER, mode=AssistSource.NONE, parent_pid=None,
                          input_timeout_s=1.0, params=params)
        feeder.channel = channel
        ref, paper = (CoupledHaptics(p, assistant=AssistSource.NONE, user=USER) for p in (params, None))
        nips, paper_nips = [], []
        for k in range(2000):
            feeder.send(intent1=(0.9, 0.0), intent2=None, grip=1.0, hip2_vel=None, mode=AssistSource.NONE,
                        feedback=Feedback.HAPTIC, chair_stopped=False, assistant_released=False)
            loop.tick(0.001 * (k + 1))
            assert feeder.receive()
            nips.append(feeder.state().nip[0])
            np.testing.assert_allclose(nips[-1], ref.step((0.9, 0.0), None, Feedback.HAPTIC).nip[0], atol=1e-12)
            paper_nips.append(paper.step((0.9, 0.0), None, Feedback.HAPTIC).nip[0])
        swing, paper_swing = np.ptp(nips[1000:]), np.ptp(paper_nips[1000:])
        assert swing < 0.1 < paper_swing  # the paper's gains still ring one second after the step
    finally:
        feeder.channel = None
        channel.close()


# --- lifetime and fail-safe ------------------------------------------------------------------------


def _runtime(tmp_path: Path) -> ChairRuntime:
    config = RuntimeConfig(session=SessionConfig(laps=1000, assist="human"), camera=False, localise=False,
                           recordings_dir=tmp_path)
    return ChairRuntime(config, TransportConfig.loopback(f"hp-{os.getpid()}", listen_port=free_tcp_port()))


def test_the_process_stops_with_the_runtime(tmp_path: Path) -> None:
    rt = _runtime(tmp_path)
    with rt:
        assert rt.running and rt.haptic_pid != os.getpid()
        assert _until(lambda: rt.haptic_stats.ticks > 50)  # it is ticking
        process = rt.haptics.process
    assert not process.is_alive() and process.exitcode == 0  # stopped on request, not terminated


def test_the_process_exits_when_its_parent_is_killed() -> None:
    script = (
        "import os, signal, sys\n"
        "from tandem.chair_runtime.hands import HandParams\n"
        "from tandem.chair_runtime.modes import AssistSource\n"
        "from tandem.chair_runtime.haptic_process import HapticProcess\n"
        "h = HapticProcess(user=HandParams(), assistant_hand=HandParams(), mode=AssistSource.HUMAN)\n"
        "h.start()\n"
        "print(h.pid, flush=True)\n"
        "sys.stdin.readline()\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"  # a crash: no close, no atexit
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True, cwd=Path(__file__).parents[1])
    try:
        child = int(parent.stdout.readline())
        assert not _gone(child)
        parent.stdin.write("\n")
        parent.stdin.flush()
        assert parent.wait(10) == -signal.SIGKILL
        assert _until(lambda: _gone(child)), "the orphaned haptic process is still running"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_a_dead_haptic_process_stops_the_chair(tmp_path: Path) -> None:
    with _runtime(tmp_path) as rt:
        assert _until(lambda: rt.command.any()), "the simulated user never moved the chair"
        killed = rt.now()
        os.kill(rt.haptic_pid, signal.SIGKILL)
        assert _until(lambda: not rt.command.any())
        events = lambda: [e for e in list(rt.events) if e.kind == "chair_stopped" and e.t >= killed]  # noqa: E731
        assert _until(lambda: bool(events()))
        assert "haptic process died (exit code -9)" in events()[0].reason
        time.sleep(0.2)
        health = rt.health()
        assert health.chair_stopped and "haptic process died" in health.reason
        assert not rt.command.any() and not rt.running
        assert health.counters["haptic_process_alive"] == 0
