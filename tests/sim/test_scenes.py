"""Scenes: built-ins, YAML primitives, PNG height maps, feature maps, pictures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from sim.scenes import (
    BUILTIN,
    SceneError,
    builtin_names,
    load_scene,
    render_scene,
    scene_from_mapping,
)


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_scenes_load(name: str) -> None:
    s = load_scene(name)
    assert s.name == name
    assert s.cell_mm <= 0.5
    assert s.token_mm == (0.0, 0.0, 145.0, 145.0)
    ny, nx = s.shape
    assert s.height_mm.shape == s.material.shape == s.labels.shape == (ny, nx)
    gx0, gy0, gx1, gy1 = s.extent_mm
    wx0, wy0, wx1, wy1 = s.workspace_mm
    assert gx0 + 7 <= wx0 < wx1 <= gx1 - 7 and gy0 + 7 <= wy0 < wy1 <= gy1 - 7
    fm = s.feature_map()
    assert fm.objects.shape == (ny, nx)
    if name == "token_edge":
        assert wx1 > 145 and wy1 > 145  # past the top and right edges
        assert not fm.objects.any()
    else:
        assert 7.5 <= wx0 and wx1 <= 137.5 and 7.5 <= wy0 and wy1 <= 137.5
        assert 0.05 < fm.objects.mean() < 0.5
    i, j = s.index(72.5, 72.5)
    assert s.labels[i, j] >= 0


def test_builtin_scene_contents() -> None:
    assert builtin_names() == ("leather_n", "leather_triangles", "acrylic_shapes", "tape", "leaf", "token_edge")
    heights = {n: float(load_scene(n).height_mm.max()) for n in BUILTIN}
    assert heights["acrylic_shapes"] == pytest.approx(3.0)
    assert heights["leather_n"] == pytest.approx(1.5)
    assert heights["tape"] == pytest.approx(0.45)  # duct (0.3) on painter's (0.15) where they cross
    assert 0.4 <= heights["leaf"] <= 1.5
    tape = load_scene("tape")
    assert {"painters_tape", "duct_tape"} <= {m.name for m in tape.materials}
    assert tape.material_at(40.0, 40.0).name == "painters_tape"
    assert tape.material_at(92.0, 80.0).name == "duct_tape"
    assert tape.height_at(92.0, 40.0) == pytest.approx(0.45)
    leaf = load_scene("leaf")
    assert leaf.material_at(72.0, 72.0).name == "leaf"
    assert leaf.material_at(20.0, 120.0).name == "acrylic"
    # off the token the surface drops to the bed
    edge = load_scene("token_edge")
    assert edge.height_at(150.0, 100.0) == pytest.approx(-edge.carrier_thickness_mm)
    assert edge.material_at(150.0, 100.0).name == "bed"
    assert edge.height_at(140.0, 100.0) == 0.0


PRIMS = {
    "name": "prims",
    "workspace_mm": [10, 10, 135, 135],
    "features": [
        {"name": "rect", "shape": "rectangle", "center_mm": [40, 40], "size_mm": [30, 16], "angle_deg": 30, "height_mm": 3.0, "material": "acrylic"},
        {"name": "disc", "shape": "circle", "center_mm": [100, 40], "radius_mm": 12.3, "height_mm": 1.5, "material": "leather"},
        {"name": "tri", "shape": "polygon", "points_mm": [[20, 80], [60, 80], [40, 125]], "height_mm": 0.4, "material": "leaf"},
        {"name": "strip", "shape": "polyline", "points_mm": [[70, 70], [130, 90], [130, 130]], "width_mm": 8, "caps": "butt", "height_mm": 0.15, "material": "painters_tape"},
        {"name": "stack", "shape": "circle", "center_mm": [130, 110], "radius_mm": 3, "height_mm": 0.3, "mode": "add", "material": "duct_tape"},
    ],
}


def _inside_rect(x, y, cx, cy, w, h, deg):
    a = math.radians(deg)
    u = (x - cx) * math.cos(a) + (y - cy) * math.sin(a)
    v = -(x - cx) * math.sin(a) + (y - cy) * math.cos(a)
    return np.maximum(np.abs(u) - w / 2, np.abs(v) - h / 2)  # signed distance-like (mm)


def _seg_dist(x, y, a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    t = np.clip(((x - a[0]) * d[0] + (y - a[1]) * d[1]) / (d @ d), 0, 1)
    return np.hypot(x - a[0] - t * d[0], y - a[1] - t * d[1]), t


def test_primitives_sit_where_the_file_says() -> None:
    s = scene_from_mapping(PRIMS)
    xc, yc = s.cell_centres()
    x, y = np.meshgrid(xc, yc)
    cell = s.cell_mm
    fm = s.feature_map()
    label = {n: k + 1 for k, n in enumerate(s.feature_names)}

    def check(mask_true_inner, mask_true_outer, name):
        got = s.labels == label[name]
        # every cell well inside is painted, no cell well outside is (within one cell)
        assert got[mask_true_inner].all(), name
        assert not got[~mask_true_outer].any(), name

    r = _inside_rect(x, y, 40, 40, 30, 16, 30)
    check(r < -cell, r < cell, "rect")
    assert s.height_at(40, 40) == 3.0 and s.material_at(40, 40).name == "acrylic"
    d = np.hypot(x - 100, y - 40)
    check(d < 12.3 - cell, d < 12.3 + cell, "disc")
    assert s.material_at(100, 40).name == "leather" and s.height_at(100, 40) == 1.5
    # triangle: inside = all three half-planes
    from sim.scenes import polygon_mask

    tri = np.array([[20, 80], [60, 80], [40, 125]], float)
    inner = polygon_mask(xc, yc, tri) & ~fm.edges
    assert (s.labels[inner] == label["tri"]).all()
    dist = np.minimum.reduce([_seg_dist(x, y, tri[k], tri[(k + 1) % 3])[0] for k in range(3)])
    check(polygon_mask(xc, yc, tri) & (dist > cell), polygon_mask(xc, yc, tri) | (dist < cell), "tri")
    # strip with butt caps: within width/2 of the path, not beyond its ends
    d1, t1 = _seg_dist(x, y, (70, 70), (130, 90))
    d2, _ = _seg_dist(x, y, (130, 90), (130, 130))
    near = np.minimum(d1, d2)
    got = s.labels == label["strip"]
    assert not got[near > 4 + cell].any()
    assert got[(d1 < 4 - cell) & (t1 > 0.05) & (t1 < 0.95)].all()
    assert not got[(x < 70 - cell) & (np.abs(y - 70) < 2)].any()  # butt cap at the start
    # 'add' stacks on what lies below
    assert s.height_at(130, 110) == pytest.approx(0.45)
    assert s.height_at(75, 130) == 0.0
    # edges ring the objects; objects are the painted cells
    assert (fm.objects == (s.labels > 0)).all()
    i, j = s.index(40 + 15 * math.cos(math.radians(30)), 40 + 15 * math.sin(math.radians(30)))
    assert fm.edges[i - 1 : i + 2, j - 1 : j + 2].any()
    assert not fm.edges[s.index(40, 40)]
    assert fm.sample(np.array([40.0, 5.0]), np.array([40.0, 5.0]), "objects").tolist() == [True, False]
    assert fm.salient(5.0).sum() > fm.salient().sum()


def test_png_scene_with_yaml(tmp_path: Path) -> None:
    import cv2

    img = np.zeros((100, 120), np.uint8)  # 0.5 mm/px -> 60 x 50 mm
    img[10:30, 20:60] = 150  # rows from the top
    mat = np.zeros_like(img)
    mat[10:30, 20:60] = 1
    cv2.imwrite(str(tmp_path / "bump.png"), img)
    cv2.imwrite(str(tmp_path / "bump_mat.png"), mat)
    _write(tmp_path / "bump.yaml", {"mm_per_px": 0.5, "mm_per_level": 0.01, "origin_mm": [10, 20], "materialmap": "bump_mat.png", "material_names": ["acrylic", "leather"]})
    s = load_scene(tmp_path / "bump.png")
    assert s.name == "bump"
    # image rows 10..29 from the top of a 100-row image: y from 20 + (100-30)*0.5 = 55 to 65 mm
    # columns 20..59: x from 10 + 10 = 20 to 40 mm
    assert s.height_at(30.0, 60.0) == pytest.approx(1.5)
    assert s.material_at(30.0, 60.0).name == "leather"
    fm = s.feature_map()
    xc, yc = s.cell_centres()
    x, y = np.meshgrid(xc, yc)
    inner = (x > 20 + 0.5) & (x < 40 - 0.5) & (y > 55 + 0.5) & (y < 65 - 0.5)
    outer = (x > 20 - 0.5) & (x < 40 + 0.5) & (y > 55 - 0.5) & (y < 65 + 0.5)
    assert fm.objects[inner].all() and not fm.objects[~outer].any()
    assert s.height_at(15.0, 60.0) == 0.0


def test_png_scene_defaults(tmp_path: Path) -> None:
    import cv2

    img = np.zeros((290, 290), np.uint8)  # spans the 145 mm token: 0.5 mm/px
    img[-40:-20, 100:140] = 50  # near the bottom of the image: y 10..20 mm
    cv2.imwrite(str(tmp_path / "plain.png"), img)
    s = load_scene(str(tmp_path / "plain.png"))
    assert s.height_at(60.0, 15.0) == pytest.approx(50 * 0.02)  # documented 0.02 mm per level
    assert s.material_at(60.0, 15.0).name == "acrylic"
    assert s.feature_map().objects.sum() == pytest.approx(20 * 40, abs=60)


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"features": [{"shape": "hexagon", "height_mm": 1}]}, "shape"),
        ({"features": [{"shape": "circle", "center_mm": [50, 50], "radius_mm": 5, "height_mm": 1, "material": "velvet"}]}, "velvet"),
        ({"features": [{"shape": "circle", "center_mm": [50, 50], "height_mm": 1}]}, "radius_mm"),
        ({"features": [{"shape": "circle", "center_mm": [50, 50], "radius_mm": 5}]}, "height_mm"),
        ({"features": [{"shape": "polygon", "points_mm": [[0, 0], [1, 1]], "height_mm": 1}]}, "points_mm"),
        ({"features": [{"shape": "circle", "center_mm": [500, 500], "radius_mm": 5, "height_mm": 1}]}, "covers no cell"),
        ({"features": [{"shape": "circle", "center_mm": [50, 50], "radius_mm": 5, "height_mm": 1, "colour": "red"}]}, "colour"),
        ({"workspace_mm": [10, 10, 5, 50]}, "workspace_mm"),
        ({"cell_mm": 5}, "cell_mm"),
        ({"colour": 1}, "colour"),
        ({"materials": {"foam": {"friction": "lots"}}}, "friction"),
    ],
)
def test_bad_scene_files_name_the_problem(change: dict, needle: str) -> None:
    data = {"name": "bad", **change}
    with pytest.raises(SceneError, match=needle):
        scene_from_mapping(data)


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match="built-in"):
        load_scene("no_such_scene")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(SceneError, match=r"\.yaml"):
        load_scene(tmp_path / "x.txt")
    (tmp_path / "broken.yaml").write_text("features: [unclosed")
    with pytest.raises(SceneError, match="invalid YAML"):
        load_scene(tmp_path / "broken.yaml")
    (tmp_path / "colour.png").write_bytes(b"not a png")
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "colour.png")


def test_custom_material(tmp_path: Path) -> None:
    data = {"materials": {"foam": {"friction": 1.1, "stiffness_n_mm": 2.0, "texture_wavelength_mm": 2.0, "texture_amplitude_um": 80}},
            "features": [{"shape": "circle", "center_mm": [70, 70], "radius_mm": 20, "height_mm": 2.0, "material": "foam"}]}
    s = load_scene(_write(tmp_path / "foam.yaml", data))
    m = s.material_at(70, 70)
    assert (m.name, m.friction, m.stiffness_n_mm) == ("foam", 1.1, 2.0)


def test_texture_field_is_unit_rms_at_its_wavelength() -> None:
    from sim.materials import MATERIALS

    m = MATERIALS["leather"]
    x = np.linspace(0, 300, 20001)
    t = m.texture(x, 0.3 * x)
    assert t.std() == pytest.approx(1.0, rel=0.15)
    assert m.texture_at(1.234, 5.678) == pytest.approx(float(m.texture(1.234, 5.678)))
    spec = np.abs(np.fft.rfft(m.texture(x, 0.0 * x))) ** 2
    f = np.fft.rfftfreq(len(x), x[1] - x[0])
    peak = f[np.argmax(spec[1:]) + 1]
    assert 1 / 1.5 / 1.2 < peak < 1 / 1.5 / 0.8 * 1.0 / 0.8  # near 1 / wavelength (directions spread it down)


def test_render_scene(tmp_path: Path) -> None:
    out = render_scene(load_scene("tape"), tmp_path / "tape.png", dpi=40)
    assert out.is_file() and out.stat().st_size > 5000
    with pytest.raises(SceneError, match="png"):
        render_scene(load_scene("tape"), tmp_path / "tape.jpg")


def test_cli_scenes_list_and_show(tmp_path: Path, capsys) -> None:
    import json

    from hapctl.cli import main

    assert main(["scenes", "list", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    names = [r["name"] for r in json.loads(out[-1])["scenes"]]
    assert names == list(BUILTIN)
    png = tmp_path / "leaf.png"
    assert main(["scenes", "show", "leaf", "--out", str(png), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert png.is_file() and summary["out"] == str(png) and summary["name"] == "leaf"
    # a scene file works the same way
    f = _write(tmp_path / "mine.yaml", {"features": [{"shape": "circle", "center_mm": [70, 70], "radius_mm": 10, "height_mm": 1.0}]})
    assert main(["scenes", "show", str(f), "--out", str(tmp_path / "mine.png")]) == 0
    capsys.readouterr()
    assert main(["scenes", "show", "no_such", "--out", str(png)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no built-in scene")
