"""AprilTag (tag36h11) detection with OpenCV, corner order pinned, image -> bed mapping.

Corners are returned in one canonical order, whatever OpenCV's version does: the tag's own
top-left, top-right, bottom-right, bottom-left (as the tag image is printed upright), which in
an image with y down runs clockwise. OpenCV 5.1's ArucoDetector returns that order for
DICT_APRILTAG_36h11 (`CORNER_ORDER` below maps its output onto the canonical order);
tests/rig/test_apriltag_corners.py renders tags with known rotations and checks it, so an
OpenCV upgrade that changes the order fails a test instead of silently rotating poses.

The tag's centre is the intersection of its diagonals (the image of the square's centre under
perspective), not the mean of the corners. The mapping to the bed is a planar homography from
image pixels to scene millimetres (rig.calibration), or solvePnP (SOLVEPNP_IPPE_SQUARE) with
camera intrinsics.
"""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.camera import CameraError, CameraFrozen

# OpenCV output index for each canonical corner (TL, TR, BR, BL). Checked by a test.
CORNER_ORDER: tuple[int, int, int, int] = (0, 1, 2, 3)


class TagError(RuntimeError):
    """The tracker's camera failed, or a tag pose cannot be computed."""


@dataclass(frozen=True, slots=True)
class TagDetection:
    tag_id: int
    corners: np.ndarray  # (4, 2) px, canonical order TL, TR, BR, BL
    center: np.ndarray  # (2,) px, intersection of the diagonals

    @property
    def side_px(self) -> float:
        c = self.corners
        return float(np.mean([np.linalg.norm(c[i] - c[(i + 1) % 4]) for i in range(4)]))


def diagonal_intersection(corners: np.ndarray) -> np.ndarray:
    """Where the lines TL-BR and TR-BL cross."""
    c = np.asarray(corners, dtype=float)
    p, r = c[0], c[2] - c[0]
    q, s = c[1], c[3] - c[1]
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-12:
        return c.mean(axis=0)
    t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
    return p + t * r


class TagDetector:
    """cv2.aruco.ArucoDetector for DICT_APRILTAG_36h11 with sub-pixel corner refinement."""

    def __init__(self, refine: str = "subpix", ids: Iterable[int] | None = None) -> None:
        import cv2

        self.cv2 = cv2
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        params = cv2.aruco.DetectorParameters()
        methods = {
            "none": cv2.aruco.CORNER_REFINE_NONE,
            "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
            "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
            "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
        }
        if refine not in methods:
            raise ValueError(f"refine must be one of {sorted(methods)}, got {refine!r}")
        params.cornerRefinementMethod = methods[refine]
        self._detector = cv2.aruco.ArucoDetector(dictionary, params)
        self.ids = None if ids is None else frozenset(int(i) for i in ids)

    def detect(self, image: np.ndarray) -> list[TagDetection]:
        img = np.asarray(image)
        if img.ndim == 3:
            img = self.cv2.cvtColor(img, self.cv2.COLOR_BGR2GRAY)
        if img.dtype != np.uint8:
            raise ValueError(f"expected an 8-bit image, got {img.dtype}")
        corners, ids, _ = self._detector.detectMarkers(img)
        out = []
        if ids is None:
            return out
        for c, i in zip(corners, ids.ravel(), strict=True):
            tag_id = int(i)
            if self.ids is not None and tag_id not in self.ids:
                continue
            pts = np.asarray(c, dtype=float).reshape(4, 2)[list(CORNER_ORDER)]
            out.append(TagDetection(tag_id, pts, diagonal_intersection(pts)))
        out.sort(key=lambda d: d.tag_id)
        return out


def tag_object_points(size_mm: float) -> np.ndarray:
    """The tag's corners in its own frame (x right, y up, z out of the tag), canonical order,
    as SOLVEPNP_IPPE_SQUARE requires."""
    h = size_mm / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def tag_pose(
    det: TagDetection, K: np.ndarray, dist: np.ndarray | None, size_mm: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """(rvec, tvec in mm, RMS reprojection error in px) of a tag, by solvePnP IPPE_SQUARE."""
    import cv2

    obj = tag_object_points(size_mm)
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float)
    ok, rvec, tvec = cv2.solvePnP(obj, det.corners.astype(np.float64), np.asarray(K, float), d,
                                  flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise TagError(f"solvePnP failed for tag {det.tag_id}")
    proj, _ = cv2.projectPoints(obj, rvec, tvec, np.asarray(K, float), d)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - det.corners) ** 2, axis=1))))
    return rvec.ravel(), tvec.ravel(), err


def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map (N, 2) points through a 3x3 homography."""
    p = np.asarray(pts, dtype=float).reshape(-1, 2)
    q = np.hstack([p, np.ones((p.shape[0], 1))]) @ np.asarray(H, float).T
    return q[:, :2] / q[:, 2:3]


@dataclass(frozen=True, slots=True)
class TagObservation:
    """The carriage tag on the bed from one frame (satisfies hapctl.devices.TagObservation)."""

    t_host_s: float
    t_device_s: float
    frame_index: int
    x_mm: float
    y_mm: float
    tag_id: int
    u_px: float = math.nan
    v_px: float = math.nan


class CameraMoved(CameraError):
    """The camera no longer sees the bed as it did when calibrated: the fixed bed tags moved
    (the camera or the bed was bumped), or the frames have another size. Recalibrate."""


def check_image_size(calibration: Any, width: int, height: int) -> None:
    """Raise CameraMoved when frames of width x height cannot use `calibration` (a
    rig.calibration.Calibration; an image_size of (0, 0) is not checked)."""
    size = tuple(getattr(calibration, "image_size", (0, 0)) or (0, 0))
    if size != (0, 0) and size != (width, height):
        raise CameraMoved(
            f"the camera delivers {width}x{height} frames but the calibration was made at "
            f"{size[0]}x{size[1]}: set the camera to that resolution or recalibrate")


class TagTracker:
    """Tracks one tag on a camera's frames on a thread. Satisfies hapctl.devices.PoseSource.

    `mapping` turns an image point (px) into bed millimetres: a 3x3 homography array, or any
    object with `image_to_bed(points) -> (N, 2)` (rig.calibration.Calibration). With a
    calibration, frames of another size than its `image_size` and fixed bed tags seen more than
    `bump_px` from where they were calibrated (the median over the last 10 frames that show
    them) are a `CameraMoved` fault: a bumped camera stops the run."""

    def __init__(self, camera: Any, mapping: Any, tag_id: int, detector: TagDetector | None = None,
                 max_buffer: int = 100_000, bump_px: float = 3.0) -> None:
        self.camera = camera
        self.tag_id = int(tag_id)
        if isinstance(mapping, np.ndarray):
            H = mapping.astype(float)
            if H.shape != (3, 3):
                raise ValueError(f"homography must be 3x3, got {H.shape}")
            self._map = lambda p: apply_homography(H, p)
        elif hasattr(mapping, "image_to_bed"):
            self._map = mapping.image_to_bed
        else:
            raise TypeError("mapping must be a 3x3 homography or have image_to_bed()")
        self._calibration = None if isinstance(mapping, np.ndarray) else mapping
        self._refs: dict[int, tuple[float, float]] = dict(getattr(mapping, "reference_tags", {}) or {})
        self._refs.pop(self.tag_id, None)
        if not (math.isfinite(bump_px) and bump_px > 0):
            raise ValueError(f"bump_px must be positive, got {bump_px!r}")
        self.bump_px = float(bump_px)
        self._shifts: collections.deque[float] = collections.deque(maxlen=10)
        self.reference_shift_px = math.nan  # the latest median shift of the bed tags
        self._size_checked = False
        self.detector = detector or TagDetector(ids=[self.tag_id, *self._refs])
        self._lock = threading.Lock()
        self._obs: collections.deque[TagObservation] = collections.deque(maxlen=max_buffer)
        self._fault: Exception | None = None
        self._closing = False
        self.n_frames = 0
        self.n_missed = 0  # frames without the tag
        self._thread = threading.Thread(target=self._loop, name="tag-tracker", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._closing:
            try:
                frame = self.camera.read(timeout_s=0.2)
            except Exception as exc:
                if self._closing:
                    return
                if isinstance(exc, CameraFrozen) and getattr(self.camera, "fault", None) is None:
                    continue  # a short wait, not yet stale
                with self._lock:
                    self._fault = exc
                return
            self.n_frames += 1
            if not self._size_checked and self._calibration is not None:
                self._size_checked = True
                try:
                    check_image_size(self._calibration, frame.width, frame.height)
                except CameraMoved as exc:
                    with self._lock:
                        self._fault = exc
                    return
            all_dets = self.detector.detect(frame.image)
            if self._refs and self._bumped(all_dets):
                return
            dets = [d for d in all_dets if d.tag_id == self.tag_id]
            if not dets:
                self.n_missed += 1
                continue
            c = dets[0].center
            xy = self._map(c.reshape(1, 2))[0]
            ob = TagObservation(frame.t_host_s, frame.t_device_s, frame.index, float(xy[0]),
                                float(xy[1]), self.tag_id, float(c[0]), float(c[1]))
            with self._lock:
                self._obs.append(ob)

    def _bumped(self, dets: list[Any]) -> bool:
        shifts = [math.hypot(d.center[0] - self._refs[d.tag_id][0], d.center[1] - self._refs[d.tag_id][1])
                  for d in dets if d.tag_id in self._refs]
        if not shifts:
            return False
        self._shifts.append(float(np.median(shifts)))
        self.reference_shift_px = float(np.median(self._shifts))
        if len(self._shifts) >= 5 and self.reference_shift_px > self.bump_px:
            with self._lock:
                self._fault = CameraMoved(
                    f"the bed tags moved {self.reference_shift_px:.1f} px since calibrating (limit "
                    f"{self.bump_px:g} px): the camera or the bed was bumped; recalibrate")
            return True
        return False

    def drain(self) -> list[TagObservation]:
        with self._lock:
            out = list(self._obs)
            self._obs.clear()
            fault = self._fault
        if not out and fault is not None:
            raise fault
        return out

    def close(self) -> None:
        self._closing = True
        self._thread.join(timeout=2.0)
