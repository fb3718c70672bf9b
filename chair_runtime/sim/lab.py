"""The simulated ARTA lab behind the chair's one seam, and the simulated people beside it.

:class:`SimChairIO` is a :class:`~chair_runtime.chair_io.ChairIO`: the chair, its three lasers
(unsynchronised, motion-compensated by the combiner as on the real chair) and its front camera on
any map. :class:`SimulatedPeople` — the user and the assistant — are an input source of their own:
they look at the world and push their devices; the chair never reaches into them.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

import numpy as np
import numpy.typing as npt

from tandem.chair_runtime.chair_io import ChairReading
from tandem.chair_runtime.control import AssistantIntent
from tandem.chair_runtime.footprint import ChairParams
from tandem.chair_runtime.localisation.combiner import LaserCombiner
from tandem.chair_runtime.scan import LaserScan
from tandem.chair_runtime.sim.chair import SimulatedChair
from tandem.chair_runtime.sim.lasers import ARTA_RIG, ChairLaserRig, scan_lasers
from tandem.chair_runtime.sim.overrides import Overrides
from tandem.chair_runtime.sim.people import AssistantParams, Observation, SimulatedAssistant, SimulatedUser, UserParams
from tandem.map_tools.grid import OccupancyGrid
from tandem.map_tools.tracks import Track

if TYPE_CHECKING:
    from tandem.chair_runtime.sim.camera import FrontCamera

LASER_STAGGER_STEPS = 1  # physics steps between consecutive lasers' scans (unsynchronised lasers)
CAMERA_DT = 1.0 / 15.0  # s: 15 fps

# Deterministic, independent random streams per concern, so e.g. turning the camera on does
# not change the people's noise.
STREAMS = ("chair", "lasers", "user", "assistant", "localisation")


def session_rngs(seed: int, subject: int) -> dict[str, np.random.Generator]:
    """One generator per concern of a session, from its seed and its subject."""
    seeds = np.random.SeedSequence([seed, subject])
    return {name: np.random.default_rng(seeds.spawn(1)[0]) for name in STREAMS}


@dataclass
class Setting:
    """Where a session takes place: the world, the track, and how the camera sees it; and the map
    the chair localises on, when the world has changed since the map was made."""

    name: str
    grid: OccupancyGrid  # the world as it is: what the lasers and the camera see, what the chair hits
    track: Track
    colours: np.ndarray | None = None
    heights: np.ndarray | None = None
    map_grid: OccupancyGrid | None = None  # the chair's map of it; None: the world itself

    @property
    def map(self) -> OccupancyGrid:
        """The map the chair localises on."""
        return self.grid if self.map_grid is None else self.map_grid


class SimChairIO:
    """The simulated chair as the runtime drives a real one (the :class:`ChairIO` seam).

    The world moves only in :meth:`advance`, under the last command sent; every scan period of
    its lasers (the ARTA's: 0.1 s, the URGs' 10 Hz) it leaves a combined scan for
    :meth:`new_scan`. Ground truth (``chair.pose``, :meth:`teleport`, the camera) is the
    simulator's own and is not part of the seam."""

    ground_truth = True  # ``reading().pose`` is the true pose in the map

    def __init__(self, setting: Setting, *, chair: ChairParams, rngs: Mapping[str, np.random.Generator],
                 camera: bool = False, lasers: ChairLaserRig = ARTA_RIG) -> None:
        self.setting = setting
        self.grid, self.track = setting.grid, setting.track
        self.params = chair
        self.chair = SimulatedChair(self.grid, chair, pose=setting.track.start_pose, rng=rngs["chair"])
        self._laser_rng = rngs["lasers"]
        self.lasers = list(lasers.lasers)
        self._scan_dt = lasers.scan_period
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque(
            maxlen=LASER_STAGGER_STEPS * len(self.lasers) + 1)
        self._next_scan = 0.0
        self.combiner = LaserCombiner(lasers.poses_by_frame(), range_noise=lasers.range_noise)
        self.t = 0.0
        self._command = np.zeros(2)
        self.camera = None
        self._camera_due = 0.0
        self._jpeg: bytes | None = None
        if camera:
            from tandem.chair_runtime.sim.camera import FrontCamera  # OpenCV: only when a camera is asked for

            self.camera = FrontCamera(self.grid, colours=setting.colours, heights=setting.heights)
        self._scan = self._sense()  # the first scans at t = 0, so every observation has one

    # -- the seam -------------------------------------------------------------------------------------
    def send_command(self, command: npt.ArrayLike) -> tuple[float, float]:
        self._command = np.asarray(command, dtype=float)
        return float(self._command[0] * self.params.v_max), float(self._command[1] * self.params.w_max)

    def advance(self, dt: float) -> None:
        self.chair.move(self._command, dt)
        self.t += dt
        scan = self._sense()
        if scan is not None:
            self._scan = scan

    def reading(self) -> ChairReading:
        return self.chair.state()

    def new_scan(self) -> LaserScan | None:
        scan, self._scan = self._scan, None
        return scan

    def stale_reason(self) -> str:
        return ""  # wired to the simulator: never stale

    def counters(self) -> dict[str, int]:
        return {}

    def close(self) -> None:
        self._command = np.zeros(2)

    # -- the simulator's own --------------------------------------------------------------------------
    def teleport(self, pose: np.ndarray) -> None:
        """Move the chair without its sensors noticing (a kidnapped-robot test)."""
        self.chair.teleport(pose)

    def render_jpeg(self) -> bytes:
        """The front camera's view from the chair's true pose now (a camera is required)."""
        if self.camera is None:
            raise RuntimeError("SimChairIO made without a camera")
        return self.camera.render_jpeg(self.chair.pose)

    def camera_view(self) -> _CameraView:
        """The front camera as a live runtime publishes it (a camera is required)."""
        if self.camera is None:
            raise RuntimeError("SimChairIO made without a camera")
        return _CameraView(self)

    def camera_frame(self) -> bytes | None:
        """A frame at the camera's own rate (CAMERA_DT of simulated time), else None."""
        if self.camera is None or self.t + 1e-9 < self._camera_due:
            return None
        self._camera_due += CAMERA_DT
        return self.render_jpeg()

    def _sense(self) -> LaserScan | None:
        """Every scan period: the lasers' latest scans, combined, motion-compensated to now.

        The lasers are not synchronised: laser k scanned (n − 1 − k)·LASER_STAGGER ago, from
        where the chair was then. Each is cast from that past pose (one batched ray cast) and
        stamped with its time; the combiner moves them to now with the odometry poses at those
        stamps, as on the real chair. Each laser is simulated at the combiner's rate: the
        LMS-200's faster scans would be superseded before the next combination anyway.
        """
        self._history.append((self.t, self.chair.pose.copy(), self.chair.odometry_pose.copy()))
        if self.t + 1e-9 < self._next_scan:
            return None
        self._next_scan += self._scan_dt
        n = len(self.lasers)
        past = [self._history[max(0, len(self._history) - 1 - (n - 1 - k) * LASER_STAGGER_STEPS)] for k in range(n)]
        scans = scan_lasers(self.lasers, self.grid, [p[1] for p in past], [p[0] for p in past], self._laser_rng)
        return self.combiner.combine(
            scans, scan_poses=[p[2] for p in past], target_pose=self.chair.odometry_pose, stamp=self.t,
        )


class _CameraView:
    """The simulated front camera seen from outside: its size and what it sees now, rendered in a
    process of its own.

    Why a process: a real camera makes its frames outside the runtime's interpreter, and the
    simulated one's ray casting, run on the runtime's camera thread, took a fifth of the chair
    process's GIL and doubled the 40 Hz I/O step's wall time under load (p90 12 → 23 ms in the
    fault rig's flood). The renderer is started on the first frame (spawned: never fork a process
    holding Zenoh sessions), is sent the chair's pose and answers with the JPEG; it exits when
    closed or when this process goes (its pipe closes)."""

    def __init__(self, lab: SimChairIO) -> None:
        self._lab = lab
        self.width, self.height = lab.camera.width, lab.camera.height
        self._conn: Connection | None = None
        self._proc: BaseProcess | None = None

    def render_jpeg(self) -> bytes:
        pose = np.array(self._lab.chair.pose, dtype=float)
        if self._conn is None:
            ctx = mp.get_context("spawn")
            self._conn, child = ctx.Pipe()
            self._proc = ctx.Process(target=_render_frames, args=(self._lab.camera, child),
                                     name="tandem-camera", daemon=True)
            self._proc.start()
            child.close()
        try:
            self._conn.send(pose)
            reply = self._conn.recv()
        except (EOFError, OSError) as exc:
            code = self._proc.exitcode if self._proc is not None else None
            self.close()  # the next frame starts a new renderer
            raise RuntimeError(f"camera renderer process exited (exit code {code}): {exc}") from None
        if isinstance(reply, str):
            raise RuntimeError(f"camera renderer: {reply}")
        return reply

    def close(self) -> None:
        conn, proc, self._conn, self._proc = self._conn, self._proc, None, None
        if conn is not None:
            try:
                conn.send(None)
            except (OSError, EOFError):
                pass
            conn.close()
        if proc is not None:
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=1.0)


def _render_frames(camera: FrontCamera, conn: Connection) -> None:
    """The renderer process: a pose in, a JPEG (or the error's text) out, until told to stop. At
    normal priority: a simulated camera is not the chair (whose process may have been raised)."""
    if os.nice(0) < 0:
        try:
            os.nice(-os.nice(0))
        except OSError:
            pass
    while True:
        try:
            pose = conn.recv()
        except (EOFError, OSError):
            return  # the runtime is gone
        if pose is None:
            return
        try:
            reply: bytes | str = camera.render_jpeg(pose)
        except Exception as exc:  # noqa: BLE001 — the runtime counts it; the renderer goes on
            reply = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        conn.send(reply)


class SimulatedPeople:
    """The simulated user and (optionally) assistant: one more input source, like a device.

    Each control tick they look at the world — the true pose (they see the room), the measured
    velocity, the combined scan, both devices' positions — and say where their hands pull."""

    def __init__(self, user: SimulatedUser | None, assistant: SimulatedAssistant | None) -> None:
        self.user, self.assistant = user, assistant

    @classmethod
    def draw(cls, track: Track, *, subject: int, assistant_id: int | None, chair: ChairParams,
             rngs: Mapping[str, np.random.Generator], with_user: bool = True,
             overrides: Overrides = Overrides()) -> SimulatedPeople:
        """Subject ``subject`` driving ``track``, helped by assistant ``assistant_id`` (None: alone);
        ``overrides`` replace some of the drawn people's parameters (a sweep's point)."""
        user = (SimulatedUser(track, overrides.user(UserParams.draw(subject)), rngs["user"], v_max=chair.v_max,
                              w_max=chair.w_max) if with_user else None)
        assistant = (SimulatedAssistant(overrides.assistant(AssistantParams.draw(assistant_id)), rngs["assistant"])
                     if assistant_id is not None else None)
        return cls(user, assistant)

    @property
    def user_params(self) -> UserParams:
        return self.user.params if self.user is not None else UserParams()

    @property
    def assistant_params(self) -> AssistantParams:
        return self.assistant.params if self.assistant is not None else AssistantParams()

    def step(self, t: float, reading: ChairReading, scan: LaserScan | None, *, hip1: np.ndarray, hip2: np.ndarray,
             dt: float) -> tuple[np.ndarray | None, AssistantIntent | None]:
        """(the user's intent, the assistant's intent and engagement) after ``dt`` more seconds."""
        obs = Observation(t=t, pose=reading.pose, velocity=reading.odometry_velocity, scan=scan,
                          user_command=hip1, own_command=hip2)
        intent1 = self.user.step(obs, dt) if self.user is not None else None
        if self.assistant is None:
            return intent1, None
        intent2 = self.assistant.step(obs, dt)
        return intent1, AssistantIntent(intent2, self.assistant.engagement)
