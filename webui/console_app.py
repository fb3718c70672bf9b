"""The assistant console: a viser page that watches one chair over Zenoh and drives its HIP2.

The chair on show can change: a Chair dropdown lists the chairs whose liveliness token the console
sees, and picking one releases the current chair, connects to the new one and resets every layer.

Zenoh callbacks only fill latest-value slots (states also go into a small inbox, so the density
and the command plot see every sample, not only the newest); one view thread redraws the scene
at 20 Hz from them, the heatmap at 1 Hz and the command plot at 4 Hz, and one input thread publishes each joystick move at once and repeats it
at 50 Hz while the pad is held (so the chair's 150 ms watchdog stays fed; when the pad is released it stops, and the chair lets go of
HIP2 after 150 ms; "release control" lets go at once). Many browsers may watch one console; every page shows the same scene.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import viser

from tandem.analysis.density import DensityGeometry
from tandem.chair_runtime.periodic import run_periodic
from tandem.chair_runtime.protocol import (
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
    ProtocolError,
    RecordingRequest,
    StatusReply,
    StatusRequest,
    ReleaseRequest,
    TakeOverRequest,
    TrainRequest,
)
from tandem.chair_runtime.transport import ConsoleLink, Inbox, Latest, TransportConfig, TransportError
from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid
from tandem.webui.panels import (CameraPanel, ChairPanel, CommandHistory, CommandPlot, ControlPanel, HeatmapPanel,
                          JoystickPad, LapPanel, LiveDensity, StatusPanel, pad_place)
from tandem.webui.scene import (Z_PARTICLES, Z_TRAJECTORY, Bounds, ChairLayer, MapLayer, PolylineLayer, ScanLayer,
                         handle_names, map_bounds, set_top_down_view, union)

VIEW_PERIOD_S = 0.05
INPUT_PERIOD_S = 0.02  # a held pad repeats its input at 50 Hz; a move is sent at once
MIN_INPUT_DT_S = 0.005  # two moves closer than this do not make a velocity spike
TRAIL_POINTS = 1200  # 60 s at 20 Hz
HEATMAP_EVERY = 20  # view ticks between heatmap redraws: 1 Hz (smoothing + PNG encode is ~ms)
PLOT_EVERY = 5  # view ticks between command-plot updates: 4 Hz
RELEASE_AFTER_S = 0.2  # the chair releases a silent assistant's HIP2 within this
CHAIRS_EVERY = 10  # view ticks between refreshes of the Chair dropdown from liveliness: 2 Hz


def scan_points_in_map(scan: CombinedScan, pose: np.ndarray) -> np.ndarray:
    """Finite returns of a base_link scan as (n, 2) map-frame points at ``pose``."""
    pts = scan.to_scan().points()
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]], axis=-1)


@dataclass
class ChairFeed:
    """One chair's link, its map, and the slots the link's zenoh callbacks fill.

    A switch replaces the whole feed, so a late callback of the old chair can only write into
    slots nobody reads any more."""

    link: ConsoleLink
    grid: OccupancyGrid
    state: Latest[ChairState] = field(default_factory=Latest)
    scan: Latest[CombinedScan] = field(default_factory=Latest)
    particles: Latest[Particles] = field(default_factory=Latest)
    camera: Latest[CameraFrame] = field(default_factory=Latest)
    laps: Inbox[LapEvent] = field(default_factory=Inbox)
    states: Inbox[ChairState] = field(default_factory=lambda: Inbox(maxlen=256))  # every sample: density, plot
    state_times: deque[float] = field(default_factory=lambda: deque(maxlen=100))

    @classmethod
    def connect(cls, transport: TransportConfig, *, sender: str, timeout_s: float) -> ChairFeed:
        """Open a link to ``transport.chair_id``, wait for its liveliness token, fetch its map and
        subscribe to its streams; the link is closed again if any of that fails."""
        link = ConsoleLink(transport).open()
        try:
            if not link.wait_for_chair(timeout_s=timeout_s):
                raise InputError(f"console: chair {transport.chair_id!r} not reachable at "
                                 f"{', '.join(transport.connect) or 'the configured endpoints'} "
                                 f"within {timeout_s:g} s")
            grid = link.query_retry("map", MapRequest(sender=sender), timeout_s=10.0).to_grid()
            feed = cls(link, grid)
            for name, slot in (("state", feed.on_state), ("scan", feed.scan), ("particles", feed.particles),
                               ("camera", feed.camera), ("lap", feed.laps)):
                link.subscribe(name, slot)
            return feed
        except BaseException:
            link.close()
            raise

    def on_state(self, state: ChairState) -> None:
        self.state_times.append(time.monotonic())
        self.state(state)
        self.states(state)

    @property
    def state_rate_hz(self) -> float:
        """State messages per second over the last 100 (0 before two)."""
        ts = list(self.state_times)
        if len(ts) < 2 or ts[-1] == ts[0]:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])


ChairHook = Callable[[str], None]


class ConsoleApp:
    """One console: a viser server on ``port`` showing one chair at a time over Zenoh, starting
    with ``transport.chair_id``; :meth:`switch_chair` (the Chair dropdown) moves it to another."""

    def __init__(self, transport: TransportConfig, *, host: str = "127.0.0.1", port: int = 8080,
                 sender: str | None = None, connect_timeout_s: float = 30.0) -> None:
        # The chair knows a console by the sender its keys end in; with an account, that is the account.
        if transport.user is not None and sender not in (None, transport.user):
            raise InputError(f"console: sender {sender!r} must be the account's user {transport.user!r}: "
                             "a console with an account speaks only as that account")
        self.transport = transport
        self.host, self.port, self.sender = host, port, sender or transport.user or "console"
        self.connect_timeout_s = connect_timeout_s
        self.feed: ChairFeed | None = None
        self.server: viser.ViserServer | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._hip: np.ndarray | None = None  # the pad's HIP while held
        self._hip_lock = threading.Lock()
        self._last_sample: tuple[float, np.ndarray] | None = None  # (time, HIP) last sent
        self._view_lock = threading.RLock()  # one view step, or a switch's swap and dropdown updates
        self._switch_lock = threading.RLock()  # re-entrant: the dropdown's on_update fires inside a switch
        self._switching = threading.Event()  # the pad publishes nothing while set
        self._leave_hooks: list[ChairHook] = []
        self._join_hooks: list[ChairHook] = []
        self._seq = 0  # never reset: a chair we come back to drops inputs whose seq is not newer
        self._session = secrets.randbits(53)  # this console's input session: a restart is a new one
        self.inputs_sent = 0
        self._last_input_t = -math.inf  # monotonic time of the last pad input published
        self.switches = 0

    # -- the chair on show ---------------------------------------------------------------------------
    def _feed(self) -> ChairFeed:
        if self.feed is None:
            raise TransportError("console is not started (use it as a context manager)")
        return self.feed

    @property
    def chair_id(self) -> str:
        return self.transport.chair_id

    @property
    def link(self) -> ConsoleLink:
        return self._feed().link

    @property
    def grid(self) -> OccupancyGrid:
        return self._feed().grid

    @property
    def state(self) -> Latest[ChairState]:
        return self._feed().state

    @property
    def scan(self) -> Latest[CombinedScan]:
        return self._feed().scan

    @property
    def particles(self) -> Latest[Particles]:
        return self._feed().particles

    @property
    def camera(self) -> Latest[CameraFrame]:
        return self._feed().camera

    @property
    def laps(self) -> Inbox[LapEvent]:
        return self._feed().laps

    @property
    def states(self) -> Inbox[ChairState]:
        return self._feed().states

    @property
    def state_rate_hz(self) -> float:
        return self._feed().state_rate_hz

    def chairs(self) -> list[str]:
        """The chairs this console can reach now (their liveliness tokens, seen by the current link)."""
        return self.link.chairs()

    def on_leave_chair(self, hook: ChairHook) -> ChairHook:
        """Call ``hook(chair_id)`` when a switch leaves that chair, before its control is released
        (e.g. stop a device that publishes as this console). Usable as a decorator."""
        self._leave_hooks.append(hook)
        return hook

    def on_join_chair(self, hook: ChairHook) -> ChairHook:
        """Call ``hook(chair_id)`` once a switch shows that chair (or comes back to the old one
        when the new one could not be reached). Usable as a decorator."""
        self._join_hooks.append(hook)
        return hook

    # -- lifetime ------------------------------------------------------------------------------------
    def __enter__(self) -> ConsoleApp:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        self.feed = feed = ChairFeed.connect(self.transport, sender=self.sender, timeout_s=self.connect_timeout_s)
        grid = feed.grid
        self.server = server = viser.ViserServer(host=self.host, port=self.port, label="Tandem console")
        self.map_layer = MapLayer(server, grid)
        self.trail = PolylineLayer(server, "/trajectory", z=Z_TRAJECTORY, color=(40, 110, 220), thickness=0.04)
        self.chair = ChairLayer(server)
        self.scan_layer = ScanLayer(server)
        self.particle_cloud = server.scene.add_point_cloud(
            "/particles", self._particle_points(np.zeros((0, 3))), (250, 150, 30), point_size=0.06)
        self.chair_panel = ChairPanel(server, self.chair_id, self.switch_chair)
        self.status_panel = StatusPanel(server)
        self.controls = ControlPanel(server, on_mode=self.set_mode, on_takeover=self.take_over, on_release=self.release,
                                     on_estop=self.estop, on_record=self.record, on_train=self.train)
        self.lap_panel = LapPanel(server)
        self.density = LiveDensity(DensityGeometry.from_grid(grid))
        self.heatmap = HeatmapPanel(server, self.map_layer, self.density)
        self.history = CommandHistory()
        self.command_plot = CommandPlot(server, self.history)
        self.camera_panel = CameraPanel(server)
        centre, radius = pad_place(map_bounds(grid))
        self.pad = JoystickPad(server, self._on_pad, centre=centre, radius=radius)
        self._reset_view_cursor()

        @server.on_client_connect
        def _(client: viser.ClientHandle) -> None:
            set_top_down_view(server, self.view_bounds, client)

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
        if self.feed is not None:
            self.feed.link.close()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def scene_nodes(self) -> set[str]:
        """Names of the scene nodes the console has drawn now: map and heatmaps, chair, trajectory
        (once two poses are in), scan, particles and the joystick pad."""
        layers = (self.map_layer, self.trail, self.chair, self.scan_layer, self.pad)
        return set().union(*(layer.nodes() for layer in layers), handle_names(self.particle_cloud))

    @property
    def view_bounds(self) -> Bounds:
        """What every page frames: the map's known part and the pad beside it."""
        return union(map_bounds(self.grid), self.pad.bounds)

    @property
    def trail_xy(self) -> np.ndarray:
        """The trajectory's points (n, 2), oldest first: the last poses of the chair on show."""
        return np.array(self._trail, dtype=float).reshape(-1, 2)

    # -- switching chairs ----------------------------------------------------------------------------
    def switch_chair(self, chair_id: str, *, timeout_s: float = 10.0) -> str:
        """Show and drive ``chair_id`` instead of the current chair; what the Chair dropdown calls.

        Safety first: the pad stops publishing and the leave hooks run (devices), then, if this
        console was the chair's assistant, we wait until the chair reports HIP2 released. Then the
        new chair is connected (liveliness token, map, subscriptions); only once that worked is the
        old link closed and every layer and panel that shows chair data reset. If the new chair
        cannot be reached the console stays on the old one (released) and says why. Take over on the
        new chair explicitly: a switch never takes control by itself. Returns what happened."""
        with self._switch_lock:
            old = self.chair_id
            if chair_id == old:
                return f"already on chair {chair_id}"
            try:
                transport = replace(self.transport, chair_id=chair_id)
            except (InputError, ProtocolError) as exc:
                return self._show_chair(old, f"**cannot switch:** {exc}")
            self._switching.set()
            try:
                self._show_chair(old, f"switching to `{chair_id}`…", select=False)
                released = self._release_control()
                try:
                    feed = ChairFeed.connect(transport, sender=self.sender, timeout_s=timeout_s)
                except (InputError, TransportError) as exc:
                    return self._joined(old, f"**could not switch to `{chair_id}`:** {exc}; still on `{old}`")
                with self._view_lock:
                    old_feed, self.feed, self.transport = self.feed, feed, transport
                    self._reset_view()
                old_feed.link.close()
                self.switches += 1
                reply = self._ask_quietly("status", StatusRequest(sender=self.sender))
                self.controls.show_chair(reply)
                left = {None: "", True: f" (released HIP2 of `{old}`)",
                        False: f" (`{old}` did not confirm the release: its watchdog lets go within 150 ms)"}[released]
                return self._joined(chair_id, f"switched from `{old}`{left}")
            finally:
                self._switching.clear()

    def _show_chair(self, chair_id: str, note: str, *, select: bool = True) -> str:
        with self._view_lock:  # not while the view loop refreshes the list
            self.chair_panel.show(chair_id, self.chairs(), note=note, select=select)
        return note

    def _joined(self, chair_id: str, note: str) -> str:
        self._show_chair(chair_id, note)
        for hook in self._join_hooks:
            hook(chair_id)
        return note

    def _release_control(self, timeout_s: float = 2.0) -> bool | None:
        """Let go of the current chair's HIP2: release the pad, run the leave hooks, and if this
        console is the chair's assistant (the last state says so, or the pad published within the
        last second: that state may be older than the take-over) wait until a state received
        after that says HIP2 is released (asked at once; failing that the chair's watchdog lets
        go within 150 ms). None when it did not hold control, False when the chair did not confirm in time."""
        self.pad.release()
        for hook in self._leave_hooks:
            hook(self.chair_id)
        slot = self.state
        seen, last = slot.count, slot.get()
        recently = time.monotonic() - self._last_input_t < 1.0
        if not (recently or (last is not None and last.health.controller == self.sender)):
            return None
        self._ask_quietly("release", ReleaseRequest(sender=self.sender))  # at once; the watchdog is the fallback
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            state = slot.wait(timeout_s=left, after=seen)
            if state is None:
                break
            seen = slot.count
            settled = time.monotonic() - self._last_input_t > RELEASE_AFTER_S  # not a state from before our last input
            if settled and (state.health.assistant_released or state.health.controller != self.sender):
                return True
        return False

    def _reset_view(self) -> None:
        """Another chair: nothing of the old one stays drawn (map, pose, trail, scan, particles,
        heatmap, plots, camera, laps, status, pad), and every open page looks at the new map."""
        grid = self.grid
        self.map_layer.set_grid(grid)
        self.density = LiveDensity(DensityGeometry.from_grid(grid))
        self.heatmap.reset(self.map_layer, self.density)
        self.trail.clear()
        self.chair.reset()
        self.scan_layer.clear()
        self.particle_cloud.points = self._particle_points(np.zeros((0, 3)))
        self.history.clear()
        self.command_plot.update()
        self.camera_panel.reset()
        self.status_panel.reset()
        self.lap_panel.reset()
        self.pad.reset(*pad_place(map_bounds(grid)))
        self._reset_view_cursor()
        if self.server is not None:
            set_top_down_view(self.server, self.view_bounds)

    def _reset_view_cursor(self) -> None:
        self._trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        self._seen = {"state": 0, "scan": 0, "particles": 0, "camera": 0}

    # -- requests ------------------------------------------------------------------------------------
    def _ask_quietly(self, name: str, request: Message) -> StatusReply | None:
        try:
            reply = self.link.query(name, request, timeout_s=2.0)
        except TransportError:
            return None
        return reply if isinstance(reply, StatusReply) else None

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

    def take_over(self, force: bool = False) -> str:
        """Ask for HIP2; refused while another assistant is in control unless ``force`` (logged)."""
        return self._ask("takeover", TakeOverRequest(sender=self.sender, force=force))

    def release(self) -> str:
        """Hand back control: the pad lets go and the chair releases HIP2 now, not at its watchdog."""
        self.pad.release()
        return self._ask("release", ReleaseRequest(sender=self.sender))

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
        """A move goes out at once, from the caller's thread (a haptic channel wants a put's
        latency, not a thread hand-over or a tick's wait); the input thread repeats it."""
        with self._hip_lock:
            self._hip = None if hip is None else np.asarray(hip, dtype=float)
            self._publish_hip()

    def _publish_hip(self) -> None:
        """Send the pad's HIP (under ``_hip_lock``); nothing when released or switching. HIP
        velocity by finite difference over the time between samples."""
        hip = None if self._switching.is_set() else self._hip
        now = time.monotonic()
        last, self._last_sample = self._last_sample, (None if hip is None else (now, hip))
        if hip is None:
            return
        vel = np.zeros(2) if last is None else (hip - last[1]) / max(now - last[0], MIN_INPUT_DT_S)
        self._seq += 1
        self.link.publish("assistant_input", AssistantInput(
            t=now, sender=self.sender, session=self._session, seq=self._seq,
            hip=[float(hip[0]), float(hip[1])], hip_vel=[float(vel[0]), float(vel[1])]))
        self.inputs_sent += 1
        self._last_input_t = now

    def _input_loop(self) -> None:
        """A held pad repeats its input every 20 ms after the last one sent, so the chair's
        watchdog stays fed."""
        while not self._stop.wait(INPUT_PERIOD_S / 4):
            with self._hip_lock:
                if self._hip is not None and time.monotonic() - self._last_input_t >= INPUT_PERIOD_S:
                    self._publish_hip()

    # -- the view -------------------------------------------------------------------------------------
    @staticmethod
    def _particle_points(poses: np.ndarray) -> np.ndarray:
        """Particle poses as cloud points just above the map; none → one point below the floor."""
        poses = np.asarray(poses, dtype=np.float32).reshape(-1, 3)
        pts = np.zeros((max(len(poses), 1), 3), np.float32)
        pts[: len(poses), :2] = poses[:, :2]
        pts[:, 2] = Z_PARTICLES if len(poses) else -10.0
        return pts

    def _view_loop(self) -> None:
        ticks = 0

        def step(_: float) -> None:
            nonlocal ticks
            ticks += 1
            with self._view_lock:
                self._view_step(ticks)

        run_periodic(VIEW_PERIOD_S, step, self._stop)

    def _fresh(self, name: str, slot: Latest) -> bool:
        if slot.count == self._seen[name]:
            return False
        self._seen[name] = slot.count
        return True

    def _view_step(self, ticks: int) -> None:
        feed = self._feed()
        state = feed.state.get()
        for lap in feed.laps.drain():
            self.status_panel.lap(lap)
            self.lap_panel.lap(lap)
        for s in feed.states.drain():
            self.density.add(np.asarray(s.pose), float(np.hypot(*s.hip2)))
            self.history.add(s)
        if ticks % HEATMAP_EVERY == 0:
            self.heatmap.render()
        if ticks % PLOT_EVERY == 0:
            self.command_plot.update()
        if ticks % CHAIRS_EVERY == 0 and not self._switching.is_set():
            self.chair_panel.show(self.chair_id, feed.link.chairs())
        if state is not None and self._fresh("state", feed.state):
            pose = np.asarray(state.pose)
            self.chair.update(pose)
            self.pad.show_force(np.asarray(state.f_d2))
            self._trail.append((pose[0], pose[1]))
            if state.seq % 5 == 0 and len(self._trail) > 1:
                self.trail.update(np.asarray(self._trail))
            if self._fresh("scan", feed.scan):
                self.scan_layer.update(scan_points_in_map(feed.scan.get(), pose))
        if self._fresh("particles", feed.particles):
            self.particle_cloud.points = self._particle_points(np.asarray(feed.particles.get().poses))
        if self._fresh("camera", feed.camera):
            self.camera_panel.update(feed.camera.get().jpeg)
        me = state is not None and state.health.controller == self.sender
        self.status_panel.update(state, connected=feed.link.wait_for_chair(timeout_s=0.0),
                                 rejected=sum(feed.link.rejected.values()), state_rate_hz=feed.state_rate_hz,
                                 controller_is_me=me)
