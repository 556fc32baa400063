"""AprilTag corner order with the installed OpenCV: tested, never assumed.

A tag36h11 is rendered with a known rotation (and a perspective warp); the corners the detector
returns must be the tag's own top-left, top-right, bottom-right, bottom-left, where the tag image
from generateImageMarker has its top-left at pixel (0, 0). If an OpenCV upgrade changes the order,
this fails and rig.apriltag.CORNER_ORDER must be changed (constraints.txt points here)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rig.apriltag import (
    CORNER_ORDER,
    TagDetector,
    apply_homography,
    diagonal_intersection,
    tag_pose,
)

DICT = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)


def rendered(tag_id: int, M: np.ndarray, size: int = 600, side: int = 160) -> tuple[np.ndarray, np.ndarray]:
    """The tag warped by the 3x3 `M` (applied to tag-tile pixel coordinates), and the true
    image positions of its four outer corners (pixel-edge geometry) in TL, TR, BR, BL order."""
    quiet = 40
    tile = np.full((side + 2 * quiet,) * 2, 255, np.uint8)
    tile[quiet:quiet + side, quiet:quiet + side] = cv2.aruco.generateImageMarker(DICT, tag_id, side)
    img = cv2.warpPerspective(tile, M, (size, size), flags=cv2.INTER_LINEAR, borderValue=255)
    a, b = quiet - 0.5, quiet + side - 0.5  # the black square's edges, in pixel-centre coordinates
    corners = apply_homography(M, np.array([[a, a], [b, a], [b, b], [a, b]]))
    return img, corners


def rotation(angle_deg: float, centre=(300.0, 300.0), tile=240) -> np.ndarray:
    c = np.cos(np.radians(angle_deg))
    s = np.sin(np.radians(angle_deg))
    t = (tile - 1) / 2
    T1 = np.array([[1, 0, -t], [0, 1, -t], [0, 0, 1.0]])
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    T2 = np.array([[1, 0, centre[0]], [0, 1, centre[1]], [0, 0, 1.0]])
    return T2 @ R @ T1


@pytest.mark.parametrize("angle", [0, 17, 90, 135, 180, 250, 270, 333])
def test_corner_order_follows_the_tag_under_rotation(angle: float) -> None:
    img, truth = rendered(11, rotation(angle))
    dets = TagDetector().detect(img)
    assert [d.tag_id for d in dets] == [11]
    got = dets[0].corners
    err = np.linalg.norm(got - truth, axis=1)
    assert err.max() < 0.6, f"corner order or position wrong at {angle} deg: errors {err}"
    assert np.allclose(dets[0].center, truth.mean(axis=0), atol=0.5)


def test_raw_opencv_order_is_what_corner_order_says() -> None:
    img, truth = rendered(3, rotation(40))
    corners, _ids, _ = cv2.aruco.ArucoDetector(DICT, cv2.aruco.DetectorParameters()).detectMarkers(img)
    raw = corners[0].reshape(4, 2)
    perm = [int(np.argmin(np.linalg.norm(raw - t, axis=1))) for t in truth]
    assert tuple(perm) == CORNER_ORDER, f"OpenCV {cv2.__version__} orders AprilTag corners {perm}"


def test_perspective_centre_is_the_diagonal_intersection() -> None:
    M = rotation(25) @ np.array([[1.0, 0.1, 0], [0.05, 1.0, 0], [4e-4, -3e-4, 1.0]])
    img, truth = rendered(8, M)
    det = TagDetector().detect(img)[0]
    quiet, side = 40, 160
    true_centre = apply_homography(M, np.array([[quiet + side / 2 - 0.5] * 2]))[0]
    assert np.linalg.norm(det.center - true_centre) < 0.5
    assert np.linalg.norm(diagonal_intersection(truth) - true_centre) < 1e-9
    assert np.linalg.norm(truth.mean(axis=0) - true_centre) > 0.5  # the corner mean is biased


def test_solvepnp_ippe_square_recovers_a_known_pose() -> None:
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    size_mm = 30.0
    rvec = np.array([0.1, -0.2, 0.3])
    tvec = np.array([12.0, -8.0, 400.0])
    from rig.apriltag import TagDetection, tag_object_points

    proj, _ = cv2.projectPoints(tag_object_points(size_mm), rvec, tvec, K, np.zeros(5))
    pts = proj.reshape(4, 2)
    det = TagDetection(0, pts, diagonal_intersection(pts))
    r, t, err = tag_pose(det, K, None, size_mm)
    assert np.allclose(t, tvec, atol=1e-3) and np.allclose(r, rvec, atol=1e-4) and err < 1e-6


def test_mirrored_tags_and_empty_images_give_no_detection() -> None:
    img, _ = rendered(11, rotation(0))
    assert TagDetector().detect(img[:, ::-1].copy()) == []
    assert TagDetector().detect(np.full((100, 100), 128, np.uint8)) == []
    assert TagDetector(ids=[12]).detect(img) == []
    with pytest.raises(ValueError, match="refine"):
        TagDetector(refine="magic")
