"""The simulated chair shown live in the viser console (one process, no transport).

Until the chair runtime and console talk over Zenoh this is what `tandem demo` serves; the
scene layers are the same ones the console uses.
"""

from __future__ import annotations

import time

import numpy as np
import viser

from chair_runtime.session import SessionConfig, SimulatedSession
from webui.scene import ChairLayer, MapLayer, PolylineLayer, ScanLayer, set_top_down_view, Z_TRAJECTORY

TRAIL_SECONDS = 60.0


def _scan_points_in_map(scan, pose: np.ndarray) -> np.ndarray:
    pts = scan.points()
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]], axis=-1)


def run_live_simulation(config: SessionConfig, *, host: str = "127.0.0.1", port: int = 8080,
                        speed: float = 1.0, duration_s: float | None = None) -> int:
    session = SimulatedSession(config)
    server = viser.ViserServer(host=host, port=port, label="Tandem")
    grid = session.setting.grid
    MapLayer(server, grid)
    PolylineLayer(server, "/track", color=(60, 170, 60), thickness=0.03).update(session.setting.track.points, closed=True)
    trail = PolylineLayer(server, "/trajectory", z=Z_TRAJECTORY, color=(40, 110, 220), thickness=0.04)
    chair = ChairLayer(server)
    scan_layer = ScanLayer(server)
    server.gui.add_markdown("## Tandem: simulated ARTA lab")
    status = server.gui.add_markdown("starting…")
    camera = server.gui.add_image(np.zeros((240, 320, 3), np.uint8), label="front camera", format="jpeg")

    @server.on_client_connect
    def _(client: viser.ClientHandle) -> None:
        set_top_down_view(server, grid, client)

    print(f"console at http://{host}:{port}  (Ctrl-C to stop)", flush=True)
    trail_xy: list[np.ndarray] = []
    wall0 = time.perf_counter()
    sim0 = session.t
    try:
        while duration_s is None or time.perf_counter() - wall0 < duration_s:
            tick = session.tick()
            pose = np.asarray(tick.chair.pose)
            chair.update(pose)
            trail_xy.append(pose[:2])
            if len(trail_xy) % 5 == 0:
                trail_xy = trail_xy[-int(TRAIL_SECONDS / 0.05):]
                trail.update(np.asarray(trail_xy))
            if tick.scan is not None:
                scan_layer.update(_scan_points_in_map(tick.scan, pose))
            if tick.camera_jpeg is not None:
                import cv2

                frame = cv2.imdecode(np.frombuffer(tick.camera_jpeg, np.uint8), cv2.IMREAD_COLOR)
                camera.image = frame[:, :, ::-1]
            laps = session.lap_summaries
            last = f", last lap {laps[-1].lap_time_s:.1f} s" if laps else ""
            status.content = (f"t = {tick.t:6.1f} s · laps {len(laps)}{last} · "
                              f"collisions {tick.chair.collisions} · assist **{config.assist}** · "
                              f"feedback **{config.feedback}**")
            lag = (session.t - sim0) / speed - (time.perf_counter() - wall0)
            if lag > 0:
                time.sleep(lag)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
