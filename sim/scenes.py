"""Tactile scenes: a 145 mm acrylic token with features, as a height map and a material map.

A scene is a grid over the scene frame (mm, origin at the token's lower-left corner, x right,
y up), indexed `[row, col] = [y, x]`, row 0 at the bottom, cell centres at
`x0 + (j + 0.5) * cell_mm`. Each cell holds the height of the top surface above the token's top
face (mm; cells off the token hold `-carrier_thickness_mm`, the bed), a material index, and the
label of the feature that painted it (0: the bare token, -1: off the token).

Scenes come from YAML files (see docs/simulation.md, "Scene files"):

```yaml
name: my_token
workspace_mm: [7.5, 7.5, 137.5, 137.5]    # the rectangle the fingertip may reach
features:                                   # painted in order, later over earlier
  - {shape: rectangle, center_mm: [40, 40], size_mm: [30, 20], angle_deg: 15, height_mm: 3.0, material: acrylic}
  - {shape: circle, center_mm: [100, 40], radius_mm: 15, height_mm: 1.5, material: leather}
  - {shape: polygon, points_mm: [[20, 80], [60, 80], [40, 120]], height_mm: 1.5, material: leather}
  - {shape: polyline, points_mm: [[0, 100], [145, 100]], width_mm: 24, caps: butt, height_mm: 0.15, material: painters_tape}
  - {shape: polyline, points_mm: [[90, 0], [90, 145]], width_mm: 24, caps: butt, height_mm: 0.3, mode: add, material: duct_tape}
```

or from a greyscale PNG height map (8 or 16 bit) with a YAML beside it (same stem) giving
`mm_per_px`, `mm_per_level`, `origin_mm`, and optionally `materialmap` (a PNG of material
indices) with `material_names`. Without a YAML the documented defaults apply: the image spans
the token's width, 0.02 mm per grey level for 8-bit images (0.0001 mm for 16-bit), every cell
acrylic.

`Scene.feature_map()` gives the ground truth used to judge entropy maps: object masks and edges
at the scene grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sim.materials import MATERIALS, Material, SimConfigError, material_from_mapping

TOKEN_MM = 145.0
DEFAULT_CELL_MM = 0.5
DEFAULT_CARRIER_MM = 6.0  # 6 mm cast acrylic carrier: the drop past the token edge
GRID_MARGIN_MM = 12.0  # grid beyond the workspace: the fingertip's radius plus a safety margin
BUILTIN = ("leather_n", "leather_triangles", "acrylic_shapes", "tape", "leaf", "token_edge")
EDGE_HEIGHT_STEP_MM = 0.02  # a height step above this between neighbouring cells is an edge


class SceneError(SimConfigError):
    """A scene name, scene file or feature description is invalid (the message says which)."""


@dataclass(frozen=True)
class FeatureMap:
    """Ground truth of a scene at its grid: object masks and edges, for judging entropy maps.

    `objects[r, c]`: the cell lies on a feature (anything painted on the bare token).
    `edges[r, c]`: the cell borders a change of feature, material or height (> 0.02 mm), or the
    token's own edge; both cells of each such pair are marked.
    `labels[r, c]`: the feature index (0 bare token, -1 off the token, k > 0 the k-th feature).
    """

    objects: np.ndarray
    edges: np.ndarray
    labels: np.ndarray
    origin_mm: tuple[float, float]
    cell_mm: float
    names: tuple[str, ...]

    def salient(self, radius_mm: float = 0.0) -> np.ndarray:
        """Objects or edges, dilated by `radius_mm` (e.g. the sensor's footprint radius)."""
        mask = self.objects | self.edges
        if radius_mm <= 0:
            return mask
        return _dilate(mask, radius_mm / self.cell_mm)

    def sample(self, x_mm: np.ndarray, y_mm: np.ndarray, which: str = "salient", radius_mm: float = 0.0) -> np.ndarray:
        """The map (`objects`, `edges` or `salient`) at scene positions (nearest cell); False
        outside the grid. Use it to put the ground truth on another grid (an entropy map's)."""
        grid = {"objects": self.objects, "edges": self.edges}.get(which)
        if grid is None:
            if which != "salient":
                raise SceneError(f"which: expected objects, edges or salient, got {which!r}")
            grid = self.salient(radius_mm)
        elif radius_mm > 0:
            grid = _dilate(grid, radius_mm / self.cell_mm)
        x = np.asarray(x_mm, dtype=float)
        y = np.asarray(y_mm, dtype=float)
        j = np.floor((x - self.origin_mm[0]) / self.cell_mm).astype(int)
        i = np.floor((y - self.origin_mm[1]) / self.cell_mm).astype(int)
        ny, nx = grid.shape
        inside = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
        out = np.zeros(np.broadcast(x, y).shape, dtype=bool)
        out[inside] = grid[i[inside], j[inside]]
        return out


def _dilate(mask: np.ndarray, radius_cells: float) -> np.ndarray:
    r = math.floor(radius_cells)
    out = mask.copy()
    ny, nx = mask.shape
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            if di * di + dj * dj > radius_cells * radius_cells or (di == 0 and dj == 0):
                continue
            src = mask[max(0, -di) : ny - max(0, di), max(0, -dj) : nx - max(0, dj)]
            out[max(0, di) : ny - max(0, -di), max(0, dj) : nx - max(0, -dj)] |= src
    return out


@dataclass(frozen=True, eq=False)
class Scene:
    """A tactile scene on its grid (see the module docstring for frames and conventions)."""

    name: str
    height_mm: np.ndarray  # (ny, nx) float64: top surface above the token's top face
    material: np.ndarray  # (ny, nx) int16: index into `materials`
    labels: np.ndarray  # (ny, nx) int16: 0 bare token, -1 off token, k > 0 feature k
    materials: tuple[Material, ...]
    feature_names: tuple[str, ...]  # name of feature k at index k - 1
    cell_mm: float
    origin_mm: tuple[float, float]  # lower-left corner of the grid (cell edge), scene frame
    token_mm: tuple[float, float, float, float]  # the token rectangle x0, y0, x1, y1
    workspace_mm: tuple[float, float, float, float]  # reachable rectangle x0, y0, x1, y1
    carrier_thickness_mm: float = DEFAULT_CARRIER_MM
    description: str = ""
    source: str = field(default="")

    def __post_init__(self) -> None:
        ny, nx = self.height_mm.shape
        if self.material.shape != (ny, nx) or self.labels.shape != (ny, nx):
            raise SceneError(f"scene {self.name}: height, material and label maps differ in shape")
        if not np.all(np.isfinite(self.height_mm)):
            raise SceneError(f"scene {self.name}: height map has non-finite values")
        if self.material.min() < 0 or self.material.max() >= len(self.materials):
            raise SceneError(f"scene {self.name}: material index outside 0..{len(self.materials) - 1}")
        x0, y0, x1, y1 = self.workspace_mm
        gx0, gy0, gx1, gy1 = self.extent_mm
        if not (x1 > x0 and y1 > y0):
            raise SceneError(f"scene {self.name}: workspace_mm {self.workspace_mm} is empty")
        if x0 < gx0 or y0 < gy0 or x1 > gx1 or y1 > gy1:
            raise SceneError(f"scene {self.name}: workspace_mm {self.workspace_mm} leaves the grid {self.extent_mm}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.height_mm.shape  # type: ignore[return-value]

    @property
    def extent_mm(self) -> tuple[float, float, float, float]:
        ny, nx = self.height_mm.shape
        x0, y0 = self.origin_mm
        return (x0, y0, x0 + nx * self.cell_mm, y0 + ny * self.cell_mm)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x centres of the columns and y centres of the rows (mm)."""
        ny, nx = self.height_mm.shape
        x0, y0 = self.origin_mm
        return x0 + (np.arange(nx) + 0.5) * self.cell_mm, y0 + (np.arange(ny) + 0.5) * self.cell_mm

    def index(self, x_mm: float, y_mm: float) -> tuple[int, int]:
        """(row, col) of the cell containing a scene position (clamped to the grid)."""
        ny, nx = self.height_mm.shape
        j = math.floor((x_mm - self.origin_mm[0]) / self.cell_mm)
        i = math.floor((y_mm - self.origin_mm[1]) / self.cell_mm)
        return min(max(i, 0), ny - 1), min(max(j, 0), nx - 1)

    def height_at(self, x_mm: float, y_mm: float) -> float:
        return float(self.height_mm[self.index(x_mm, y_mm)])

    def material_at(self, x_mm: float, y_mm: float) -> Material:
        return self.materials[int(self.material[self.index(x_mm, y_mm)])]

    def material_index(self, name: str) -> int:
        for k, m in enumerate(self.materials):
            if m.name == name:
                return k
        raise SceneError(f"scene {self.name} has no material {name!r}")

    @cached_property
    def _feature_map(self) -> FeatureMap:
        lab = self.labels
        mat = self.material
        h = self.height_mm
        edges = np.zeros(lab.shape, dtype=bool)
        for axis in (0, 1):
            a = [slice(None), slice(None)]
            b = [slice(None), slice(None)]
            a[axis] = slice(0, -1)
            b[axis] = slice(1, None)
            ta, tb = tuple(a), tuple(b)
            diff = (lab[ta] != lab[tb]) | (mat[ta] != mat[tb]) | (np.abs(h[ta] - h[tb]) > EDGE_HEIGHT_STEP_MM)
            edges[ta] |= diff
            edges[tb] |= diff
        return FeatureMap(
            objects=lab > 0,
            edges=edges,
            labels=lab.copy(),
            origin_mm=self.origin_mm,
            cell_mm=self.cell_mm,
            names=self.feature_names,
        )

    def feature_map(self) -> FeatureMap:
        """Ground-truth object masks and edges at the scene grid."""
        return self._feature_map

    def summary(self) -> dict[str, Any]:
        fm = self.feature_map()
        used = sorted({self.materials[int(k)].name for k in np.unique(self.material)})
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "cell_mm": self.cell_mm,
            "grid": list(self.shape),
            "extent_mm": list(self.extent_mm),
            "token_mm": list(self.token_mm),
            "workspace_mm": list(self.workspace_mm),
            "height_range_mm": [float(self.height_mm.min()), float(self.height_mm.max())],
            "materials": used,
            "features": list(self.feature_names),
            "object_fraction": float(fm.objects.mean()),
            "edge_fraction": float(fm.edges.mean()),
        }


# --------------------------------------------------------------------------------------------
# rasterising primitives


def _as_points(value: Any, where: str, min_points: int) -> np.ndarray:
    try:
        pts = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{where}: expected a list of [x, y] points in mm") from exc
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < min_points or not np.all(np.isfinite(pts)):
        raise SceneError(f"{where}: expected at least {min_points} [x, y] points in mm, got {value!r}")
    return pts


def _number(spec: dict[str, Any], key: str, where: str, default: float | None = None, positive: bool = False) -> float:
    if key not in spec:
        if default is None:
            raise SceneError(f"{where}: missing {key}")
        return default
    v = spec[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SceneError(f"{where}.{key}: expected a number, got {v!r}")
    if positive and v <= 0:
        raise SceneError(f"{where}.{key}: must be > 0, got {v!r}")
    return float(v)


def _pair(spec: dict[str, Any], key: str, where: str) -> tuple[float, float]:
    if key not in spec:
        raise SceneError(f"{where}: missing {key}")
    pts = _as_points([spec[key]], f"{where}.{key}", 1)
    return float(pts[0, 0]), float(pts[0, 1])


def polygon_mask(xc: np.ndarray, yc: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Cells whose centres lie inside the polygon `pts` (even-odd rule); xc, yc broadcast."""
    x = xc[None, :]
    y = yc[:, None]
    inside = np.zeros((len(yc), len(xc)), dtype=bool)
    n = len(pts)
    for k in range(n):
        x1, y1 = pts[k]
        x2, y2 = pts[(k + 1) % n]
        if y1 == y2:
            continue
        cond = (y1 > y) != (y2 > y)
        xcross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= cond & (x < xcross)
    return inside


def polyline_mask(xc: np.ndarray, yc: np.ndarray, pts: np.ndarray, width_mm: float, caps: str) -> np.ndarray:
    """Cells whose centres lie within width/2 of the polyline (round joins; round or butt caps)."""
    x = xc[None, :]
    y = yc[:, None]
    half = width_mm / 2.0
    mask = np.zeros((len(yc), len(xc)), dtype=bool)
    for k in range(len(pts) - 1):
        (x1, y1), (x2, y2) = pts[k], pts[k + 1]
        dx, dy = x2 - x1, y2 - y1
        length2 = dx * dx + dy * dy
        if length2 == 0:
            continue
        t = ((x - x1) * dx + (y - y1) * dy) / length2
        perp = np.abs((x - x1) * dy - (y - y1) * dx) / math.sqrt(length2)
        mask |= (t >= 0) & (t <= 1) & (perp <= half)
    ends = range(len(pts)) if caps == "round" else range(1, len(pts) - 1)
    for k in ends:
        px, py = pts[k]
        mask |= (x - px) ** 2 + (y - py) ** 2 <= half * half
    return mask


def _rectangle_points(spec: dict[str, Any], where: str) -> np.ndarray:
    cx, cy = _pair(spec, "center_mm", where)
    size = _as_points([spec.get("size_mm")], f"{where}.size_mm", 1)[0]
    if np.any(size <= 0):
        raise SceneError(f"{where}.size_mm: must be positive, got {spec.get('size_mm')!r}")
    a = math.radians(_number(spec, "angle_deg", where, 0.0))
    w, h = size / 2.0
    corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]])
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return corners @ rot.T + np.array([cx, cy])


def feature_mask(spec: dict[str, Any], xc: np.ndarray, yc: np.ndarray, where: str) -> np.ndarray:
    """The cells a feature description covers."""
    shape = spec.get("shape")
    if shape == "rectangle":
        return polygon_mask(xc, yc, _rectangle_points(spec, where))
    if shape == "circle":
        cx, cy = _pair(spec, "center_mm", where)
        r = _number(spec, "radius_mm", where, positive=True)
        return (xc[None, :] - cx) ** 2 + (yc[:, None] - cy) ** 2 <= r * r
    if shape == "polygon":
        return polygon_mask(xc, yc, _as_points(spec.get("points_mm"), f"{where}.points_mm", 3))
    if shape == "polyline":
        pts = _as_points(spec.get("points_mm"), f"{where}.points_mm", 2)
        width = _number(spec, "width_mm", where, positive=True)
        caps = spec.get("caps", "round")
        if caps not in ("round", "butt"):
            raise SceneError(f"{where}.caps: expected round or butt, got {caps!r}")
        return polyline_mask(xc, yc, pts, width, caps)
    raise SceneError(f"{where}.shape: expected rectangle, circle, polygon or polyline, got {shape!r}")


# --------------------------------------------------------------------------------------------
# building scenes from mappings, YAML and PNG

_SCENE_KEYS = {
    "name", "description", "cell_mm", "token_mm", "carrier_thickness_mm", "workspace_mm",
    "extent_mm", "base_material", "materials", "features", "heightmap", "mm_per_px",
    "mm_per_level", "origin_mm", "materialmap", "material_names",
}
_FEATURE_KEYS = {
    "shape", "name", "height_mm", "material", "mode", "center_mm", "size_mm", "angle_deg",
    "radius_mm", "points_mm", "width_mm", "caps",
}


def _rect(value: Any, where: str) -> tuple[float, float, float, float]:
    try:
        r = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"{where}: expected [x0, y0, x1, y1] in mm, got {value!r}") from exc
    if len(r) != 4 or not all(math.isfinite(v) for v in r) or not (r[2] > r[0] and r[3] > r[1]):
        raise SceneError(f"{where}: expected [x0, y0, x1, y1] with x1 > x0 and y1 > y0, got {value!r}")
    return r  # type: ignore[return-value]


def scene_from_mapping(data: dict[str, Any], base_dir: Path | None = None, source: str = "") -> Scene:
    """Build a scene from a parsed scene file (see the module docstring)."""
    if not isinstance(data, dict):
        raise SceneError(f"{source or 'scene'}: expected a mapping at the top level")
    unknown = sorted(set(data) - _SCENE_KEYS)
    if unknown:
        raise SceneError(f"{source or 'scene'}: unknown key {unknown[0]!r} (known: {', '.join(sorted(_SCENE_KEYS))})")
    name = str(data.get("name") or (Path(source).stem if source else "scene"))
    where = f"scene {name}"
    cell = _number(data, "cell_mm", where, DEFAULT_CELL_MM, positive=True)
    if cell > 2.0:
        raise SceneError(f"{where}.cell_mm: at most 2 mm (features need 0.5 mm), got {cell}")
    tw, th = (TOKEN_MM, TOKEN_MM)
    if "token_mm" in data:
        tw, th = _as_points([data["token_mm"]], f"{where}.token_mm", 1)[0]
        if tw <= 0 or th <= 0:
            raise SceneError(f"{where}.token_mm: must be positive, got {data['token_mm']!r}")
    token = (0.0, 0.0, float(tw), float(th))
    carrier = _number(data, "carrier_thickness_mm", where, DEFAULT_CARRIER_MM, positive=True)
    margin = 7.5
    workspace = _rect(data.get("workspace_mm", [margin, margin, tw - margin, th - margin]), f"{where}.workspace_mm")
    if "extent_mm" in data:
        extent = _rect(data["extent_mm"], f"{where}.extent_mm")
    else:
        extent = (
            min(token[0], workspace[0] - GRID_MARGIN_MM),
            min(token[1], workspace[1] - GRID_MARGIN_MM),
            max(token[2], workspace[2] + GRID_MARGIN_MM),
            max(token[3], workspace[3] + GRID_MARGIN_MM),
        )
    x0 = math.floor(extent[0] / cell) * cell
    y0 = math.floor(extent[1] / cell) * cell
    nx = math.ceil((extent[2] - x0) / cell - 1e-9)
    ny = math.ceil((extent[3] - y0) / cell - 1e-9)
    if nx * ny > 4_000_000:
        raise SceneError(f"{where}: grid of {nx} x {ny} cells is too large (cell_mm or extent_mm)")
    xc = x0 + (np.arange(nx) + 0.5) * cell
    yc = y0 + (np.arange(ny) + 0.5) * cell

    mats: dict[str, Material] = dict(MATERIALS)
    custom = data.get("materials") or {}
    if not isinstance(custom, dict):
        raise SceneError(f"{where}.materials: expected a mapping of name to properties")
    for mname, props in custom.items():
        if not isinstance(props, dict):
            raise SceneError(f"{where}.materials.{mname}: expected a mapping")
        try:
            mats[str(mname)] = material_from_mapping(str(mname), props)
        except SceneError:
            raise
        except SimConfigError as exc:
            raise SceneError(f"{where}.{exc}") from exc
    order: list[str] = ["bed"]
    base_name = str(data.get("base_material", "acrylic"))

    def mindex(mname: str, where_m: str) -> int:
        if mname not in mats:
            raise SceneError(f"{where_m}: unknown material {mname!r} (known: {', '.join(sorted(mats))})")
        if mname not in order:
            order.append(mname)
        return order.index(mname)

    base_idx = mindex(base_name, f"{where}.base_material")
    on_token = ((xc[None, :] >= token[0]) & (xc[None, :] < token[2])) & ((yc[:, None] >= token[1]) & (yc[:, None] < token[3]))
    height = np.where(on_token, 0.0, -carrier)
    material = np.where(on_token, base_idx, 0).astype(np.int16)
    labels = np.where(on_token, 0, -1).astype(np.int16)
    names: list[str] = []

    if "heightmap" in data:
        _paint_raster(data, base_dir, xc, yc, on_token, height, material, labels, names, mindex, where, token)

    features = data.get("features") or []
    if not isinstance(features, list):
        raise SceneError(f"{where}.features: expected a list")
    for k, spec in enumerate(features):
        fwhere = f"{where}.features[{k}]"
        if not isinstance(spec, dict):
            raise SceneError(f"{fwhere}: expected a mapping")
        bad = sorted(set(spec) - _FEATURE_KEYS)
        if bad:
            raise SceneError(f"{fwhere}: unknown key {bad[0]!r} (known: {', '.join(sorted(_FEATURE_KEYS))})")
        h = _number(spec, "height_mm", fwhere)
        if h < -carrier or h > 10.0:
            raise SceneError(f"{fwhere}.height_mm: must be within -{carrier}..10 mm, got {h}")
        mode = spec.get("mode", "set")
        if mode not in ("set", "add"):
            raise SceneError(f"{fwhere}.mode: expected set or add, got {mode!r}")
        midx = mindex(str(spec.get("material", base_name)), f"{fwhere}.material")
        mask = feature_mask(spec, xc, yc, fwhere) & on_token
        if not mask.any():
            raise SceneError(f"{fwhere}: covers no cell of the token")
        if mode == "set":
            height[mask] = h
        else:
            height[mask] += h
        material[mask] = midx
        names.append(str(spec.get("name", f"{spec['shape']}{k}")))
        labels[mask] = len(names)

    return Scene(
        name=name,
        height_mm=height,
        material=material,
        labels=labels,
        materials=tuple(mats[m] for m in order),
        feature_names=tuple(names),
        cell_mm=cell,
        origin_mm=(float(x0), float(y0)),
        token_mm=token,
        workspace_mm=workspace,
        carrier_thickness_mm=carrier,
        description=str(data.get("description", "")),
        source=source,
    )


def _read_png(path: Path, where: str) -> np.ndarray:
    import cv2

    if not path.is_file():
        raise SceneError(f"{where}: image file not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SceneError(f"{where}: cannot read image {path}")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        if not (np.array_equal(img[:, :, 0], img[:, :, 1]) and np.array_equal(img[:, :, 1], img[:, :, 2])):
            raise SceneError(f"{where}: {path.name} must be a greyscale image")
        img = img[:, :, 0]
    if img.dtype not in (np.uint8, np.uint16):
        raise SceneError(f"{where}: {path.name} must be an 8- or 16-bit image, got {img.dtype}")
    return img


def _paint_raster(data, base_dir, xc, yc, on_token, height, material, labels, names, mindex, where, token) -> None:
    base_dir = base_dir or Path(".")
    img = _read_png(base_dir / str(data["heightmap"]), f"{where}.heightmap")
    hpx, wpx = img.shape
    mm_px = _number(data, "mm_per_px", where, (token[2] - token[0]) / wpx, positive=True)
    default_level = 0.02 if img.dtype == np.uint8 else 0.0001
    mm_level = _number(data, "mm_per_level", where, default_level, positive=True)
    ox, oy = _as_points([data.get("origin_mm", [token[0], token[1]])], f"{where}.origin_mm", 1)[0]
    col = np.floor((xc - ox) / mm_px).astype(int)
    row_from_bottom = np.floor((yc - oy) / mm_px).astype(int)
    inside = ((col >= 0) & (col < wpx))[None, :] & ((row_from_bottom >= 0) & (row_from_bottom < hpx))[:, None]
    inside &= on_token
    ii, jj = np.nonzero(inside)
    r = hpx - 1 - row_from_bottom[ii]
    c = col[jj]
    levels = img[r, c].astype(float)
    height[ii, jj] = levels * mm_level
    raised = levels > 0
    if "materialmap" in data:
        mimg = _read_png(base_dir / str(data["materialmap"]), f"{where}.materialmap")
        if mimg.shape != img.shape:
            raise SceneError(f"{where}.materialmap: size {mimg.shape[::-1]} differs from the height map's {img.shape[::-1]}")
        mnames = data.get("material_names")
        if not isinstance(mnames, list) or not mnames:
            raise SceneError(f"{where}.material_names: a list of material names (index 0, 1, ...) is needed with a materialmap")
        idx = mimg[r, c].astype(int)
        if idx.max(initial=0) >= len(mnames):
            raise SceneError(f"{where}.materialmap: index {idx.max()} but only {len(mnames)} material_names")
        lut = np.array([mindex(str(m), f"{where}.material_names") for m in mnames], dtype=np.int16)
        material[ii, jj] = lut[idx]
        feat = raised | (idx != 0)
    else:
        feat = raised
    names.append("heightmap")
    labels[ii[feat], jj[feat]] = len(names)


def _load_yaml(path: Path) -> Any:
    import yaml

    try:
        with path.open() as fh:
            return yaml.safe_load(fh)
    except FileNotFoundError as exc:
        raise SceneError(f"scene file not found: {path}") from exc
    except yaml.YAMLError as exc:
        raise SceneError(f"{path}: invalid YAML: {exc}") from exc


def builtin_names() -> tuple[str, ...]:
    """The six built-in scenes, after the paper."""
    return BUILTIN


_CACHE: dict[str, Scene] = {}


def load_scene(spec: str | Path) -> Scene:
    """A built-in scene by name, or a scene file (.yaml/.yml, or .png with an optional YAML
    beside it). Scenes are immutable; built-ins are cached."""
    text = str(spec)
    if text in BUILTIN:
        if text not in _CACHE:
            ref = resources.files("sim").joinpath("scene_data", f"{text}.yaml")
            with resources.as_file(ref) as path:
                _CACHE[text] = scene_from_mapping(_load_yaml(Path(path)), Path(path).parent, source=f"builtin:{text}")
        return _CACHE[text]
    path = Path(text)
    if not path.exists():
        raise SceneError(f"no built-in scene or file named {text!r} (built-in: {', '.join(BUILTIN)})")
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return scene_from_mapping(_load_yaml(path), path.parent, source=str(path))
    if suffix == ".png":
        side = next((path.with_suffix(s) for s in (".yaml", ".yml") if path.with_suffix(s).is_file()), None)
        data: dict[str, Any] = {}
        if side is not None:
            loaded = _load_yaml(side)
            if not isinstance(loaded, dict):
                raise SceneError(f"{side}: expected a mapping at the top level")
            data.update(loaded)
        data["heightmap"] = path.name
        data.setdefault("name", path.stem)
        return scene_from_mapping(data, path.parent, source=str(path))
    raise SceneError(f"{path}: a scene file must be .yaml, .yml or .png")


# --------------------------------------------------------------------------------------------
# pictures


def render_scene(scene: Scene, out: str | Path, dpi: int = 110) -> Path:
    """Save the height and material maps side by side (mm axes, height colour bar, workspace
    and token outlines, feature edges) as a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch, Rectangle

    out = Path(out)
    if out.suffix.lower() != ".png":
        raise SceneError(f"--out: expected a .png path, got {out}")
    x0, y0, x1, y1 = scene.extent_mm
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), constrained_layout=True)
    h = scene.height_mm
    on = scene.labels >= 0
    lo = min(float(h[on].min()), 0.0) if on.any() else float(h.min())
    hi = max(float(h[on].max()) if on.any() else float(h.max()), lo + 0.1)
    cmap_h = matplotlib.colormaps["viridis"].with_extremes(bad="#3b3b3b")  # off the token: the bed
    im = axes[0].imshow(np.ma.masked_where(~on, h), origin="lower", extent=(x0, x1, y0, y1), cmap=cmap_h, vmin=lo, vmax=hi, interpolation="nearest")
    fig.colorbar(im, ax=axes[0], label="height above token (mm); dark grey: bed, off the token", shrink=0.85)
    palette = ["#3b3b3b", "#cfe8f3", "#8c5a3c", "#f1d28a", "#7a7f87", "#3f9b4a", "#c06c84", "#6c5b7b", "#f67280", "#355c7d"]
    used = list(range(len(scene.materials)))
    cmap = ListedColormap([palette[k % len(palette)] for k in used])
    axes[1].imshow(scene.material, origin="lower", extent=(x0, x1, y0, y1), cmap=cmap, vmin=-0.5, vmax=len(used) - 0.5, interpolation="nearest")
    edges = scene.feature_map().edges
    overlay = np.zeros((*edges.shape, 4))
    overlay[edges] = (1.0, 0.1, 0.1, 0.9)
    axes[1].imshow(overlay, origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest")
    present = sorted({int(k) for k in np.unique(scene.material)})
    axes[1].legend(handles=[Patch(color=palette[k % len(palette)], label=scene.materials[k].name) for k in present] + [Patch(color="red", label="edges")], loc="upper left", fontsize=8, framealpha=0.85)
    for ax, title in zip(axes, ("height map", "materials and edges"), strict=True):
        wx0, wy0, wx1, wy1 = scene.workspace_mm
        ax.add_patch(Rectangle((wx0, wy0), wx1 - wx0, wy1 - wy0, fill=False, ls="--", lw=1.2, ec="white" if ax is axes[0] else "black"))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"{scene.name}: {title} ({scene.cell_mm:g} mm cells)")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    fig.suptitle("dashed: reachable workspace" + (f" - {scene.description}" if scene.description else ""), fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
