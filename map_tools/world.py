"""Worlds: a room, its objects and the study's tracks, described in YAML.

A world is the ground truth the simulator and the camera renderer stand on; ``rasterise`` turns
it into the occupancy grid AMCL localises against. The frame's origin is the room's inner
lower-left corner (x along the room's length, y across it); walls lie outside the inner
rectangle ``[0, size_x] × [0, size_y]``.

Spec (all lengths metres, angles radians, colours RGB 0…255)::

    name: arta_lab
    room: {size: [9.0, 6.0], wall_thickness: 0.15, wall_height: 2.4,
           wall_colour: [205, 200, 190], floor_colour: [165, 160, 150]}
    obstacles:
      - {name: crate, type: box, center: [3, 3], size: [0.6, 0.6], yaw: 0.3, height: 0.9, colour: [...]}
      - {name: barrel, type: cylinder, center: [6, 3], radius: 0.3, height: 1.0, colour: [...]}
    desk: {center: [7.6, 5.55], size: [1.6, 0.8], yaw: 0, height: 0.75, colour: [...]}
    start: [3.0, 1.8, 0.0]
    tracks:
      figure8:   {type: figure8, around: [crate, barrel], lobe_radius: 1.2}
      rectangle: {type: rectangle, center: [4.5, 3], size: [5.4, 2.4], corner_radius: 0.8}
      custom:    {type: waypoints, points: [[x, y], ...]}    # or {type: csv, file: rel.csv}

Every track is re-anchored at the point nearest the start spot and driven along its yaw, so
the start spot is each track's first point and the lap gate sits on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Union

import numpy as np
import yaml

from tandem.common.errors import InputError, read_yaml_file
from tandem.map_tools.grid import FREE, OCCUPIED, OccupancyGrid
from tandem.map_tools.tracks import Track, figure8_vertices, rectangle_vertices

BUILTIN_WORLDS = {"lab": "arta_lab", "arta_lab": "arta_lab"}


@dataclass(frozen=True)
class Box:
    """An upright box of ``size`` (x, y) turned by ``yaw`` about its centre."""

    name: str
    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float
    height: float
    colour: tuple[int, int, int]

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        """Metres from points (…, 2) to the box outline, negative inside (exact box SDF)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(xy, dtype=float) - self.center
        q = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
        e = np.abs(q) - np.asarray(self.size) / 2
        outside = np.linalg.norm(np.maximum(e, 0.0), axis=-1)
        return outside + np.minimum(e.max(axis=-1), 0.0)

    def outline(self) -> np.ndarray:
        """The four corners (4, 2), counter-clockwise."""
        hx, hy = self.size[0] / 2, self.size[1] / 2
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return np.asarray(self.center) + local @ np.array([[c, -s], [s, c]]).T


@dataclass(frozen=True)
class Cylinder:
    """An upright cylinder (a pillar, a bin)."""

    name: str
    center: tuple[float, float]
    radius: float
    height: float
    colour: tuple[int, int, int]

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(xy, dtype=float) - self.center, axis=-1) - self.radius

    def outline(self, n: int = 64) -> np.ndarray:
        a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        return np.asarray(self.center) + self.radius * np.stack([np.cos(a), np.sin(a)], axis=-1)


Shape = Union[Box, Cylinder]


@dataclass(frozen=True)
class Room:
    """The inner rectangle ``[0, size_x] × [0, size_y]`` with walls of ``wall_thickness`` outside."""

    size: tuple[float, float]
    wall_thickness: float
    wall_height: float
    wall_colour: tuple[int, int, int]
    floor_colour: tuple[int, int, int]

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        """Metres from points to the nearest wall face; negative in (or beyond) the walls."""
        xy = np.asarray(xy, dtype=float)
        x, y = xy[..., 0], xy[..., 1]
        return np.minimum(np.minimum(x, self.size[0] - x), np.minimum(y, self.size[1] - y))


# -- spec parsing ------------------------------------------------------------------------------
class _Spec:
    """Typed field access that names the file and the key path in every error."""

    def __init__(self, where: str) -> None:
        self.where = where

    def fail(self, key: str, message: str) -> InputError:
        return InputError(f"{self.where}: {key}: {message}")

    def mapping(self, value: Any, key: str) -> dict:
        if not isinstance(value, dict):
            raise self.fail(key, f"must be a mapping, got {type(value).__name__}")
        return value

    def get(self, doc: dict, key: str, path: str, default: Any = ...) -> Any:
        if key not in doc:
            if default is ...:
                raise self.fail(f"{path}.{key}" if path else key, "missing")
            return default
        return doc[key]

    def number(self, doc: dict, key: str, path: str, default: Any = ..., *, positive: bool = False, nonneg: bool = False) -> float:
        value = self.get(doc, key, path, default)
        name = f"{path}.{key}" if path else key
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(name, f"must be a finite number, got {value!r}")
        if positive and value <= 0:
            raise self.fail(name, f"must be > 0, got {value}")
        if nonneg and value < 0:
            raise self.fail(name, f"must be ≥ 0, got {value}")
        return float(value)

    def vector(self, doc: dict, key: str, path: str, n: int, default: Any = ..., *, positive: bool = False) -> tuple[float, ...]:
        value = self.get(doc, key, path, default)
        name = f"{path}.{key}" if path else key
        if (
            not isinstance(value, (list, tuple))
            or len(value) != n
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        ):
            raise self.fail(name, f"must be a list of {n} finite numbers, got {value!r}")
        if positive and min(value) <= 0:
            raise self.fail(name, f"must be > 0, got {value!r}")
        return tuple(float(v) for v in value)

    def colour(self, doc: dict, key: str, path: str, default: Any = ...) -> tuple[int, int, int]:
        value = self.get(doc, key, path, default)
        name = f"{path}.{key}" if path else key
        if (
            not isinstance(value, (list, tuple))
            or len(value) != 3
            or not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in value)
        ):
            raise self.fail(name, f"must be [r, g, b] integers in 0 … 255, got {value!r}")
        return (int(value[0]), int(value[1]), int(value[2]))


def _parse_shape(spec: _Spec, doc: Any, path: str, *, default_name: str, kind: str | None = None) -> Shape:
    doc = spec.mapping(doc, path)
    name = str(spec.get(doc, "name", path, default_name))
    kind = kind or spec.get(doc, "type", path)
    common = dict(
        name=name,
        center=spec.vector(doc, "center", path, 2),
        height=spec.number(doc, "height", path, positive=True),
        colour=spec.colour(doc, "colour", path),
    )
    if kind == "box":
        return Box(size=spec.vector(doc, "size", path, 2, positive=True), yaw=spec.number(doc, "yaw", path, 0.0), **common)
    if kind == "cylinder":
        return Cylinder(radius=spec.number(doc, "radius", path, positive=True), **common)
    raise spec.fail(f"{path}.type", f"must be 'box' or 'cylinder', got {kind!r}")


def _parse_track(spec: _Spec, doc: Any, path: str, name: str, objects: dict[str, Shape], base: Path | None) -> Track:
    doc = spec.mapping(doc, path)
    kind = spec.get(doc, "type", path)
    try:
        if kind == "figure8":
            around = spec.get(doc, "around", path)
            if not isinstance(around, (list, tuple)) or len(around) != 2:
                raise spec.fail(f"{path}.around", f"must name two obstacles (or give two [x, y]), got {around!r}")
            centres = []
            for k, item in enumerate(around):
                if isinstance(item, str):
                    if item not in objects:
                        raise spec.fail(f"{path}.around", f"no obstacle named {item!r} (have: {', '.join(objects)})")
                    centres.append(objects[item].center)
                else:
                    centres.append(spec.vector({"p": item}, "p", f"{path}.around[{k}]", 2))
            vertices = figure8_vertices(centres[0], centres[1], spec.number(doc, "lobe_radius", path, positive=True))
        elif kind == "rectangle":
            vertices = rectangle_vertices(
                spec.vector(doc, "center", path, 2),
                spec.vector(doc, "size", path, 2, positive=True),
                spec.number(doc, "corner_radius", path, 0.0, nonneg=True),
                yaw=spec.number(doc, "yaw", path, 0.0),
            )
        elif kind == "waypoints":
            points = spec.get(doc, "points", path)
            if not isinstance(points, list) or len(points) < 3:
                raise spec.fail(f"{path}.points", "must be a list of at least 3 [x, y]")
            vertices = np.array([spec.vector({"p": p}, "p", f"{path}.points[{k}]", 2) for k, p in enumerate(points)])
        elif kind == "csv":
            file = spec.get(doc, "file", path)
            if not isinstance(file, str):
                raise spec.fail(f"{path}.file", f"must be a path, got {file!r}")
            csv_path = Path(file) if Path(file).is_absolute() or base is None else base / file
            return Track.from_csv(csv_path, name=name)
        else:
            raise spec.fail(f"{path}.type", f"must be figure8, rectangle, waypoints or csv, got {kind!r}")
        return Track(vertices, name=name)
    except InputError as exc:
        if str(exc).startswith(spec.where):
            raise
        raise spec.fail(path, str(exc)) from None


@dataclass(eq=False)
class World:
    """A parsed world spec; ``spec`` keeps the YAML mapping it came from (for writing it back)."""

    name: str
    room: Room
    obstacles: tuple[Shape, ...]
    desk: Box | None
    start: np.ndarray
    tracks: dict[str, Track]
    spec: dict = field(repr=False)
    source: Path | None = None

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, doc: Any, *, where: str = "world", base: Path | None = None) -> World:
        spec = _Spec(where)
        doc = spec.mapping(doc, "world")
        room_doc = spec.mapping(spec.get(doc, "room", ""), "room")
        room = Room(
            size=spec.vector(room_doc, "size", "room", 2, positive=True),
            wall_thickness=spec.number(room_doc, "wall_thickness", "room", positive=True),
            wall_height=spec.number(room_doc, "wall_height", "room", 2.4, positive=True),
            wall_colour=spec.colour(room_doc, "wall_colour", "room", [205, 200, 190]),
            floor_colour=spec.colour(room_doc, "floor_colour", "room", [165, 160, 150]),
        )
        obstacle_docs = spec.get(doc, "obstacles", "", [])
        if not isinstance(obstacle_docs, list):
            raise spec.fail("obstacles", "must be a list")
        obstacles = tuple(
            _parse_shape(spec, o, f"obstacles[{k}]", default_name=f"obstacle{k + 1}") for k, o in enumerate(obstacle_docs)
        )
        desk_doc = spec.get(doc, "desk", "", None)
        desk = None if desk_doc is None else _parse_shape(spec, desk_doc, "desk", default_name="desk", kind="box")
        objects = {o.name: o for o in obstacles}
        if len(objects) != len(obstacles):
            raise spec.fail("obstacles", "names must be unique")
        start = np.array(spec.vector(doc, "start", "", 3))
        if room.signed_distance(start[:2]) <= 0:
            raise spec.fail("start", f"must lie inside the room, got {start[:2].tolist()}")
        track_docs = spec.get(doc, "tracks", "", {})
        track_docs = spec.mapping(track_docs, "tracks")
        tracks = {
            str(n): _parse_track(spec, t, f"tracks.{n}", str(n), objects, base).starting_at(start)
            for n, t in track_docs.items()
        }
        return cls(
            name=str(doc.get("name", "world")),
            room=room,
            obstacles=obstacles,
            desk=desk,
            start=start,
            tracks=tracks,
            spec=doc,
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> World:
        path = Path(path)
        doc = read_yaml_file(path, "world file")
        world = cls.from_dict(doc, where=str(path), base=path.parent)
        world.source = path
        return world

    def to_yaml(self, path: str | Path) -> None:
        """Write the spec back out (re-loadable with ``from_yaml``)."""
        Path(path).write_text(yaml.safe_dump(self.spec, sort_keys=False, default_flow_style=None), encoding="utf-8")

    # -- geometry --------------------------------------------------------------------------
    @property
    def objects(self) -> tuple[Shape, ...]:
        """Everything standing on the floor: the obstacles, then the desk."""
        return self.obstacles + ((self.desk,) if self.desk is not None else ())

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        """Metres from points (…, 2) to the nearest wall or object; negative inside one."""
        d = self.room.signed_distance(xy)
        for shape in self.objects:
            d = np.minimum(d, shape.signed_distance(xy))
        return d

    def track(self, name: str) -> Track:
        if name not in self.tracks:
            raise InputError(f"world {self.name}: no track {name!r} (have: {', '.join(self.tracks)})")
        return self.tracks[name]

    # -- grids -----------------------------------------------------------------------------
    def rasterise(self, resolution: float = 0.05) -> OccupancyGrid:
        """Occupancy grid over the room and its walls: a cell is occupied when its centre lies in
        a wall or an object, free otherwise (no unknown cells: the world is fully known)."""
        if not resolution > 0:
            raise InputError(f"world {self.name}: resolution must be > 0, got {resolution}")
        t = self.room.wall_thickness
        sx, sy = self.room.size
        cols = int(math.ceil((sx + 2 * t) / resolution - 1e-9))
        rows = int(math.ceil((sy + 2 * t) / resolution - 1e-9))
        grid = OccupancyGrid(np.zeros((rows, cols), dtype=np.int8), resolution, (-t, -t, 0.0))
        centres = self._cell_centres(grid)
        cells = np.where(self.signed_distance(centres) <= 0.0, OCCUPIED, FREE).astype(np.int8)
        return OccupancyGrid(cells, resolution, grid.origin)

    @staticmethod
    def _cell_centres(grid: OccupancyGrid) -> np.ndarray:
        rows, cols = np.mgrid[0 : grid.height, 0 : grid.width]
        return grid.cell_to_world(np.stack([cols, rows], axis=-1))

    def appearance(self, grid: OccupancyGrid) -> tuple[np.ndarray, np.ndarray]:
        """Per-cell colour (H, W, 3) uint8 and height (H, W) metres for the camera renderer.

        Cells are looked up at their centres, in the grid's own frame, so any grid over this
        world works (a rasterised one, or a saved and reloaded map). Floor cells have height 0.
        """
        xy = self._cell_centres(grid)
        colours = np.empty(grid.cells.shape + (3,), dtype=np.uint8)
        colours[:] = self.room.floor_colour
        heights = np.zeros(grid.cells.shape, dtype=float)
        layers = [(self.room.signed_distance(xy) <= 0, self.room.wall_colour, self.room.wall_height)]
        layers += [(s.signed_distance(xy) <= 0, s.colour, s.height) for s in self.objects]
        for mask, colour, height in layers:
            colours[mask] = colour
            heights[mask] = height
        return colours, heights


def builtin_world_path(name: str) -> Path:
    """Path of a built-in world (``lab`` / ``arta_lab``) shipped as package data."""
    stem = BUILTIN_WORLDS[name]
    return Path(str(resources.files("tandem.map_tools") / "worlds" / f"{stem}.yaml"))


def load_world(name_or_path: str | Path) -> World:
    """A built-in world by name (``lab``, ``arta_lab``) or a world YAML by path."""
    key = str(name_or_path)
    if key in BUILTIN_WORLDS:
        return World.from_yaml(builtin_world_path(key))
    path = Path(name_or_path)
    if path.is_file():
        return World.from_yaml(path)
    raise InputError(f"{key}: no such world file, and not a built-in world ({', '.join(BUILTIN_WORLDS)})")
