"""Camera-to-gantry calibration: grid capture, RANSAC homography fit, residuals, TOML files.

The carriage tag's image centre is mapped to the gantry's reported position (scene frame, mm)
by a planar homography fitted with RANSAC over a grid of points (default 5 x 5 over the
workspace). The tag moves in a plane parallel to the bed, so one homography maps it exactly
(up to lens distortion, which the residual reports). The result is refused when the RMS
residual of the inliers exceeds a threshold (default 0.5 mm), or too few points are inliers.
"""

from __future__ import annotations

import datetime as _dt
import math
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.apriltag import TagDetector, apply_homography


class CalibrationError(RuntimeError):
    """Calibration failed or is not good enough (names why; the fit is in `.calibration`)."""

    def __init__(self, message: str, calibration: Calibration | None = None) -> None:
        super().__init__(message)
        self.calibration = calibration


class CalibrationFileError(ValueError):
    """A calibration file is missing, unreadable or has a bad field (names it)."""


def homography_dlt(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares homography by the normalised direct linear transform (numpy only)."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 2 or src.shape[0] < 4:
        raise ValueError(f"need >= 4 point pairs of shape (N, 2), got {src.shape} and {dst.shape}")

    def norm(p: np.ndarray) -> np.ndarray:
        c = p.mean(axis=0)
        d = np.sqrt(((p - c) ** 2).sum(axis=1)).mean()
        s = math.sqrt(2) / d if d > 0 else 1.0
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    Ts, Td = norm(src), norm(dst)
    a = apply_homography(Ts, src)
    b = apply_homography(Td, dst)
    rows = []
    for (x, y), (u, v) in zip(a, b, strict=True):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    _, _, vt = np.linalg.svd(np.asarray(rows))
    Hn = vt[-1].reshape(3, 3)
    H = np.linalg.inv(Td) @ Hn @ Ts
    return H / H[2, 2]


@dataclass(frozen=True)
class FitResult:
    H: np.ndarray  # image px -> bed mm
    inliers: np.ndarray  # (N,) bool
    residuals_mm: np.ndarray  # (N,) |H(px) - mm| per point
    rms_mm: float  # over inliers
    max_mm: float  # over inliers


def fit_homography(px: np.ndarray, mm: np.ndarray, ransac_mm: float = 1.0) -> FitResult:
    """Homography px -> mm with RANSAC (threshold in mm on the bed), refined on the inliers."""
    import cv2

    px = np.asarray(px, float).reshape(-1, 2)
    mm = np.asarray(mm, float).reshape(-1, 2)
    if px.shape != mm.shape or px.shape[0] < 4:
        raise CalibrationError(f"need at least 4 point pairs, got {px.shape[0]}")
    if not (np.all(np.isfinite(px)) and np.all(np.isfinite(mm))):
        raise CalibrationError("calibration points contain NaN")
    H, mask = cv2.findHomography(px, mm, cv2.RANSAC, ransacReprojThreshold=float(ransac_mm),
                                 maxIters=5000, confidence=0.999)
    if H is None:
        raise CalibrationError("no homography fits the points (degenerate grid?)")
    inl = mask.ravel().astype(bool)
    if inl.sum() >= 4:
        H = homography_dlt(px[inl], mm[inl])
        H2, _ = cv2.findHomography(px[inl], mm[inl], 0)
        if H2 is not None:
            r1 = np.linalg.norm(apply_homography(H, px[inl]) - mm[inl], axis=1)
            r2 = np.linalg.norm(apply_homography(H2, px[inl]) - mm[inl], axis=1)
            if (r2**2).sum() < (r1**2).sum():
                H = H2 / H2[2, 2]
    res = np.linalg.norm(apply_homography(H, px) - mm, axis=1)
    r_in = res[inl] if inl.any() else res
    return FitResult(H, inl, res, float(np.sqrt(np.mean(r_in**2))), float(r_in.max()))


@dataclass
class Calibration:
    """An image -> bed map with its quality, saved with the time it was made."""

    H: np.ndarray
    created: str  # ISO 8601, UTC
    tag_id: int
    points_mm: np.ndarray  # (N, 2) gantry positions
    points_px: np.ndarray  # (N, 2) tag centres
    residuals_mm: np.ndarray  # (N,)
    inliers: np.ndarray  # (N,) bool
    rms_mm: float
    max_mm: float
    threshold_mm: float
    image_size: tuple[int, int] = (0, 0)  # width, height
    method: str = "homography"
    reference_tags: dict[int, tuple[float, float]] = field(default_factory=dict)  # id -> px

    def image_to_bed(self, pts: np.ndarray) -> np.ndarray:
        return apply_homography(self.H, pts)

    def bed_to_image(self, pts: np.ndarray) -> np.ndarray:
        return apply_homography(np.linalg.inv(self.H), pts)

    @property
    def ok(self) -> bool:
        return self.rms_mm <= self.threshold_mm

    def to_mapping(self) -> dict[str, Any]:
        return {
            "created": self.created,
            "method": self.method,
            "tag_id": int(self.tag_id),
            "image_size": [int(v) for v in self.image_size],
            "H": [[float(v) for v in row] for row in self.H],
            "rms_mm": float(self.rms_mm),
            "max_mm": float(self.max_mm),
            "threshold_mm": float(self.threshold_mm),
            "points": [
                {"x_mm": float(m[0]), "y_mm": float(m[1]), "u_px": float(p[0]), "v_px": float(p[1]),
                 "residual_mm": float(r), "inlier": bool(i)}
                for m, p, r, i in zip(self.points_mm, self.points_px, self.residuals_mm, self.inliers,
                                      strict=True)
            ],
            "reference_tags": {str(k): [float(v[0]), float(v[1])] for k, v in self.reference_tags.items()},
        }

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "calibration") -> Calibration:
        def get(key: str) -> Any:
            if key not in data:
                raise CalibrationFileError(f"{where}: missing field {key!r}")
            return data[key]

        try:
            H = np.asarray(get("H"), float)
            if H.shape != (3, 3) or not np.all(np.isfinite(H)):
                raise CalibrationFileError(f"{where}: H must be a 3x3 matrix of numbers")
            pts = list(get("points"))
            pm = np.array([[p["x_mm"], p["y_mm"]] for p in pts], float).reshape(-1, 2)
            pp = np.array([[p["u_px"], p["v_px"]] for p in pts], float).reshape(-1, 2)
            res = np.array([p["residual_mm"] for p in pts], float)
            inl = np.array([bool(p["inlier"]) for p in pts], bool)
            size = tuple(int(v) for v in data.get("image_size", (0, 0)))
            refs = {int(k): (float(v[0]), float(v[1])) for k, v in data.get("reference_tags", {}).items()}
            return cls(
                H=H, created=str(get("created")), tag_id=int(get("tag_id")), points_mm=pm,
                points_px=pp, residuals_mm=res, inliers=inl, rms_mm=float(get("rms_mm")),
                max_mm=float(get("max_mm")), threshold_mm=float(get("threshold_mm")),
                image_size=(size[0], size[1]), method=str(data.get("method", "homography")),
                reference_tags=refs,
            )
        except CalibrationFileError:
            raise
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise CalibrationFileError(f"{where}: bad field: {exc!r}") from None

    def save(self, path: str | Path) -> Path:
        import tomli_w

        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text("# hapctl camera-to-gantry calibration (rig.calibration)\n"
                       + tomli_w.dumps(self.to_mapping()))
        tmp.replace(p)
        return p

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        p = Path(path)
        try:
            with p.open("rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise CalibrationFileError(f"calibration file not found: {p}") from None
        except tomllib.TOMLDecodeError as exc:
            raise CalibrationFileError(f"{p}: invalid TOML: {exc}") from None
        return cls.from_mapping(data, str(p))


def calibration_from_points(
    px: np.ndarray,
    mm: np.ndarray,
    *,
    tag_id: int,
    threshold_mm: float = 0.5,
    ransac_mm: float = 1.0,
    min_inlier_frac: float = 0.8,
    image_size: tuple[int, int] = (0, 0),
    reference_tags: dict[int, tuple[float, float]] | None = None,
) -> Calibration:
    """Fit and judge. Raises CalibrationError (carrying the fit) when it is not good enough."""
    fit = fit_homography(px, mm, ransac_mm)
    cal = Calibration(
        H=fit.H,
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        tag_id=int(tag_id),
        points_mm=np.asarray(mm, float).reshape(-1, 2),
        points_px=np.asarray(px, float).reshape(-1, 2),
        residuals_mm=fit.residuals_mm,
        inliers=fit.inliers,
        rms_mm=fit.rms_mm,
        max_mm=fit.max_mm,
        threshold_mm=float(threshold_mm),
        image_size=image_size,
        reference_tags=dict(reference_tags or {}),
    )
    frac = float(fit.inliers.mean())
    if frac < min_inlier_frac:
        raise CalibrationError(
            f"only {fit.inliers.sum()} of {fit.inliers.size} grid points fit the map "
            f"(need {min_inlier_frac:.0%}); check the tag and the camera mount", cal)
    if fit.rms_mm > threshold_mm:
        raise CalibrationError(
            f"calibration residual {fit.rms_mm:.3f} mm RMS is over the {threshold_mm:.3f} mm "
            f"threshold (worst point {fit.max_mm:.3f} mm)", cal)
    return cal


def grid_points(
    workspace_mm: Sequence[float], nx: int = 5, ny: int = 5, margin_mm: float = 5.0
) -> np.ndarray:
    """(nx * ny, 2) points over the workspace, `margin_mm` inside its edges, in serpentine order."""
    x0, y0, x1, y1 = (float(v) for v in workspace_mm)
    if nx < 2 or ny < 2:
        raise ValueError(f"grid needs at least 2 x 2 points, got {nx} x {ny}")
    if x1 - x0 <= 2 * margin_mm or y1 - y0 <= 2 * margin_mm:
        raise ValueError(f"margin {margin_mm} mm leaves no room in workspace {tuple(workspace_mm)}")
    xs = np.linspace(x0 + margin_mm, x1 - margin_mm, nx)
    ys = np.linspace(y0 + margin_mm, y1 - margin_mm, ny)
    pts: list[tuple[float, float]] = []
    for j, y in enumerate(ys):
        row = xs if j % 2 == 0 else xs[::-1]
        pts.extend((float(x), float(y)) for x in row)
    return np.array(pts)


@dataclass
class GridCapture:
    """What the grid run saw: per point the gantry position and every tag's median centre."""

    gantry_mm: list[tuple[float, float]] = field(default_factory=list)
    tags_px: list[dict[int, tuple[float, float]]] = field(default_factory=list)
    image_size: tuple[int, int] = (0, 0)

    def carriage_tag(self, min_seen_frac: float = 0.8) -> int:
        """The tag that moves with the gantry: seen at most points, with the largest spread."""
        n = len(self.tags_px)
        ids = sorted({i for d in self.tags_px for i in d})
        best, best_spread = None, -1.0
        seen = {}
        for i in ids:
            pts = np.array([d[i] for d in self.tags_px if i in d])
            spread = float(np.linalg.norm(pts.std(axis=0)))
            seen[i] = f"{len(pts)}/{n} points, spread {spread:.0f} px"
            if len(pts) < max(4, min_seen_frac * n):
                continue
            if spread > best_spread:
                best, best_spread = i, spread
        if best is None or best_spread < 1.0:
            detail = "; ".join(f"tag {i}: {v}" for i, v in seen.items()) or "no tags seen"
            raise CalibrationError(
                f"no tag was seen at {min_seen_frac:.0%} of the grid points while moving with the "
                f"gantry ({detail}); is the carriage tag in view over the whole grid?")
        return best


def capture_grid(
    gantry: Any,
    camera: Any,
    points_mm: np.ndarray,
    *,
    detector: TagDetector | None = None,
    feed_mm_min: float = 3000.0,
    settle_s: float = 0.25,
    frames_per_point: int = 5,
    move_timeout_s: float = 60.0,
    progress: Callable[[int, int], None] | None = None,
) -> GridCapture:
    """Visit each point (wait for Idle and `settle_s`), take the median tag centres of
    `frames_per_point` frames captured after settling, and the gantry's reported position."""
    det = detector or TagDetector()
    cap = GridCapture()
    for k, (x, y) in enumerate(np.asarray(points_mm, float)):
        gantry.move_to(float(x), float(y), feed_mm_min)
        gantry.wait(move_timeout_s)
        time.sleep(settle_s)
        t_ready = time.monotonic()
        seen: dict[int, list[np.ndarray]] = {}
        got = 0
        tries = 0
        while got < frames_per_point and tries < 10 * frames_per_point:
            frame = camera.read()
            tries += 1
            if frame.t_host_s < t_ready:
                continue
            got += 1
            cap.image_size = (frame.width, frame.height)
            for d in det.detect(frame.image):
                seen.setdefault(d.tag_id, []).append(d.center)
        px, py = gantry.position_mm()
        cap.gantry_mm.append((px, py))
        cap.tags_px.append({
            i: (float(np.median(np.array(c)[:, 0])), float(np.median(np.array(c)[:, 1])))
            for i, c in seen.items() if len(c) >= max(1, frames_per_point // 2)
        })
        if progress is not None:
            progress(k + 1, len(points_mm))
    return cap


def calibrate_from_capture(
    cap: GridCapture,
    *,
    tag_id: int | None = None,
    threshold_mm: float = 0.5,
    ransac_mm: float = 1.0,
) -> Calibration:
    tid = cap.carriage_tag() if tag_id is None else int(tag_id)
    rows = [(g, d[tid]) for g, d in zip(cap.gantry_mm, cap.tags_px, strict=True) if tid in d]
    if len(rows) < 4:
        raise CalibrationError(f"tag {tid} seen at only {len(rows)} grid points (need >= 4)")
    mm = np.array([r[0] for r in rows], float)
    px = np.array([r[1] for r in rows], float)
    refs: dict[int, tuple[float, float]] = {}
    for i in sorted({i for d in cap.tags_px for i in d} - {tid}):
        pts = np.array([d[i] for d in cap.tags_px if i in d])
        if len(pts) >= 0.8 * len(cap.tags_px) and float(np.linalg.norm(pts.std(axis=0))) < 1.0:
            refs[i] = (float(np.median(pts[:, 0])), float(np.median(pts[:, 1])))
    return calibration_from_points(px, mm, tag_id=tid, threshold_mm=threshold_mm,
                                   ransac_mm=ransac_mm, image_size=cap.image_size,
                                   reference_tags=refs)


def reference_shift_px(cal: Calibration, detections: Sequence[Any]) -> dict[int, float]:
    """How far (px) each fixed bed tag moved since calibrating: the camera or bed was bumped."""
    out = {}
    for d in detections:
        if d.tag_id in cal.reference_tags:
            u, v = cal.reference_tags[d.tag_id]
            out[d.tag_id] = float(math.hypot(d.center[0] - u, d.center[1] - v))
    return out
