"""The assistant console: a viser page that watches one chair over Zenoh and drives its HIP2.

Zenoh callbacks only fill latest-value slots (states also go into a small inbox, so the density
and the command plot see every sample, not only the newest); one view thread redraws the scene
at 20 Hz from them, the heatmap at 1 Hz and the command plot at 4 Hz, and one input thread publishes the joystick at 50 Hz while it is held (steadily, so the
chair's 200 ms watchdog stays fed; when the pad is released it stops, and the chair lets go of
HIP2 after 200 ms). Many browsers may watch one console; every page shows the same scene.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
import viser

from chair_runtime.protocol import (
    AssistantInput,
    AssistSource,
    CameraFrame,
    ChairState,
    CombinedScan,
    EStop,
    Feedback,
    LapEvent,
    MapRequest,
    Message,
    ModeRequest,
    Particles,
    RecordingRequest,
    StatusRequest,
    TakeOverRequest,
    TrainRequest,
)
from chair_runtime.transport import ConsoleLink, Inbox, Latest, QueryTimeout, TransportConfig, TransportError
from map_tools.errors import InputError
from chair_runtime.density import DensityGeometry
from webui.panels import (CameraPanel, CommandHistory, CommandPlot, ControlPanel, HeatmapPanel, JoystickPad,
                          LapPanel, LiveDensity, StatusPanel)
from webui.scene import Z_PARTICLES, ChairLayer, MapLayer, PolylineLayer, ScanLayer, set_top_down_view, Z_TRAJECTORY

VIEW_PERIOD_S = 0.05
INPUT_PERIOD_S = 0.02  # 50 Hz assistant input while the pad is held
TRAIL_POINTS = 1200  # 60 s at 20 Hz
HEATMAP_EVERY = 20  # view ticks between heatmap redraws: 1 Hz (smoothing + PNG encode is ~ms)
PLOT_EVERY = 5  # view ticks between command-plot updates: 4 Hz


def scan_points_in_map(scan: CombinedScan, pose: np.ndarray) -> np.ndarray:
    """Finite returns of a base_link scan as (n, 2) map-frame points at ``pose``."""
    pts = scan.to_scan().points()
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]], axis=-1)


class ConsoleApp:
    """One console: a Zenoh link to chair ``transport.chair_id`` and a viser server on ``port``."""

    def __init__(self, transport: TransportConfig, *, host: str = "127.0.0.1", port: int = 8080,
                 sender: str = "console", connect_timeout_s: float = 30.0) -> None:
        self.transport = transport
        self.host, self.port, self.sender = host, port, sender
        self.connect_timeout_s = connect_timeout_s
        self.link = ConsoleLink(transport)
        self.state: Latest[ChairState] = Latest()
        self.scan: Latest[CombinedScan] = Latest()
        self.particles: Latest[Particles] = Latest()
        self.camera: Latest[CameraFrame] = Latest()
        self.laps: Inbox[LapEvent] = Inbox()
        self.states: Inbox[ChairState] = Inbox(maxlen=256)  # every sample, for density and plot
        self.server: viser.ViserServer | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._hip: np.ndarray | None = None  # the pad's HIP while held
        self._hip_lock = threading.Lock()
        self._seq = 0
        self.inputs_sent = 0
        self._state_times: deque[float] = deque(maxlen=100)

    # -- lifetime ------------------------------------------------------------------------------------
    def __enter__(self) -> ConsoleApp:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        link = self.link.open()
        if not link.wait_for_chair(timeout_s=self.connect_timeout_s):
            link.close()
            raise InputError(f"console: chair {self.transport.chair_id!r} not reachable at "
                             f"{', '.join(self.transport.connect) or 'the configured endpoints'} "
                             f"within {self.connect_timeout_s:g} s")
        grid = self._query_retry("map", MapRequest(sender=self.sender)).to_grid()
        for name, slot in (("state", self._on_state), ("scan", self.scan), ("particles", self.particles),
                           ("camera", self.camera), ("lap", self.laps)):
            link.subscribe(name, slot)
        self.server = server = viser.ViserServer(host=self.host, port=self.port, label="Tandem console")
        self.grid = grid
        self.map_layer = MapLayer(server, grid)
        self.trail = PolylineLayer(server, "/trajectory", z=Z_TRAJECTORY, color=(40, 110, 220), thickness=0.04)
        self.chair = ChairLayer(server)
        self.scan_layer = ScanLayer(server)
        self.particle_cloud = server.scene.add_point_cloud(
            "/particles", np.zeros((1, 3), np.float32) - [0, 0, 10], (250, 150, 30), point_size=0.06)
        x0, x1, y0, _ = grid.extent
        server.gui.add_markdown(f"## Tandem · chair `{self.transport.chair_id}`")
        self.status_panel = StatusPanel(server)
        self.controls = ControlPanel(server, on_mode=self.set_mode, on_takeover=self.take_over,
                                     on_estop=self.estop, on_record=self.record, on_train=self.train)
        self.lap_panel = LapPanel(server)
        self.density = LiveDensity(DensityGeometry.from_grid(grid))
        self.heatmap = HeatmapPanel(server, self.map_layer, self.density)
        self.history = CommandHistory()
        self.command_plot = CommandPlot(server, self.history)
        self.camera_panel = CameraPanel(server)
        # below the map's left corner: on screen in the top-down view, clear of the GUI panel on the right
        self.pad = JoystickPad(server, self._on_pad, centre=(x0 + 1.0, y0 - 1.5), radius=1.0)

        @server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            set_top_down_view(server, grid, client)

        for name, target in (("view", self._view_loop), ("input", self._input_loop)):
            th = threading.Thread(target=target, name=f"tandem-console-{name}", daemon=True)
            th.start()
            self._threads.append(th)

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads.clear()
        if self.server is not None:
            self.server.stop()
            self.server = None
        self.link.close()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # -- requests ------------------------------------------------------------------------------------
    def _query_retry(self, name: str, request: Message, timeout_s: float = 10.0) -> Message:
        """A queryable just declared may not have reached us yet: ask until answered."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self.link.query(name, request, timeout_s=1.0)
            except QueryTimeout:
                if time.monotonic() > deadline:
                    raise

    def _ask(self, name: str, request: Message) -> str:
        try:
            reply = self.link.query(name, request, timeout_s=2.0)
        except TransportError as exc:
            text = f"**{name} failed:** {exc}"
        else:
            text = f"{'✔' if reply.ok else '✘'} {reply.reason or name}"
            if hasattr(self, "controls"):
                self.controls.set_recording(reply.recording)
        if hasattr(self, "controls"):
            self.controls.reply.content = text
        return text

    def set_mode(self, assist: AssistSource, feedback: Feedback) -> str:
        return self._ask("mode", ModeRequest(sender=self.sender, assist=assist, feedback=feedback))

    def take_over(self) -> str:
        return self._ask("takeover", TakeOverRequest(sender=self.sender))

    def record(self, start: bool) -> str:
        return self._ask("recording", RecordingRequest(sender=self.sender, action="start" if start else "stop",
                                                       label="demonstration"))

    def train(self) -> str:
        return self._ask("train", TrainRequest(sender=self.sender, recording="last"))

    def status(self) -> str:
        return self._ask("status", StatusRequest(sender=self.sender))

    def estop(self, engaged: bool) -> None:
        self.link.publish("estop", EStop(sender=self.sender, engaged=engaged, reason="console button" if engaged else ""))

    # -- the joystick ---------------------------------------------------------------------------------
    def _on_pad(self, hip: np.ndarray | None) -> None:
        with self._hip_lock:
            self._hip = None if hip is None else np.asarray(hip, dtype=float)

    def _input_loop(self) -> None:
        """50 Hz while held, nothing when released; HIP velocity by finite difference."""
        from chair_runtime.runtime import run_periodic

        last: np.ndarray | None = None

        def step(_: float) -> None:
            nonlocal last
            with self._hip_lock:
                hip = self._hip
            if hip is None:
                last = None
                return
            vel = np.zeros(2) if last is None else (hip - last) / INPUT_PERIOD_S
            last = hip
            self._seq += 1
            self.link.publish("assistant_input", AssistantInput(
                t=time.monotonic(), sender=self.sender, seq=self._seq,
                hip=[float(hip[0]), float(hip[1])], hip_vel=[float(vel[0]), float(vel[1])]))
            self.inputs_sent += 1

        run_periodic(INPUT_PERIOD_S, step, self._stop)

    # -- the view -------------------------------------------------------------------------------------
    def _on_state(self, state: ChairState) -> None:
        self._state_times.append(time.monotonic())
        self.state(state)
        self.states(state)

    @property
    def state_rate_hz(self) -> float:
        """State messages per second over the last 100 (0 before two)."""
        ts = list(self._state_times)
        if len(ts) < 2 or ts[-1] == ts[0]:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])

    def _view_loop(self) -> None:
        from chair_runtime.runtime import run_periodic

        trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        seen = {"state": 0, "scan": 0, "particles": 0, "camera": 0}
        ticks = 0

        def fresh(name: str, slot: Latest) -> bool:
            if slot.count == seen[name]:
                return False
            seen[name] = slot.count
            return True

        def step(_: float) -> None:
            nonlocal ticks
            ticks += 1
            state = self.state.get()
            for lap in self.laps.drain():
                self.status_panel.lap(lap)
                self.lap_panel.lap(lap)
            for s in self.states.drain():
                self.density.add(np.asarray(s.pose), float(np.hypot(*s.hip2)))
                self.history.add(s)
            if ticks % HEATMAP_EVERY == 0:
                self.heatmap.render()
            if ticks % PLOT_EVERY == 0:
                self.command_plot.update()
            if state is not None and fresh("state", self.state):
                pose = np.asarray(state.pose)
                self.chair.update(pose)
                self.pad.show_force(np.asarray(state.f_d2))
                trail.append((pose[0], pose[1]))
                if state.seq % 5 == 0 and len(trail) > 1:
                    self.trail.update(np.asarray(trail))
                if fresh("scan", self.scan):
                    self.scan_layer.update(scan_points_in_map(self.scan.get(), pose))
            if fresh("particles", self.particles):
                poses = np.asarray(self.particles.get().poses, dtype=np.float32).reshape(-1, 3)
                pts = np.zeros((max(len(poses), 1), 3), np.float32)
                pts[: len(poses), :2] = poses[:, :2]
                pts[:, 2] = Z_PARTICLES
                self.particle_cloud.points = pts
            if fresh("camera", self.camera):
                self.camera_panel.update(self.camera.get().jpeg)
            rejected = sum(self.link.rejected.values())
            me = state is not None and state.health.controller == self.sender
            self.status_panel.update(state, connected=self.link.wait_for_chair(timeout_s=0.0),
                                     rejected=rejected, state_rate_hz=self.state_rate_hz, controller_is_me=me)

        run_periodic(VIEW_PERIOD_S, step, self._stop)
