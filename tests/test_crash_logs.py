"""Logs that survive a kill: temporary name + no-clobber rename, small chunks, orderly SIGTERM/SIGINT,
and every reader opening a log cut short.

The subprocess tests run `tandem sim` on loopback only and poll the partial file (never a fixed
sleep); every wait is bounded.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tandem.chair_runtime.protocol import ChairSample, HapticsSample, SessionInfo
from tandem.chair_runtime.recording import (
    CHUNK_SECONDS,
    TOPIC_CHAIR,
    TOPIC_HAPTICS,
    TOPIC_POSE,
    TOPIC_SCAN,
    RecoveredLogWarning,
    SessionWriter,
    read_session,
)
from tandem.chair_runtime.scan import LaserScan
from tandem.console.cli import main
from tandem.common.errors import InputError
from tests.helpers import sigint_as_at_a_terminal
from tests.test_train_cli import tiny_session

INFO = SessionInfo(software_version="test", subject=3, seed=7, track="figure8", feedback="haptic", assist="human",
                   v_max=1.0, w_max=1.0)
PYTHON = sys.executable
TICK_S = 0.05  # the chair's 20 Hz control tick: haptics, chair and pose samples
MAX_LOSS_S = CHUNK_SECONDS + TICK_S  # the open chunk, plus the tick that would have ended it


def _write_tick(log: SessionWriter, t: float, *, beams: int) -> None:
    """One 20 Hz tick of the live chair's recording; a scan every other tick (10 Hz) of ``beams``
    beams (0: no scans, the slowest data rate a chair records)."""
    z = [0.0, 0.0]
    log.write_message(TOPIC_HAPTICS, HapticsSample(
        t=t, hip1=[0.5, 0.1], hip1_vel=z, hip2=z, hip2_vel=z, nip=z, nip_vel=z, f_h1n=z, f_h2n=z, f_on=z, f_d1=z,
        f_d2=z, user_intent=z, assistant_intent=z, command=z, assistant_active=True), t=t)
    log.write_message(TOPIC_CHAIR, ChairSample(
        t=t, pose=[t, 0.0, 0.0], odom_pose=[t, 0.0, 0.0], velocity=[0.5, 0.0], imu_yaw_rate=0.0, collisions=0,
        in_contact=False, clearance_m=1.0), t=t)
    log.write_pose(TOPIC_POSE, np.array([t, 0.0, 0.0]), t=t)
    if beams and round(t / TICK_S) % 2 == 0:
        ranges = 1.0 + 4.0 * np.random.default_rng(round(t * 100)).random(beams)
        log.write_scan(TOPIC_SCAN, LaserScan(ranges, -np.pi, 2 * np.pi / beams, 0.05, 20.0, stamp=t))


def _read_cut(path: Path):
    with pytest.warns(RecoveredLogWarning, match="cut short"):
        return read_session(path)


# ------------------------------------------------------------------------------------------
# What a kill loses
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("beams", [0, 1081])  # no lasers (25 kB/s) · the lab's three merged (≈ 85 kB/s)
def test_a_kill_at_any_moment_loses_at_most_the_open_half_second(tmp_path: Path, beams: int) -> None:
    """The partial file as a SIGKILL would leave it (everything handed to the OS), taken after
    every tick of 4 s (eight chunks): the recovered log always reaches within MAX_LOSS_S of the
    last message."""
    path = tmp_path / "s.mcap"
    losses = []
    with SessionWriter(path, INFO) as log:
        for i in range(1, 81):
            t = i * TICK_S
            _write_tick(log, t, beams=beams)
            if i < 12:
                continue  # the first chunk is not out yet: nothing to recover (an InputError, below)
            cut = tmp_path / "cut.mcap"
            shutil.copyfile(log.partial, cut)
            recovered = _read_cut(cut)
            losses.append(t - recovered.haptics["t"][-1])
            assert recovered.recovered.startswith("cut short: recovered")
    assert max(losses) <= MAX_LOSS_S + 1e-9, f"worst loss {max(losses):.2f} s"
    assert max(losses) <= 1.0


def test_a_log_cut_before_its_first_chunk_is_a_one_line_error(tmp_path: Path) -> None:
    with SessionWriter(tmp_path / "s.mcap", INFO) as log:
        _write_tick(log, TICK_S, beams=16)
        shutil.copyfile(log.partial, tmp_path / "cut.mcap")
    with pytest.raises(InputError, match="cut.mcap: not a readable MCAP session log.*first chunk"):
        read_session(tmp_path / "cut.mcap")


def test_a_process_that_dies_without_closing_leaves_a_readable_partial(tmp_path: Path) -> None:
    """os._exit: no close, no atexit, no buffers flushed by Python — only what the writer handed over."""
    written_s = 4.3
    script = textwrap.dedent(f"""
        import os
        from pathlib import Path
        from tandem.chair_runtime.recording import SessionWriter
        from tests.test_crash_logs import INFO, TICK_S, _write_tick
        log = SessionWriter(Path({str(tmp_path / "s.mcap")!r}), INFO)
        for i in range(1, round({written_s} / TICK_S) + 1):
            _write_tick(log, i * TICK_S, beams=1081)
        os._exit(0)
    """)
    subprocess.run([PYTHON, "-c", script], check=True, timeout=120, cwd=Path(__file__).parents[1])
    assert not (tmp_path / "s.mcap").exists()
    log = _read_cut(tmp_path / "s.mcap.partial")
    assert log.haptics["t"][-1] >= written_s - MAX_LOSS_S - 1e-9
    assert log.info == INFO


# ------------------------------------------------------------------------------------------
# Temporary name, no-clobber rename
# ------------------------------------------------------------------------------------------
def test_the_writer_writes_a_partial_file_and_renames_it_when_finished(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with SessionWriter(path, INFO) as log:
        _write_tick(log, TICK_S, beams=16)
        assert log.partial == tmp_path / "s.mcap.partial" and log.partial.exists() and not path.exists()
    assert path.exists() and not log.partial.exists()
    assert read_session(path).recovered is None


def test_an_existing_log_is_never_written_over(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    path.write_bytes(b"an earlier log")
    with pytest.raises(InputError, match="s.mcap exists"):
        SessionWriter(path, INFO)
    assert path.read_bytes() == b"an earlier log" and list(tmp_path.iterdir()) == [path]


def test_a_log_that_appears_while_recording_is_kept_and_so_is_ours(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    log = SessionWriter(path, INFO)
    _write_tick(log, TICK_S, beams=16)
    path.write_bytes(b"someone else's")
    with pytest.raises(InputError, match=r"s.mcap appeared while recording.*s.mcap.partial"):
        log.close()
    assert path.read_bytes() == b"someone else's"
    assert read_session(tmp_path / "s.mcap.partial").recovered is None  # finished, under its partial name


def test_replace_is_atomic_and_only_once_finished(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    path.write_bytes(b"an earlier log")
    log = SessionWriter(path, INFO, exist="replace")
    _write_tick(log, TICK_S, beams=16)
    assert path.read_bytes() == b"an earlier log"
    log.close()
    assert read_session(path).info == INFO and not log.partial.exists()


def test_rename_picks_a_free_name_now_and_at_close(tmp_path: Path) -> None:
    path = tmp_path / "demo-20260101-000000.mcap"
    path.write_bytes(b"taken")
    log = SessionWriter(path, INFO, exist="rename")
    assert log.path == tmp_path / "demo-20260101-000000-2.mcap"
    log.path.write_bytes(b"taken meanwhile")
    log.close()
    assert log.path == tmp_path / "demo-20260101-000000-3.mcap" and read_session(log.path).info == INFO
    assert path.read_bytes() == b"taken" and (tmp_path / "demo-20260101-000000-2.mcap").read_bytes() == b"taken meanwhile"


def test_a_killed_runs_partial_is_never_reused(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    (tmp_path / "s.mcap.partial").write_bytes(b"a killed run's log")
    with SessionWriter(path, INFO) as log:
        assert log.partial == tmp_path / "s.mcap.2.partial"
    assert (tmp_path / "s.mcap.partial").read_bytes() == b"a killed run's log" and path.exists()


def test_a_chair_recording_whose_name_is_taken_gets_a_new_one(tmp_path: Path, monkeypatch) -> None:
    from tandem.chair_runtime.runtime import ChairRuntime, RuntimeConfig
    from tandem.chair_runtime.runtime import time as runtime_time
    from tandem.chair_runtime.session import SessionConfig
    from tandem.chair_runtime.transport import TransportConfig, free_tcp_port

    monkeypatch.setattr(runtime_time, "strftime", lambda fmt: "20260101-000000")
    taken = tmp_path / "demo-20260101-000000.mcap"
    taken.write_bytes(b"an earlier recording")
    rc = RuntimeConfig(session=SessionConfig(laps=1000, assist="human"), camera=False, localise=False,
                       recordings_dir=tmp_path)
    transport = TransportConfig.loopback(f"crash-{os.getpid()}", listen_port=free_tcp_port())
    with ChairRuntime(rc, transport, clock=lambda: 100.0, lockstep=True) as rt:
        assert rt.start_recording("demo").ok
        rt.step()
        assert rt.stop_recording().ok
    assert rt.last_recording == tmp_path / "demo-20260101-000000-2.mcap"
    assert taken.read_bytes() == b"an earlier recording" and read_session(rt.last_recording).info.phase == "demo"


# ------------------------------------------------------------------------------------------
# `tandem sim --out` killed, terminated, interrupted
# ------------------------------------------------------------------------------------------
def _sim(out: Path, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    return subprocess.Popen([PYTHON, "-m", "tandem.console.cli", "sim", "--laps", "3", "--no-progress", "--out", str(out),
                             *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True, preexec_fn=sigint_as_at_a_terminal)


def _wait_for(proc: subprocess.Popen, done, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        if proc.poll() is not None:
            raise AssertionError(f"sim ended before {what}: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no {what} within {timeout_s:g} s")
        time.sleep(0.2)


def _grown(partial: Path, size: int = 150_000):  # a few 0.5 s chunks (≈ 30–50 kB each, compressed)
    return lambda: partial.exists() and partial.stat().st_size > size


def _has_a_lap(partial: Path):
    def done() -> bool:
        if not _grown(partial, 400_000)():  # ≈ 25 s of session: do not read the file for nothing
            return False
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RecoveredLogWarning)
            return bool(read_session(partial).laps)
    return done


@pytest.mark.slow
def test_a_killed_sim_leaves_a_partial_log_every_tool_opens(tmp_path: Path, capsys) -> None:
    """SIGKILL once the first lap is in the file: metrics, train, evaluate and review read what was saved."""
    out = tmp_path / "x.mcap"
    partial = tmp_path / "x.mcap.partial"
    proc = _sim(out)
    _wait_for(proc, _has_a_lap(partial), 300, "lap in the partial log")
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert not out.exists()
    log = _read_cut(partial)
    # killed before its third and last lap; under load the sim can finish a second one before the
    # poll above has read the first out of the growing file
    assert 1 <= len(log.laps) < 3 and log.laps[-1].t < log.haptics["t"][-1]

    other = tmp_path / "other.mcap"
    tiny_session(other, seed=0)
    model = tmp_path / "m.npz"
    for args in (["metrics", partial], ["train", partial, "--out", tmp_path / "own.npz"],
                 ["train", other, "--out", model], ["evaluate", model, partial],
                 ["review", partial, "--no-serve", "--port", "0"]):
        code = main([str(a) for a in args])
        err = capsys.readouterr().err
        assert code == 0, (args, err)
        if partial in args:
            assert err.count("x.mcap.partial: cut short: recovered") == 1, (args, err)
            assert "Traceback" not in err


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code", "said"), [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_sigterm_and_sigint_finish_the_log(tmp_path: Path, sig: int, code: int, said: str) -> None:
    out = tmp_path / "x.mcap"
    proc = _sim(out)
    _wait_for(proc, _grown(tmp_path / "x.mcap.partial"), 120, "partial log")
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert stderr.strip().splitlines()[-1] == f"tandem sim: {said}" + (" (SIGTERM)" if sig == signal.SIGTERM else "")
    assert f"wrote {out} (stopped early)" in stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 100
    assert read_session(out).recovered is None


@pytest.mark.slow
def test_an_existing_log_survives_a_killed_run_and_a_refusal(tmp_path: Path, capsys) -> None:
    out = tmp_path / "x.mcap"
    with SessionWriter(out, INFO) as log:
        _write_tick(log, TICK_S, beams=16)
    earlier = out.read_bytes()

    assert main(["sim", "--out", str(out), "--laps", "1", "--max-lap-time", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == f"tandem sim: error: {out} exists: pass --force to replace it\n"
    assert out.read_bytes() == earlier and sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]

    proc = _sim(out, "--force")
    _wait_for(proc, _grown(tmp_path / "x.mcap.partial"), 120, "partial log")
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert out.read_bytes() == earlier
    killed = (tmp_path / "x.mcap.partial").read_bytes()

    assert main(["sim", "--out", str(out), "--laps", "1", "--max-lap-time", "1", "--no-progress", "--force"]) == 0
    assert read_session(out).info.software_version != "test"  # replaced, by a finished run
    assert (tmp_path / "x.mcap.partial").read_bytes() == killed  # the killed run's log is kept
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap", "x.mcap.partial"]


# ------------------------------------------------------------------------------------------
# Output into a missing folder: created, by every command that writes a file
# ------------------------------------------------------------------------------------------
def test_every_output_file_goes_into_a_missing_folder(tmp_path: Path, capsys) -> None:
    session = tmp_path / "demo.mcap"
    tiny_session(session, seed=0)
    assert main(["map", "lab", "--out", str(tmp_path / "maps"), "--resolution", "0.2"]) == 0
    runs = {
        "sim": ["sim", "--out", "{out}.mcap", "--laps", "1", "--max-lap-time", "0.5", "--no-progress"],
        "train": ["train", str(session), "--out", "{out}.npz"],
        "metrics": ["metrics", str(session), "--csv", "{out}.csv"],
        "review": ["review", str(tmp_path / "new" / "sim" / "x.mcap"), "--no-serve", "--port", "0",
                   "--export-html", "{out}.html"],  # the sim's log: review needs its world
        "render": ["map", "render", str(tmp_path / "maps" / "lab.yaml"), "--out", "{out}.png"],
    }
    for name, args in runs.items():
        out = tmp_path / "new" / name / "x"
        argv = [a.format(out=out) for a in args]
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 0 and "Traceback" not in err, (name, err)
        assert len(list(out.parent.iterdir())) == 1, name


@pytest.mark.slow
def test_sigterm_stops_the_chair_in_order_and_finishes_its_recording(tmp_path: Path) -> None:
    """`tandem chair --sim` recording on a console's request, then SIGTERM (systemctl stop): the
    recording is a finished log under its own name, no partial left."""
    from tandem.chair_runtime import protocol as p
    from tandem.chair_runtime.transport import ConsoleLink, TransportConfig, free_tcp_port
    from tests.helpers import ask

    port, chair_id = free_tcp_port(), f"crash-{os.getpid()}"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])}
    proc = subprocess.Popen([PYTHON, "-m", "tandem.console.cli", "chair", "--sim", "--no-camera", "--chair-id", chair_id,
                             "--listen", f"tcp/127.0.0.1:{port}", "--recordings", str(tmp_path), "--duration", "300"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
    try:
        with ConsoleLink(TransportConfig.loopback(chair_id, connect_port=port)) as console:
            assert console.wait_for_chair(timeout_s=60)
            assert ask(console, "recording", p.RecordingRequest(sender="ot1", action="start", label="demo"),
                       timeout_s=30).ok
            partials = lambda: [f for f in tmp_path.iterdir() if f.name.endswith(".partial")]  # noqa: E731
            _wait_for(proc, lambda: any(f.stat().st_size > 60_000 for f in partials()), 120, "recording")
            proc.send_signal(signal.SIGTERM)
            _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    (log_path,) = tmp_path.iterdir()
    assert log_path.name.startswith("demo-") and log_path.suffix == ".mcap"
    with open(log_path, "rb") as f:
        assert make_reader(f).get_summary() is not None
    log = read_session(log_path)
    assert log.recovered is None and log.haptics["t"].size > 20
