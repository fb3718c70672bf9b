"""Scene layers of the viser console, shared by the live console and review.

Each layer owns a few viser handles under one name prefix, has an ``update`` taking plain
arrays, and lists the scene nodes it has drawn with ``nodes()`` (the names of its live handles).
The map lies in the z = 0 plane of the map frame; everything else is drawn just above it so the
client never z-fights.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from tandem.map_tools.grid import OccupancyGrid

Z_MAP = 0.0
Z_HEATMAP = 0.01
Z_TRACK = 0.02
Z_TRAJECTORY = 0.03
Z_SCAN = 0.05
Z_PARTICLES = 0.04


def yaw_to_wxyz(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def occupancy_image(grid: OccupancyGrid, *, upsample: int | None = None) -> np.ndarray:
    """RGB picture of a grid in rviz's palette, upsampled by nearest neighbour.

    The client filters textures linearly, so without upsampling single cells would blur.
    Rows stay in the grid's order (row 0 = the map's bottom edge): viser lays image rows toward
    +y (SPEC §7), which a screenshot of the lab confirms (the desk at x ≈ 7.6, y ≈ 5.55 shows
    top-right in a +y-up view).
    """
    cells = grid.cells
    rgb = np.empty(cells.shape + (3,), dtype=np.uint8)
    rgb[...] = (205, 205, 205)  # unknown
    free = (cells >= 0) & (cells < grid.occupied_threshold)
    rgb[free] = (254, 254, 254)
    rgb[cells >= grid.occupied_threshold] = (30, 30, 30)
    if upsample is None:
        upsample = max(1, min(8, 2048 // max(cells.shape)))
    rgb = np.repeat(np.repeat(rgb, upsample, axis=0), upsample, axis=1)
    return np.ascontiguousarray(rgb)


def handle_names(*handles: viser.SceneNodeHandle | None) -> set[str]:
    """The scene node names of the handles that are drawn (``None``: not drawn)."""
    return {h.name for h in handles if h is not None}


def _map_centre(grid: OccupancyGrid) -> tuple[float, float, float, float]:
    x0, x1, y0, y1 = grid.extent
    return (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0


class MapLayer:
    """The occupancy grid as a flat image, and optional heatmaps laid just above it."""

    def __init__(self, server: viser.ViserServer, grid: OccupancyGrid, *, name: str = "/map") -> None:
        self._server = server
        self._name = name
        self.heatmaps: dict[str, viser.ImageHandle] = {}
        self.set_grid(grid)

    def set_grid(self, grid: OccupancyGrid) -> None:
        """Show ``grid`` instead (another chair's map); its heatmaps are removed: set them again."""
        self._grid = grid
        for handle in self.heatmaps.values():
            handle.remove()
        self.heatmaps.clear()
        cx, cy, w, h = _map_centre(grid)
        self.image = self._server.scene.add_image(
            f"{self._name}/occupancy", occupancy_image(grid), w, h,
            format="png", position=(cx, cy, Z_MAP), cast_shadow=False, receive_shadow=False,
        )

    def set_heatmap(self, key: str, rgba: np.ndarray, *, visible: bool = True) -> viser.ImageHandle:
        """Show an RGBA heatmap (rows from the map's bottom, like the grid) over the map."""
        cx, cy, w, h = _map_centre(self._grid)
        handle = self._server.scene.add_image(
            f"{self._name}/heatmap_{key}", np.ascontiguousarray(rgba), w, h,
            format="png", position=(cx, cy, Z_HEATMAP), cast_shadow=False, receive_shadow=False,
            visible=visible,
        )
        self.heatmaps[key] = handle
        return handle

    def nodes(self) -> set[str]:
        return handle_names(self.image, *self.heatmaps.values())


class ChairLayer:
    """The chair as a footprint box with a heading frame, posed in the map frame."""

    def __init__(self, server: viser.ViserServer, *, name: str = "/chair", length: float = 1.1,
                 width: float = 0.65, color: tuple[int, int, int] = (40, 110, 220), opacity: float = 0.85) -> None:
        self.frame = server.scene.add_frame(name, show_axes=True, axes_length=0.6, axes_radius=0.02)
        self.body = server.scene.add_box(
            f"{name}/body", color=color, dimensions=(length, width, 0.35), opacity=opacity,
            position=(0.0, 0.0, 0.2),
        )
        self.posed = True  # drawn at the origin until the first pose, as before a reset

    def nodes(self) -> set[str]:
        return handle_names(self.frame, self.body)

    def update(self, pose: np.ndarray) -> None:
        self.frame.position = (float(pose[0]), float(pose[1]), 0.0)
        self.frame.wxyz = yaw_to_wxyz(float(pose[2]))
        if not self.posed:
            self.frame.visible = self.posed = True

    def reset(self) -> None:
        """Hidden until the next pose (another chair's: nothing of the old pose stays drawn)."""
        self.frame.visible = self.posed = False


class ScanLayer:
    """Laser returns as a point cloud in the map frame."""

    def __init__(self, server: viser.ViserServer, *, name: str = "/scan",
                 color: tuple[int, int, int] = (230, 40, 40), point_size: float = 0.05) -> None:
        self._server, self._name, self._color, self._size = server, name, color, point_size
        self.cloud = server.scene.add_point_cloud(
            name, np.zeros((1, 3), dtype=np.float32), color, point_size=point_size, point_shape="circle",
        )

    def nodes(self) -> set[str]:
        return handle_names(self.cloud)

    def clear(self) -> None:
        self.update(np.zeros((0, 2)))

    def update(self, points_xy: np.ndarray) -> None:
        pts = np.zeros((max(len(points_xy), 1), 3), dtype=np.float32)
        if len(points_xy):
            pts[:, :2] = points_xy
            pts[:, 2] = Z_SCAN
        else:
            pts[:, 2] = -10.0  # nothing to show: hide the placeholder below the floor
        self.cloud.points = pts


class PolylineLayer:
    """A path drawn as line segments (tracks, trajectories), optionally coloured per segment."""

    def __init__(self, server: viser.ViserServer, name: str, *, z: float = Z_TRACK,
                 color: tuple[int, int, int] = (60, 160, 60), thickness: float = 0.04) -> None:
        self._server, self._name, self._z, self._color, self._thickness = server, name, z, color, thickness
        self.handle: viser.LineSegmentsHandle | None = None

    def nodes(self) -> set[str]:
        """The path's node once drawn (two points or more), none before or after ``clear``."""
        return handle_names(self.handle)

    def clear(self) -> None:
        if self.handle is not None:
            self.handle.remove()
            self.handle = None

    def update(self, xy: np.ndarray, *, colors: np.ndarray | None = None, closed: bool = False) -> None:
        xy = np.asarray(xy, dtype=np.float32)
        if closed:
            xy = np.vstack([xy, xy[:1]])
        if len(xy) < 2:
            return
        seg = np.zeros((len(xy) - 1, 2, 3), dtype=np.float32)
        seg[:, 0, :2], seg[:, 1, :2] = xy[:-1], xy[1:]
        seg[..., 2] = self._z
        col = self._color if colors is None else np.repeat(np.asarray(colors, np.uint8)[:, None, :], 2, axis=1)
        if self.handle is not None:
            self.handle.remove()
        self.handle = self._server.scene.add_line_segments(self._name, seg, col, thickness=self._thickness)


#: CSS px the control panel covers at the viewport's right edge (viser's "medium" floating panel
#: and its margin); the map is framed in what is left of the viewport
PANEL_PX = 340
FRAME_MARGIN = 0.04  # of the free region, each side


Bounds = tuple[float, float, float, float]  # (x_min, x_max, y_min, y_max) in the map frame


def map_bounds(grid: OccupancyGrid) -> Bounds:
    """The known part of the map (free or occupied cells): what framing should show. A SLAM map's
    image is mostly unknown margin; framing the whole image would leave the rooms small."""
    known = np.argwhere(grid.cells >= 0)
    if known.size == 0:
        return grid.extent
    (r0, c0), (r1, c1) = known.min(axis=0), known.max(axis=0) + 1
    corners = grid.cell_to_world(np.array([[c0, r0], [c1, r0], [c0, r1], [c1, r1]], dtype=float) - 0.5)
    return (float(corners[:, 0].min()), float(corners[:, 0].max()), float(corners[:, 1].min()), float(corners[:, 1].max()))


def union(*boxes: Bounds) -> Bounds:
    return (min(b[0] for b in boxes), max(b[1] for b in boxes), min(b[2] for b in boxes), max(b[3] for b in boxes))


def top_down_camera(bounds: Bounds, *, width_px: int, height_px: int, fov_rad: float,
                    panel_px: int = PANEL_PX) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) of a camera straight above ``bounds`` that fits them, with a margin,
    into the viewport left of the control panel (a ``width_px`` × ``height_px`` canvas, vertical
    field of view ``fov_rad``), +y up on screen."""
    x0, x1, y0, y1 = bounds
    free_w = max(width_px - panel_px, 0.3 * width_px)
    px_per_m = min(free_w * (1 - 2 * FRAME_MARGIN) / max(x1 - x0, 1e-6),
                   height_px * (1 - 2 * FRAME_MARGIN) / max(y1 - y0, 1e-6))
    distance = 0.5 * height_px / px_per_m / math.tan(0.5 * fov_rad)
    # The canvas centre sits half the panel to the right of the free region's centre.
    cx = 0.5 * (x0 + x1) + 0.5 * (width_px - free_w) / px_per_m
    cy = 0.5 * (y0 + y1)
    return (cx, cy, distance), (cx, cy, 0.0)


def set_top_down_view(server: viser.ViserServer, bounds: Bounds, client: viser.ClientHandle | None = None) -> None:
    """Frame ``bounds`` for every (or one) client: straight down, fitted to its canvas left of the
    control panel. A client whose canvas size is not known yet is framed as a 1280 × 800 page."""
    clients = [client] if client is not None else list(server.get_clients().values())
    for c in clients:
        try:
            width, height, fov = c.camera.image_width, c.camera.image_height, c.camera.fov
        except AssertionError:  # no camera message from this client yet
            width, height, fov = 1280, 800, math.radians(50.0)
        position, look_at = top_down_camera(bounds, width_px=width or 1280, height_px=height or 800, fov_rad=fov)
        c.camera.up_direction = (0.0, 1.0, 0.0)
        c.camera.position = position
        c.camera.look_at = look_at


def _arrow_mesh(length: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat triangle pointing along +x (a particle's heading), centred on its pose."""
    vertices = np.array([[0.6 * length, 0.0, 0.0], [-0.4 * length, 0.5 * width, 0.0],
                         [-0.4 * length, -0.5 * width, 0.0]], dtype=np.float32)
    return vertices, np.array([[0, 1, 2]], dtype=np.uint32)


class ParticlesLayer:
    """AMCL particles as one batch of heading arrows (SPEC §7: batched meshes).

    The batch has a fixed capacity, because viser validates the batched arrays together and a
    batch cannot change size property by property; unused slots are parked below the floor.
    """

    def __init__(self, server: viser.ViserServer, *, name: str = "/particles", capacity: int = 500,
                 color: tuple[int, int, int] = (240, 140, 20), length: float = 0.25, width: float = 0.12) -> None:
        vertices, faces = _arrow_mesh(length, width)
        self.capacity = int(capacity)
        self._positions = np.zeros((self.capacity, 3), dtype=np.float32)
        self._positions[:, 2] = -10.0
        self._wxyzs = np.tile(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32), (self.capacity, 1))
        self.handle = server.scene.add_batched_meshes_simple(
            name, vertices, faces, batched_wxyzs=self._wxyzs, batched_positions=self._positions,
            batched_colors=color, side="double", cast_shadow=False, receive_shadow=False, lod="off",
        )

    def nodes(self) -> set[str]:
        return handle_names(self.handle)

    def update(self, poses: np.ndarray) -> None:
        """Show (k, 3) particle poses (x, y, yaw); beyond ``capacity`` every k/capacity-th one."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        if len(poses) > self.capacity:
            poses = poses[np.linspace(0, len(poses) - 1, self.capacity).astype(int)]
        k = len(poses)
        positions = np.zeros((self.capacity, 3), dtype=np.float32)
        positions[:k, :2] = poses[:, :2]
        positions[:k, 2] = Z_PARTICLES
        positions[k:, 2] = -10.0
        wxyzs = self._wxyzs.copy()
        half = 0.5 * poses[:, 2]
        wxyzs[:k] = np.column_stack([np.cos(half), np.zeros(k), np.zeros(k), np.sin(half)])
        self.handle.batched_positions = positions
        self.handle.batched_wxyzs = wxyzs
