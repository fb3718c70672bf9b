"""ROS map_server maps: a YAML file of metadata beside a greyscale image.

Loading follows nav2_map_server ``map_io.cpp`` (``loadMapFromFile``) exactly:

    shade = mean(channels) / max_value        (trinary also averages in the alpha channel)
    occ   = shade if negate else 1 − shade
    trinary: occ > occupied_thresh → 100, occ < free_thresh → 0, else −1
    scale:   not opaque → −1, occ > occupied_thresh → 100, occ < free_thresh → 0,
             else rint((occ − free) / (occupied − free) · 100)
    raw:     round(shade · 255) if it lies in 0 … 100, else −1

Image row 0 is the top edge of the map, i.e. the grid's last row. PGM (P2 and P5, 8 or 16 bit,
comments anywhere in the header) is read by our own parser because OpenCV misreads a comment
that follows the maxval; other formats (PNG, BMP, …) go through ``cv2.imread`` unchanged so the
alpha channel survives for scale mode.

Saving writes trinary P5 PGM (254 free, 0 occupied, 205 unknown) with free_thresh 0.196 so
that 205 reloads as unknown (nav2's saver writes 0.25, under which unknown reloads as free).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tandem.common.errors import InputError, read_yaml_file
from tandem.map_tools.grid import OccupancyGrid

MODES = ("trinary", "scale", "raw")
SAVE_FREE, SAVE_OCCUPIED, SAVE_UNKNOWN = 254, 0, 205
SAVE_FREE_THRESH, SAVE_OCCUPIED_THRESH = 0.196, 0.65

_PGM_WHITESPACE = b" \t\n\r\v\f"


@dataclass(frozen=True)
class MapMetadata:
    """The YAML half of a ROS map; ``image`` already resolved against the YAML's folder."""

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool = False
    occupied_thresh: float = SAVE_OCCUPIED_THRESH
    free_thresh: float = SAVE_FREE_THRESH
    mode: str = "trinary"


# -- YAML --------------------------------------------------------------------------------------
def _number(doc: dict, key: str, where: str) -> float:
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def read_map_yaml(yaml_path: str | Path) -> MapMetadata:
    """Parse and validate a map YAML (every key map_server requires; ``mode`` optional)."""
    path = Path(yaml_path)
    where = str(path)
    doc = read_yaml_file(path, "map YAML")
    if not isinstance(doc, dict):
        raise InputError(f"{where}: a map YAML must be a mapping of keys, got {type(doc).__name__}")
    for key in ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"):
        if key not in doc:
            raise InputError(f"{where}: missing key '{key}'")

    image = doc["image"]
    if not isinstance(image, str) or not image.strip():
        raise InputError(f"{where}: 'image' must be a non-empty file name, got {image!r}")
    resolution = _number(doc, "resolution", where)
    if resolution <= 0:
        raise InputError(f"{where}: 'resolution' must be > 0, got {resolution}")
    origin = doc["origin"]
    if (
        not isinstance(origin, (list, tuple))
        or len(origin) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in origin)
    ):
        raise InputError(f"{where}: 'origin' must be [x, y, yaw] (3 finite numbers), got {origin!r}")
    negate = doc["negate"]
    if negate not in (0, 1) or (not isinstance(negate, (bool, int))):
        raise InputError(f"{where}: 'negate' must be 0, 1, true or false, got {negate!r}")
    occupied = _number(doc, "occupied_thresh", where)
    free = _number(doc, "free_thresh", where)
    for key, value in (("occupied_thresh", occupied), ("free_thresh", free)):
        if not 0.0 <= value <= 1.0:
            raise InputError(f"{where}: '{key}' must lie in [0, 1], got {value}")
    if free > occupied:
        raise InputError(f"{where}: 'free_thresh' ({free}) must not exceed 'occupied_thresh' ({occupied})")
    mode = doc.get("mode", "trinary")
    if mode is None:
        mode = "trinary"
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise InputError(f"{where}: 'mode' must be one of {', '.join(MODES)}, got {mode!r}")
    mode = mode.lower()
    if mode == "scale" and free == occupied:
        raise InputError(f"{where}: scale mode needs 'free_thresh' < 'occupied_thresh', both are {free}")
    return MapMetadata(
        image=(path.parent / image).resolve() if not Path(image).is_absolute() else Path(image),
        resolution=resolution,
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        negate=bool(negate),
        occupied_thresh=occupied,
        free_thresh=free,
        mode=mode,
    )


# -- PGM ---------------------------------------------------------------------------------------
def _pgm_header(data: bytes, where: str) -> tuple[str, int, int, int, int]:
    """Magic, width, height, maxval and the raster's byte offset.

    Netpbm rule: a comment runs from '#' to the end of its line and acts as whitespace; it may
    sit anywhere in the header, including between the maxval and the raster's single separator.
    """
    magic = data[:2].decode("latin-1")
    if magic not in ("P2", "P5"):
        raise InputError(f"{where}: not a PGM image (magic {data[:2]!r}, expected P2 or P5)")
    tokens: list[int] = []
    i, n = 2, len(data)
    while len(tokens) < 3:
        while i < n and (data[i] in _PGM_WHITESPACE or data[i] == ord("#")):
            if data[i] == ord("#"):
                while i < n and data[i] not in b"\r\n":
                    i += 1
            i += 1
        start = i
        while i < n and data[i] not in _PGM_WHITESPACE and data[i] != ord("#"):
            i += 1
        if start == i:
            raise InputError(f"{where}: truncated PGM header")
        token = data[start:i]
        if not token.isdigit():
            raise InputError(f"{where}: bad PGM header field {token.decode('latin-1')!r}")
        tokens.append(int(token))
    width, height, maxval = tokens
    if width <= 0 or height <= 0:
        raise InputError(f"{where}: PGM size must be positive, got {width} x {height}")
    if not 0 < maxval < 65536:
        raise InputError(f"{where}: PGM maxval must lie in 1 … 65535, got {maxval}")
    # Exactly one whitespace character (or a comment ending in a newline) precedes the raster.
    if i < n and data[i] == ord("#"):
        while i < n and data[i] not in b"\r\n":
            i += 1
    i += 1
    return magic, width, height, maxval, i


def read_pgm(path: str | Path) -> tuple[np.ndarray, int]:
    """Read a P2 or P5 PGM → (pixels (H, W) uint8 or uint16 with row 0 at the top, maxval)."""
    path = Path(path)
    where = str(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{where}: image not found") from None
    except OSError as exc:
        raise InputError(f"{where}: cannot read image ({exc.__class__.__name__})") from None
    magic, width, height, maxval, offset = _pgm_header(data, where)
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    count = width * height
    if magic == "P5":
        nbytes = count * np.dtype(dtype).itemsize
        if len(data) - offset < nbytes:
            raise InputError(
                f"{where}: truncated PGM raster ({max(len(data) - offset, 0)} of {nbytes} bytes)"
            )
        pixels = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
    else:
        body = re.sub(rb"#[^\r\n]*", b" ", data[offset - 1 :])
        fields = body.split()
        if len(fields) < count:
            raise InputError(f"{where}: truncated PGM raster ({len(fields)} of {count} values)")
        try:
            pixels = np.array([int(f) for f in fields[:count]], dtype=np.int64)
        except ValueError:
            raise InputError(f"{where}: non-numeric value in P2 raster") from None
    if pixels.max(initial=0) > maxval:
        raise InputError(f"{where}: PGM pixel value {int(pixels.max())} exceeds maxval {maxval}")
    out_dtype = np.uint8 if maxval < 256 else np.uint16
    return pixels.astype(out_dtype).reshape(height, width), maxval


def write_pgm(path: str | Path, pixels: np.ndarray, *, comment: str | None = None) -> None:
    """Write an (H, W) uint8 array (row 0 at the top) as binary P5 PGM."""
    pixels = np.ascontiguousarray(pixels, dtype=np.uint8)
    header = b"P5\n"
    if comment:
        header += b"".join(b"# " + line.encode() + b"\n" for line in comment.splitlines())
    header += f"{pixels.shape[1]} {pixels.shape[0]}\n255\n".encode()
    Path(path).write_bytes(header + pixels.tobytes())


# -- images → cells ----------------------------------------------------------------------------
def read_image(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Any map image → (colour channels (H, W, C), alpha (H, W) or None, max value).

    PGM by our parser, anything else by OpenCV with ``IMREAD_UNCHANGED`` (alpha kept).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: image not found")
    with path.open("rb") as fh:
        magic = fh.read(2)
    if magic in (b"P2", b"P5"):
        grey, maxval = read_pgm(path)
        return grey[..., None], None, maxval
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: cannot decode image (unsupported or corrupt)")
    if img.dtype == np.uint8:
        maxval = 255
    elif img.dtype == np.uint16:
        maxval = 65535
    else:
        raise InputError(f"{path}: unsupported image depth {img.dtype}")
    if img.ndim == 2:
        return img[..., None], None, maxval
    if img.shape[2] in (2, 4):  # grey+alpha or BGRA: alpha is the last channel
        return img[..., :-1], img[..., -1], maxval
    return img, None, maxval


def pixels_to_cells(
    colour: np.ndarray,
    alpha: np.ndarray | None,
    maxval: int,
    *,
    mode: str = "trinary",
    negate: bool = False,
    occupied_thresh: float = SAVE_OCCUPIED_THRESH,
    free_thresh: float = SAVE_FREE_THRESH,
) -> np.ndarray:
    """Image pixels (H, W, C), row 0 at the top → grid cells (H, W) int8, row 0 at the bottom.

    A one-channel image counts as R = G = B, as GraphicsMagick reports it, so alpha averaged in
    trinary mode carries weight 1/4 whatever the number of colour channels.
    """
    colour = np.asarray(colour, dtype=np.float64)
    if colour.ndim == 2:
        colour = colour[..., None]
    total = colour.sum(axis=-1) * (3.0 / colour.shape[-1])
    n_channels = 3
    if mode == "trinary" and alpha is not None:
        total = total + alpha
        n_channels = 4
    shade = total / n_channels / maxval
    occ = shade if negate else 1.0 - shade

    if mode == "trinary":
        cells = np.where(occupied_thresh < occ, 100, np.where(occ < free_thresh, 0, -1))
    elif mode == "scale":
        ramp = np.rint((occ - free_thresh) / (occupied_thresh - free_thresh) * 100.0)
        cells = np.where(occupied_thresh < occ, 100, np.where(occ < free_thresh, 0, ramp))
        if alpha is not None:
            cells = np.where(alpha != maxval, -1, cells)
    elif mode == "raw":
        value = np.floor(shade * 255.0 + 0.5)  # std::round: half away from zero (value ≥ 0)
        cells = np.where((value >= 0) & (value <= 100), value, -1)
    else:
        raise InputError(f"map mode must be one of {', '.join(MODES)}, got {mode!r}")
    return np.flipud(cells).astype(np.int8)


def load_map_with_metadata(yaml_path: str | Path) -> tuple[OccupancyGrid, MapMetadata]:
    """Load a ROS map and also return its parsed YAML."""
    meta = read_map_yaml(yaml_path)
    if not meta.image.is_file():
        raise InputError(f"{yaml_path}: image '{meta.image}' not found")
    try:
        colour, alpha, maxval = read_image(meta.image)
    except InputError as exc:  # name the map as well as its image
        raise InputError(f"{yaml_path}: {exc}") from None
    cells = pixels_to_cells(
        colour,
        alpha,
        maxval,
        mode=meta.mode,
        negate=meta.negate,
        occupied_thresh=meta.occupied_thresh,
        free_thresh=meta.free_thresh,
    )
    return OccupancyGrid(cells, meta.resolution, meta.origin), meta


def unknown_read_as_free(yaml_path: str | Path) -> int:
    """Cells a trinary map reads as free only because its ``free_thresh`` is above 0.196: the
    grey map_saver writes for unknown (205, occ 0.196) among them. nav2's saver writes 0.25, so
    its maps reload their unknown outside as free floor, in nav2 as here (the loader follows nav2
    exactly); ``tandem map info`` says so."""
    meta = read_map_yaml(yaml_path)
    if meta.mode != "trinary" or meta.free_thresh <= SAVE_FREE_THRESH or not meta.image.is_file():
        return 0
    colour, alpha, maxval = read_image(meta.image)
    common = dict(mode=meta.mode, negate=meta.negate, occupied_thresh=meta.occupied_thresh)
    as_given = pixels_to_cells(colour, alpha, maxval, free_thresh=meta.free_thresh, **common)
    as_saved = pixels_to_cells(colour, alpha, maxval, free_thresh=SAVE_FREE_THRESH, **common)
    return int(np.count_nonzero((as_given == 0) & (as_saved == -1)))


def load_map(yaml_path: str | Path) -> OccupancyGrid:
    """Load a ROS map_server map (YAML + image) as an OccupancyGrid."""
    return load_map_with_metadata(yaml_path)[0]


# -- saving ------------------------------------------------------------------------------------
def grid_to_trinary_pixels(
    cells: np.ndarray, *, free_thresh: float = SAVE_FREE_THRESH, occupied_thresh: float = SAVE_OCCUPIED_THRESH
) -> np.ndarray:
    """Cells → map_saver trinary pixels, image row 0 at the top (nav2 ``tryWriteMapToFile``)."""
    cells = np.asarray(cells)
    free_int = int(np.rint(free_thresh * 100.0))
    occupied_int = int(np.rint(occupied_thresh * 100.0))
    pixels = np.full(cells.shape, SAVE_UNKNOWN, dtype=np.uint8)
    known = (cells >= 0) & (cells <= 100)
    pixels[known & (cells <= free_int)] = SAVE_FREE
    pixels[known & (cells >= occupied_int)] = SAVE_OCCUPIED
    return np.flipud(pixels)


def save_map(grid: OccupancyGrid, yaml_path: str | Path, image_name: str | None = None) -> Path:
    """Write ``grid`` as a trinary ROS map: YAML at ``yaml_path``, image beside it.

    ``image_name`` defaults to the YAML's stem + ``.pgm``; a ``.png`` name writes PNG instead.
    Returns the image path.
    """
    yaml_path = Path(yaml_path)
    image_name = image_name or yaml_path.with_suffix(".pgm").name
    image_path = yaml_path.parent / image_name
    pixels = grid_to_trinary_pixels(grid.cells)
    try:
        if image_path.suffix.lower() in (".pgm", ".pnm"):
            write_pgm(
                image_path,
                pixels,
                comment=f"CREATOR: tandem map_tools {grid.resolution:.3f} m/pix",
            )
        else:
            import cv2

            if not cv2.imwrite(str(image_path), pixels):
                raise InputError(f"{image_path}: cannot write an image of this type")
        x, y, yaw = grid.origin
        yaml_path.write_text(
            f"image: {image_name}\n"
            "mode: trinary\n"
            f"resolution: {grid.resolution!r}\n"
            f"origin: [{x!r}, {y!r}, {yaw!r}]\n"
            "negate: 0\n"
            f"occupied_thresh: {SAVE_OCCUPIED_THRESH}\n"
            f"free_thresh: {SAVE_FREE_THRESH}\n",
            encoding="utf-8",
        )
    except OSError as exc:
        raise InputError(f"{yaml_path}: cannot write map ({exc.strerror or exc})") from None
    return image_path
