"""Pictures of maps: the grid, a world's objects, tracks and the start spot, in metres.

Uses matplotlib's Agg canvas directly (no pyplot state), so it is safe in servers and tests.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from tandem.common.errors import InputError, make_parent
from tandem.map_tools.grid import OccupancyGrid
from tandem.map_tools.tracks import Track
from tandem.map_tools.world import Box, World

TRACK_COLOURS = ("#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#e377c2")


def grid_image(grid: OccupancyGrid) -> np.ndarray:
    """Grey levels (H, W) in [0, 1] as map_server draws them: free white, occupied black,
    unknown grey, intermediate (scale-mode) values shaded."""
    cells = grid.cells.astype(float)
    img = 1.0 - np.clip(cells, 0, 100) / 100.0
    img[grid.cells < 0] = 205.0 / 255.0
    return img


def render_map(
    grid: OccupancyGrid,
    *,
    world: World | None = None,
    tracks: Iterable[Track] | Mapping[str, Track] = (),
    start: np.ndarray | None = None,
    out_path: str | Path,
    title: str | None = None,
    dpi: int = 150,
) -> Path:
    """Draw ``grid`` (and optionally a world's objects, tracks and start spot) to a PNG.

    With ``world`` and no explicit ``tracks`` / ``start``, the world's own are drawn.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon
    from matplotlib.transforms import Affine2D

    if isinstance(tracks, Mapping):
        tracks = list(tracks.values())
    tracks = list(tracks)
    if world is not None:
        tracks = tracks or list(world.tracks.values())
        start = world.start if start is None else start

    x0, x1, y0, y1 = grid.extent
    lx0, lx1, ly0, ly1 = _drawn_limits(grid)
    aspect = (ly1 - ly0) / (lx1 - lx0)
    fig = Figure(figsize=(8.0, max(3.0, min(12.0, 8.0 * aspect)) + 0.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    image = ax.imshow(
        grid_image(grid), cmap="gray", vmin=0.0, vmax=1.0, origin="lower",
        extent=(x0, x1, y0, y1), interpolation="nearest",
    )
    if grid.origin[2] != 0.0:
        image.set_transform(Affine2D().rotate_around(x0, y0, grid.origin[2]) + ax.transData)

    if world is not None:
        for shape in world.objects:
            colour = np.asarray(shape.colour) / 255.0
            ax.add_patch(Polygon(shape.outline(), closed=True, facecolor=colour, edgecolor="black", lw=0.8, alpha=0.9))
            cx, cy = shape.center
            label = shape.name
            ax.annotate(label, (cx, cy), ha="center", va="center", fontsize=7,
                        color="white" if isinstance(shape, Box) else "black")

    for k, track in enumerate(tracks):
        colour = TRACK_COLOURS[k % len(TRACK_COLOURS)]
        closed = np.r_[track.points, track.points[:1]]
        ax.plot(closed[:, 0], closed[:, 1], "--", color=colour, lw=1.6,
                label=f"{track.name or f'track {k + 1}'} ({track.length:.1f} m)")
        # Direction chevrons every ~2 m along the track.
        s = np.arange(1.0, track.length, 2.0)
        p = track.point_at(s)
        d = track.tangent_at(s)
        ax.quiver(p[:, 0], p[:, 1], d[:, 0], d[:, 1], color=colour, angles="xy", scale_units="xy",
                  scale=4.0, width=0.004, headwidth=4, zorder=3)

    if start is not None:
        x, y, yaw = (float(v) for v in start)
        ax.annotate("", xy=(x + 0.6 * math.cos(yaw), y + 0.6 * math.sin(yaw)), xytext=(x, y),
                    arrowprops=dict(arrowstyle="-|>", color="#1f77b4", lw=2.0, mutation_scale=14), zorder=4)
        ax.plot([x], [y], "o", color="#1f77b4", ms=6, zorder=4, label="start")

    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    ax.set_xlim(lx0, lx1)
    ax.set_ylim(ly0, ly1)
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(title or (world.name if world is not None else f"{grid.width} × {grid.height} cells @ {grid.resolution:g} m"))
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    return save_figure(fig, out_path, dpi=dpi)


def _drawn_limits(grid: OccupancyGrid) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the map as drawn: its image turned by the origin's yaw
    about the origin, so a rotated map's corners stay in the picture."""
    x0, x1, y0, y1 = grid.extent
    c, s = math.cos(grid.origin[2]), math.sin(grid.origin[2])
    dx, dy = np.array([0.0, x1 - x0, x1 - x0, 0.0]), np.array([0.0, 0.0, y1 - y0, y1 - y0])
    xs, ys = x0 + c * dx - s * dy, y0 + s * dx + c * dy
    return float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())


def save_figure(fig, out_path: str | Path, *, dpi: int = 150) -> Path:
    """Write a matplotlib figure, closing it; an unwritable path is an InputError naming it."""
    import matplotlib.pyplot as plt

    out_path = make_parent(out_path)
    try:
        fig.savefig(out_path, dpi=dpi)
    except OSError as exc:
        raise InputError(f"{out_path}: cannot write image ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
    return out_path
