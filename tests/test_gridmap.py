import logging
import math

import numpy as np
import pytest
import yaml
from PIL import Image

from scanbot.errors import MapError
from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap, load_map, save_map


def write_map(tmp_path, pixels, name="m.png", **meta):
    """An 8-bit grey image and a YAML (m.yaml) naming it; ``meta`` overrides YAML keys."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(tmp_path / name)
    doc = {"image": name, "resolution": 0.1, "origin": [0.0, 0.0, 0.0], "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196}
    doc.update(meta)
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(doc))
    return tmp_path / "m.yaml"


def test_trinary_thresholds_and_row_flip(tmp_path):
    # top image row: free 254, unknown 205, occupied 0; bottom row: thresholds' edges
    # p = (255 - v) / 255: v=205 -> 0.196 (not < free_thresh: unknown), v=89 -> 0.651 (occupied)
    px = [[254, 205, 0], [206, 90, 89]]
    g = load_map(write_map(tmp_path, px))
    assert g.shape == (2, 3)
    # row 0 of the grid is the bottom image row
    assert g.occupancy[1].tolist() == [FREE, UNKNOWN, OCCUPIED]
    assert g.occupancy[0].tolist() == [FREE, UNKNOWN, OCCUPIED]


def test_negate_swaps_black_and_white(tmp_path):
    g = load_map(write_map(tmp_path, [[0, 255]], negate=1))
    assert g.occupancy[0].tolist() == [FREE, OCCUPIED]


def test_scale_mode_keeps_probabilities_and_alpha_unknown(tmp_path):
    rgba = np.zeros((1, 3, 4), np.uint8)
    rgba[0, 0] = [254, 254, 254, 255]      # free
    rgba[0, 1] = [128, 128, 128, 255]      # p = 0.498 -> in between
    rgba[0, 2] = [254, 254, 254, 0]        # transparent -> unknown in scale mode
    Image.fromarray(rgba, "RGBA").save(tmp_path / "m.png")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"image": "m.png", "resolution": 0.05, "origin": [0, 0, 0],
                                                     "negate": 0, "occupied_thresh": 0.65,
                                                     "free_thresh": 0.196, "mode": "scale"}))
    g = load_map(tmp_path / "m.yaml")
    row = g.occupancy[0].tolist()
    assert row[0] == FREE and row[2] == UNKNOWN
    ratio = ((255 - 128) / 255 - 0.196) / (0.65 - 0.196)
    assert row[1] == round(1 + 98 * ratio)
    assert not g.free[0, 1]  # a probability is never free


def test_raw_mode_reads_values(tmp_path):
    g = load_map(write_map(tmp_path, [[0, 100, 255, 50]], mode="raw"))
    assert g.occupancy[0].tolist() == [0, 100, UNKNOWN, 50]


def test_rgb_is_averaged_like_map_server(tmp_path):
    rgb = np.zeros((1, 2, 3), np.uint8)
    rgb[0, 0] = [254, 254, 254]
    rgb[0, 1] = [255, 0, 0]                # mean 85 -> p = 0.667 -> occupied
    Image.fromarray(rgb, "RGB").save(tmp_path / "m.png")
    g = load_map(write_map(tmp_path, [[0]], name="unused.png"), image=tmp_path / "m.png")
    assert g.occupancy[0].tolist() == [FREE, OCCUPIED]


def test_rgba_trinary_keeps_unknown_and_warns(tmp_path, caplog):
    rgba = np.full((1, 2, 4), 255, np.uint8)
    rgba[0, 0, :3] = 205                   # unknown grey; map_server's alpha average would make it free
    rgba[0, 1, :3] = 254
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    path = write_map(tmp_path, [[0]], name="unused.png")
    with caplog.at_level(logging.WARNING):
        g = load_map(path, image=tmp_path / "a.png")
    assert g.occupancy[0].tolist() == [UNKNOWN, FREE]
    assert "alpha" in caplog.text


def test_sixteen_bit_png(tmp_path):
    img = Image.fromarray(np.array([[65535, 0]], dtype=np.uint16))
    img.save(tmp_path / "d.png")
    g = load_map(write_map(tmp_path, [[0]], name="unused.png"), image=tmp_path / "d.png")
    assert g.occupancy[0].tolist() == [FREE, OCCUPIED]


def test_origin_with_yaw_maps_cells_to_world():
    g = GridMap(np.zeros((4, 6), np.int8), 0.5, origin_x_m=1.0, origin_y_m=2.0, origin_yaw_rad=math.pi / 2)
    x, y = g.cell_to_world(0, 0)
    # the cell centre (0.25, 0.25) in the grid frame, turned by 90 degrees
    assert np.allclose([x, y], [1.0 - 0.25, 2.0 + 0.25])
    ix, iy = g.world_to_cell(*g.cell_to_world(np.arange(6), np.full(6, 3)))
    assert ix.tolist() == list(range(6)) and iy.tolist() == [3] * 6


def test_missing_image_names_it_and_offers_image_flag(tmp_path):
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"image": "nope.pgm", "resolution": 0.1, "origin": [0, 0, 0]}))
    with pytest.raises(MapError, match=r"nope\.pgm.*--image"):
        load_map(tmp_path / "m.yaml")


def test_nan_yaw_warns_and_uses_zero(tmp_path, caplog):
    path = write_map(tmp_path, [[254]])
    text = path.read_text().replace("- 0.0\n- 0.0\n- 0.0", "- 0.0\n- 0.0\n- .nan")
    path.write_text(text)
    with caplog.at_level(logging.WARNING):
        g = load_map(path)
    assert g.origin_yaw_rad == 0.0 and "NaN" in caplog.text


@pytest.mark.parametrize("meta, msg", [
    ({"resolution": 0}, "resolution"),
    ({"resolution": -0.1}, "resolution"),
    ({"origin": [0, 0]}, "origin"),
    ({"mode": "fancy"}, "mode"),
    ({"free_thresh": 0.9}, "free_thresh"),
    ({"negate": 7}, "negate"),
])
def test_bad_yaml_values_are_one_line_errors(tmp_path, meta, msg):
    with pytest.raises(MapError, match=msg) as exc:
        load_map(write_map(tmp_path, [[254]], **meta))
    assert "\n" not in str(exc.value)


def test_not_yaml_and_missing_file(tmp_path):
    (tmp_path / "bad.yaml").write_text("image: [unclosed")
    with pytest.raises(MapError, match="not valid YAML"):
        load_map(tmp_path / "bad.yaml")
    with pytest.raises(MapError, match="does not exist"):
        load_map(tmp_path / "absent.yaml")


def test_unreadable_image(tmp_path):
    path = write_map(tmp_path, [[254]])
    (tmp_path / "m.png").write_bytes(b"not a png")
    with pytest.raises(MapError, match="cannot be read"):
        load_map(path)


def test_save_then_load_round_trip(tmp_path):
    occ = np.array([[0, 100, -1], [0, 0, 100]], dtype=np.int8)
    g = GridMap(occ, 0.05, 1.0, -2.0, 0.0)
    g2 = load_map(save_map(g, tmp_path / "x.yaml"))
    assert (g2.occupancy == occ).all()
    assert (g2.resolution_m, g2.origin_x_m, g2.origin_y_m) == (0.05, 1.0, -2.0)
