"""Front-camera frame time: our vectorised column caster beside a naive per-column Python loop.

The peer is what one writes first: for every image column a Python loop steps the ray a fixed half
cell at a time until it lands in an occupied cell, then fills that column (one layer, flat floor
and ceiling). It does less than ours (no see-over layers, no floor texture), so the ratio is a
lower bound on the speed-up. The frame budget at 15 fps is 66.7 ms; the target is well under 20 ms.
"""

from __future__ import annotations

import numpy as np

from tandem.chair_runtime.sim.camera import DEFAULT_HEIGHT_M, FrontCamera
from tandem.console.benchmarks import BenchResult, time_per_call
from tandem.map_tools.grid import OCCUPIED, OccupancyGrid

FRAME_BUDGET_MS = 1000.0 / 15.0


def demo_world(resolution: float = 0.05) -> tuple[OccupancyGrid, np.ndarray, np.ndarray]:
    """A 10 m × 7 m room: cream walls, a green partition, a desk (0.75 m), a blue box, a red pillar.

    Returns (grid, colours RGB per cell, heights per cell in metres).
    """
    w, h = int(round(10.0 / resolution)), int(round(7.0 / resolution))
    cells = np.zeros((h, w), dtype=np.int8)
    colours = np.zeros((h, w, 3), dtype=np.uint8)
    heights = np.zeros((h, w))

    def block(x0: float, y0: float, x1: float, y1: float, rgb: tuple[int, int, int], z: float) -> None:
        c0, c1 = int(round(x0 / resolution)), int(round(x1 / resolution))
        r0, r1 = int(round(y0 / resolution)), int(round(y1 / resolution))
        cells[r0:r1, c0:c1] = OCCUPIED
        colours[r0:r1, c0:c1] = rgb
        heights[r0:r1, c0:c1] = z

    cream = (225, 215, 190)
    block(0.0, 0.0, 10.0, 0.15, cream, 2.5)
    block(0.0, 6.85, 10.0, 7.0, cream, 2.5)
    block(0.0, 0.0, 0.15, 7.0, cream, 2.5)
    block(9.85, 0.0, 10.0, 7.0, cream, 2.5)
    block(6.0, 0.15, 6.15, 4.0, (90, 160, 100), 2.2)  # partition with a gap to its left
    block(4.0, 4.6, 5.6, 5.4, (140, 95, 60), 0.75)  # desk
    block(4.2, 1.6, 4.8, 2.2, (50, 90, 200), 1.0)  # box
    block(7.6, 5.0, 8.0, 5.4, (200, 50, 40), DEFAULT_HEIGHT_M)  # pillar
    return OccupancyGrid(cells, resolution), colours, heights


def naive_render(grid: OccupancyGrid, pose: np.ndarray, *, width: int, height: int, hfov_deg: float,
                 mount: tuple[float, float, float], max_range: float) -> np.ndarray:
    """Per-column Python loop, fixed half-cell steps, one layer, grey walls: the measured peer."""
    image = np.empty((height, width, 3), dtype=np.uint8)
    image[: height // 2] = (200, 200, 200)
    image[height // 2:] = (110, 110, 110)
    f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    cam_x = pose[0] + c * mount[0] - s * mount[1]
    cam_y = pose[1] + s * mount[0] + c * mount[1]
    occupied, res = grid.occupied, grid.resolution
    x0, y0 = grid.origin[0], grid.origin[1]
    step = res / 2
    for i in range(width):
        bearing = np.arctan2(-(i + 0.5 - width / 2), f)
        dx, dy = np.cos(pose[2] + bearing), np.sin(pose[2] + bearing)
        t = 0.0
        while t < max_range:
            col, row = int((cam_x + t * dx - x0) // res), int((cam_y + t * dy - y0) // res)
            if not (0 <= col < grid.width and 0 <= row < grid.height):
                break
            if occupied[row, col]:
                d = max(t * np.cos(bearing), 0.05)
                top = int(height / 2 - f * (DEFAULT_HEIGHT_M - mount[2]) / d)
                bottom = int(height / 2 + f * mount[2] / d)
                image[max(top, 0): max(bottom, 0), i] = (150, 150, 150)
                break
            t += step
    return image


def run(*, quick: bool) -> list[BenchResult]:
    grid, colours, heights = demo_world()
    pose = np.array([1.5, 3.0, 0.15])
    sizes = [(320, 240)] if quick else [(320, 240), (640, 480)]
    min_time = 0.1 if quick else 0.3
    results = []
    for width, height in sizes:
        options = dict(width=width, height=height, hfov_deg=70.0, mount=(0.5, 0.0, 1.1), max_range=20.0)
        camera = FrontCamera(grid, colours=colours, heights=heights, **options)
        ours = time_per_call(lambda: camera.render(pose), min_time_s=min_time) * 1e3
        peer = time_per_call(
            lambda: naive_render(grid, pose, **options), min_time_s=min_time, repeats=3
        ) * 1e3
        jpeg = time_per_call(lambda: camera.render_jpeg(pose), min_time_s=min_time) * 1e3
        results.append(BenchResult(
            name=f"camera frame {width}×{height}",
            ours=ours,
            peer=peer,
            unit="ms",
            peer_name="naive per-column Python loop (fixed step, 1 layer)",
            note=f"render + JPEG {jpeg:.2f} ms; 15 fps budget {FRAME_BUDGET_MS:.1f} ms",
        ))
    return results
