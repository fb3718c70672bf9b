"""Review: opening a recorded session, and one step of the time slider.

The session is simulated here with everything a study session logs (camera, AMCL pose and
particles): 10 figure-8 laps (1 with ``--quick``). Opening is ``ReviewData.load`` (read, decode,
metrics, densities), beside reading every message's bytes from the same file and nothing more —
the floor any viewer pays. A slider step is ``ReviewApp.show_time`` at times spread over the
session (chair pose, scan, particles, camera frame, status line), beside the smallest scene
update there is: one point cloud of a combined scan's size sent by the same viser server.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from tandem.chair_runtime.session import SessionConfig, run_session
from tandem.chair_runtime.transport import free_tcp_port
from tandem.console.benchmarks import BenchResult, time_per_call


def _record(path: Path, laps: int) -> None:
    run_session(SessionConfig(track="figure8", laps=laps, assist="human", subject=1, seed=3, camera=True,
                              localise="known"), out=path)


def _read_bytes(path: Path) -> int:
    """Every message's payload through the mcap reader itself: no JSON, no arrays."""
    with open(path, "rb") as stream:
        return sum(len(message.data) for _, _, message in make_reader(stream).iter_messages())


def run(*, quick: bool) -> list[BenchResult]:
    import viser

    from tandem.webui.review_app import ReviewApp, ReviewData

    laps = 1 if quick else 10
    with tempfile.TemporaryDirectory(prefix="tandem-bench-review-") as tmp:
        path = Path(tmp) / "session.mcap"
        _record(path, laps)
        t0 = time.perf_counter()
        data = ReviewData.load(path)
        t_open = time.perf_counter() - t0
        t0 = time.perf_counter()
        _read_bytes(path)
        t_bytes = time.perf_counter() - t0
        size_mb = path.stat().st_size / 1e6

    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    try:
        app = ReviewApp(server, data)
        times = iter(np.tile(np.linspace(data.t[0], data.t[-1], 997), 1000))
        t_step = time_per_call(lambda: app.show_time(float(next(times))))
        n_points = len(data.scan_points[len(data.scan_points) // 2]) if len(data.scan_points) else 720
        points = np.zeros((n_points, 3), dtype=np.float32)
        colours = np.full(points.shape, 255, dtype=np.uint8)
        t_cloud = time_per_call(lambda: server.scene.add_point_cloud("/bench/cloud", points=points, colors=colours,
                                                                     point_size=0.03))
    finally:
        server.stop()
    span = float(data.t[-1] - data.t[0])
    return [
        BenchResult(f"review: open a {laps}-lap session", t_open, t_bytes, "s",
                    peer_name="read every message's bytes, no decoding",
                    note=f"{size_mb:.0f} MB with camera, AMCL pose and particles, {span:.0f} s of driving; "
                         "target < 5 s for 10 laps (plus ~2 s of imports for the CLI)"),
        BenchResult("review: one slider step", t_step * 1e3, t_cloud * 1e3, "ms",
                    peer_name="one scan-sized point cloud update on the same viser server",
                    note="pose, scan, particles, camera frame and status line at spread-out times"),
    ]
