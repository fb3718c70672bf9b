"""ROS map_server maps: nav2 map_io semantics, our PGM reader, the shared real-world maps."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from PIL import Image

from tandem.common.errors import InputError
from tandem.map_tools.grid import OccupancyGrid
from tandem.map_tools.ros_map import load_map, load_map_with_metadata, read_pgm, save_map

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_MAPS = REPO_ROOT.parent / "shared" / "data" / "ros_maps"
SHARED_YAMLS = sorted(SHARED_MAPS.glob("*.yaml")) if SHARED_MAPS.is_dir() else []
needs_shared = pytest.mark.skipif(not SHARED_YAMLS, reason=f"shared ROS maps not found at {SHARED_MAPS}")


def write_map(tmp_path: Path, image_bytes: bytes | None, *, image: str = "m.pgm", **keys) -> Path:
    """A map YAML (defaults: trinary, 0.196 / 0.65) beside an image with the given bytes."""
    doc = {"image": image, "resolution": 0.1, "origin": [1.0, 2.0, 0.0], "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196}
    doc.update(keys)
    doc = {k: v for k, v in doc.items() if v is not None}
    if image_bytes is not None:
        (tmp_path / image).write_bytes(image_bytes)
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def p5(pixels: list[list[int]], header: bytes | None = None) -> bytes:
    arr = np.asarray(pixels, dtype=np.uint8)
    header = header or f"P5\n{arr.shape[1]} {arr.shape[0]}\n255\n".encode()
    return header + arr.tobytes()


# -- trinary / scale / raw on hand-worked pixels --------------------------------------------------
# occ = 1 − v/255: 0 → 1.0, 89 → 0.651, 90 → 0.647, 204 → 0.2, 205 → 0.19608 (not < 0.196), 206 → 0.192.
ROW = [0, 89, 90, 204, 205, 206, 254, 255]


def test_trinary_thresholds_hand_worked(tmp_path: Path) -> None:
    grid = load_map(write_map(tmp_path, p5([ROW])))
    assert grid.cells[0].tolist() == [100, 100, -1, -1, -1, 0, 0, 0]
    assert grid.resolution == 0.1 and grid.origin == (1.0, 2.0, 0.0)


def test_unknown_205_reloads_as_free_under_nav2_saver_threshold(tmp_path: Path) -> None:
    # The known nav2 saver bug: with free_thresh 0.25, 205 (occ 0.196) loads as free.
    grid = load_map(write_map(tmp_path, p5([[205]]), free_thresh=0.25))
    assert grid.cells[0, 0] == 0


@pytest.mark.parametrize("negate", [1, True])
def test_negate_swaps_black_and_white(tmp_path: Path, negate: int | bool) -> None:
    grid = load_map(write_map(tmp_path, p5([ROW]), negate=negate))
    # occ = v/255: 0 → 0 free, 255 → 1 occupied, 205 → 0.804 occupied, 90 → 0.353 unknown.
    assert grid.cells[0].tolist() == [0, -1, -1, 100, 100, 100, 100, 100]


def test_image_row_zero_is_the_top_of_the_map(tmp_path: Path) -> None:
    grid = load_map(write_map(tmp_path, p5([[0, 0, 0], [254, 254, 254]])))
    assert grid.cells.tolist() == [[0, 0, 0], [100, 100, 100]]  # grid row 0 = image bottom row
    assert grid.occupied[1].all()  # … and the top image row sits at the map's top edge


def test_scale_mode_ramps_between_thresholds(tmp_path: Path) -> None:
    values = [0, 60, 100, 128, 180, 200, 230, 255]
    grid = load_map(write_map(tmp_path, p5([values]), mode="scale"))
    occ = 1.0 - np.array(values) / 255.0
    expected = np.where(occ > 0.65, 100, np.where(occ < 0.196, 0, np.rint((occ - 0.196) / (0.65 - 0.196) * 100)))
    assert grid.cells[0].tolist() == expected.astype(int).tolist()
    # Hand-worked: v = 128 → occ 0.49804 → (0.30204 / 0.454) · 100 = 66.53 → 67.
    assert grid.cells[0, 3] == 67
    # Every cell is in one count: cells [100, 100, 91, 67, 22, 4, 0, 0] → 22 alone is in between.
    assert grid.cells[0].tolist() == [100, 100, 91, 67, 22, 4, 0, 0]
    assert grid.counts() == {"free": 3, "in_between": 1, "occupied": 4, "unknown": 0}


def test_scale_mode_transparent_is_unknown_and_trinary_averages_alpha(tmp_path: Path) -> None:
    bgra = np.array([[[255, 255, 255, 255], [255, 255, 255, 0], [0, 0, 0, 128], [128, 128, 128, 255]]], dtype=np.uint8)
    assert cv2.imwrite(str(tmp_path / "m.png"), bgra)
    scale = load_map(write_map(tmp_path, None, image="m.png", mode="scale"))
    assert scale.cells[0].tolist() == [0, -1, -1, 67]
    # nav2 trinary averages alpha in with R, G, B: white + alpha 0 → shade 191.25/255, occ 0.25 → unknown;
    # black + alpha 128 → shade 32/255, occ 0.875 → occupied.
    trinary = load_map(write_map(tmp_path, None, image="m.png"))
    assert trinary.cells[0].tolist() == [0, -1, 100, -1]


def test_raw_mode_is_the_pixel_value(tmp_path: Path) -> None:
    grid = load_map(write_map(tmp_path, p5([[0, 37, 100, 101, 255]]), mode="raw"))
    assert grid.cells[0].tolist() == [0, 37, 100, -1, -1]


def test_png_grey_and_colour(tmp_path: Path) -> None:
    grey = np.array([[0, 205, 254]], dtype=np.uint8)
    assert cv2.imwrite(str(tmp_path / "g.png"), grey)
    assert load_map(write_map(tmp_path, None, image="g.png")).cells[0].tolist() == [100, -1, 0]
    # RGB mean: (255, 0, 0) → 85 → occ 0.667 → occupied; (250, 250, 240) → 246.7 → free.
    bgr = np.array([[[0, 0, 255], [240, 250, 250]]], dtype=np.uint8)
    assert cv2.imwrite(str(tmp_path / "c.png"), bgr)
    assert load_map(write_map(tmp_path, None, image="c.png")).cells[0].tolist() == [100, 0]


# -- PGM parsing -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "header",
    [
        b"P5\n# CREATOR: map_saver.cpp 0.050 m/pix\n3 2\n255\n",
        b"P5 3 # width\n2 # height\n255\n",
        b"P5\n3 2\n# before maxval\n255\n",
        b"P5\n3 2\n255# right after maxval, which OpenCV reads as pixels\n",
        b"P5\r\n#c1\r\n#c2\r\n3\t2\r\n255\r",
    ],
)
def test_pgm_comments_anywhere_in_the_header(tmp_path: Path, header: bytes) -> None:
    (tmp_path / "t.pgm").write_bytes(header + bytes([0, 10, 20, 30, 40, 50]))
    pixels, maxval = read_pgm(tmp_path / "t.pgm")
    assert maxval == 255
    assert pixels.tolist() == [[0, 10, 20], [30, 40, 50]]


def test_p2_ascii_with_comments_matches_p5(tmp_path: Path) -> None:
    rows = [[0, 205, 254, 100], [254, 254, 0, 205]]
    ascii_pgm = b"P2\n# GIMP\n4 2\n# between\n255\n0 205 254 100 # end of row\n254 254\n0 205\n"
    cells_p2 = load_map(write_map(tmp_path, ascii_pgm)).cells
    cells_p5 = load_map(write_map(tmp_path, p5(rows))).cells
    np.testing.assert_array_equal(cells_p2, cells_p5)


def test_sixteen_bit_pgm_scales_by_maxval(tmp_path: Path) -> None:
    data = np.array([[0, 65535, 53000]], dtype=">u2").tobytes()  # 53000/65535 → occ 0.191 → free
    grid = load_map(write_map(tmp_path, b"P5\n3 1\n65535\n" + data))
    assert grid.cells[0].tolist() == [100, 0, 0]


# -- saving ----------------------------------------------------------------------------------------
def test_round_trip_keeps_cells_and_geometry(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    cells = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(37, 53))
    grid = OccupancyGrid(cells, 0.025, (-3.5, 1.25, 0.4))
    image = save_map(grid, tmp_path / "round.yaml")
    assert image == tmp_path / "round.pgm"
    back, meta = load_map_with_metadata(tmp_path / "round.yaml")
    np.testing.assert_array_equal(back.cells, cells)
    assert back.resolution == 0.025 and back.origin == (-3.5, 1.25, 0.4)
    assert (meta.mode, meta.free_thresh, meta.occupied_thresh, meta.negate) == ("trinary", 0.196, 0.65, False)
    # The image holds map_saver's three levels, flipped: image row 0 = grid's last row.
    pixels, _ = read_pgm(image)
    assert set(np.unique(pixels)) <= {0, 205, 254}
    lut = {-1: 205, 0: 254, 100: 0}
    np.testing.assert_array_equal(pixels, np.vectorize(lut.get)(cells[::-1]))


def test_save_intermediate_values_and_png(tmp_path: Path) -> None:
    grid = OccupancyGrid(np.array([[0, 20, 21, 64, 65, 100, -1]], dtype=np.int8), 0.05)
    save_map(grid, tmp_path / "x.yaml", image_name="x.png")
    pixels = np.asarray(Image.open(tmp_path / "x.png"))
    assert pixels[0].tolist() == [254, 254, 205, 205, 0, 0, 205]  # nav2 saver: ≤ 20 free, ≥ 65 occupied
    assert load_map(tmp_path / "x.yaml").cells[0].tolist() == [0, 0, -1, -1, 100, 100, -1]


# -- the shared real maps, against an independent PIL computation -----------------------------------
@needs_shared
@pytest.mark.parametrize("yaml_path", SHARED_YAMLS, ids=lambda p: p.name)
def test_shared_maps_load_and_agree_with_independent_counts(yaml_path: Path) -> None:
    doc = yaml.safe_load(yaml_path.read_text())
    grid = load_map(yaml_path)
    img = np.asarray(Image.open(yaml_path.parent / doc["image"]).convert("L"), dtype=float)
    occ = 1.0 - img / 255.0 if not doc["negate"] else img / 255.0
    expected = np.where(occ > doc["occupied_thresh"], 100, np.where(occ < doc["free_thresh"], 0, -1))[::-1]
    assert (grid.height, grid.width) == img.shape
    assert grid.resolution == pytest.approx(doc["resolution"])
    assert grid.origin == pytest.approx(tuple(doc["origin"]))
    assert grid.counts() == {
        "free": int((expected == 0).sum()),
        "in_between": 0,
        "occupied": int((expected == 100).sum()),
        "unknown": int((expected == -1).sum()),
    }
    np.testing.assert_array_equal(grid.cells, expected)
    assert grid.counts()["occupied"] > 0


@needs_shared
def test_shared_png_and_pgm_of_the_empty_room_agree(tmp_path: Path) -> None:
    pgm = load_map(SHARED_MAPS / "nav2_empty_room.yaml")
    png_yaml = tmp_path / "png.yaml"
    doc = yaml.safe_load((SHARED_MAPS / "nav2_empty_room.yaml").read_text())
    doc["image"] = str(SHARED_MAPS / "empty_room.png")  # absolute image paths are honoured
    png_yaml.write_text(yaml.safe_dump(doc))
    np.testing.assert_array_equal(load_map(png_yaml).cells, pgm.cells)


@needs_shared
def test_shared_warehouse_gimp_comment_and_depot_known_counts() -> None:
    # warehouse.pgm comes from GIMP (a comment line); depot uses nav2's free_thresh 0.25.
    warehouse = load_map(SHARED_MAPS / "nav2_warehouse.yaml")
    assert (warehouse.width, warehouse.height) == (1006, 1674)
    depot = load_map(SHARED_MAPS / "nav2_depot.yaml")
    raw = np.asarray(Image.open(SHARED_MAPS / "depot.pgm"))
    assert depot.counts()["free"] >= int((raw == 205).sum())  # 205 loads as free under 0.25


# -- bad files -------------------------------------------------------------------------------------
GOOD = p5([[0, 254]])


@pytest.mark.parametrize(
    ("keys", "image_bytes", "needle"),
    [
        ({"image": "missing.pgm"}, None, "missing.pgm"),
        ({"resolution": None}, GOOD, "resolution"),
        ({"origin": None}, GOOD, "origin"),
        ({"negate": None}, GOOD, "negate"),
        ({"free_thresh": None}, GOOD, "free_thresh"),
        ({"resolution": -0.05}, GOOD, "resolution"),
        ({"resolution": "fine"}, GOOD, "resolution"),
        ({"origin": [0.0, 0.0]}, GOOD, "origin"),
        ({"negate": 2}, GOOD, "negate"),
        ({"mode": "fuzzy"}, GOOD, "mode"),
        ({"occupied_thresh": 1.5}, GOOD, "occupied_thresh"),
        ({"free_thresh": -0.1}, GOOD, "free_thresh"),
        ({"free_thresh": 0.8}, GOOD, "free_thresh"),
        ({}, b"P5\n4 4\n255\n" + bytes(7), "truncated"),
        ({}, b"P5\n4 4\n", "truncated"),
        ({}, b"P2\n2 2\n255\n0 1 2\n", "truncated"),
        ({}, b"P5\n2 1\n100\n\x00\xff", "maxval"),
        ({}, b"not an image at all", "decode"),
    ],
)
def test_bad_files_raise_input_error_naming_file_and_problem(tmp_path: Path, keys: dict, image_bytes: bytes | None, needle: str) -> None:
    path = write_map(tmp_path, image_bytes, **keys)
    with pytest.raises(InputError) as err:
        load_map(path)
    message = str(err.value)
    assert "\n" not in message
    assert needle in message
    assert "m.yaml" in message or "m.pgm" in message or "missing.pgm" in message


@pytest.mark.parametrize("text", ["- just\n- a list\n", "image: [unclosed\n", "42\n"])
def test_yaml_that_is_not_a_mapping(tmp_path: Path, text: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match="bad.yaml"):
        load_map(path)


def test_missing_yaml(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="nope.yaml: map YAML not found"):
        load_map(tmp_path / "nope.yaml")


def test_numbers_in_exponent_form_are_numbers(tmp_path) -> None:
    """YAML 1.1 (PyYAML) reads ``5e-2`` as a string; map_server reads it as a number, and so do we."""
    grid = OccupancyGrid(np.zeros((4, 6), dtype=np.int8), resolution=0.05, origin=(0.0, 0.0, 0.0))
    save_map(grid, tmp_path / "m.yaml")
    text = (tmp_path / "m.yaml").read_text()
    lines = [("resolution: 5e-2" if ln.startswith("resolution:") else ln) for ln in text.splitlines()]
    (tmp_path / "e.yaml").write_text("\n".join(lines) + "\n")
    (tmp_path / "e.pgm").write_bytes((tmp_path / "m.pgm").read_bytes())
    (tmp_path / "e.yaml").write_text((tmp_path / "e.yaml").read_text().replace("m.pgm", "e.pgm"))
    assert load_map(tmp_path / "e.yaml").resolution == 0.05
    quoted = (tmp_path / "e.yaml").read_text().replace("resolution: 5e-2", 'resolution: "5e-2"')
    (tmp_path / "q.yaml").write_text(quoted)
    with pytest.raises(InputError, match="resolution"):  # a quoted string stays a string
        load_map(tmp_path / "q.yaml")
