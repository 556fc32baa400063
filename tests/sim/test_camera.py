"""The camera: AprilTags that OpenCV finds where they are, motion blur, latency, drops, clock."""

from __future__ import annotations

import numpy as np
import pytest

from sim.camera import CameraConfig
from sim.materials import SimConfigError
from sim.scenes import load_scene
from sim.world import World, WorldConfig

SMALL = CameraConfig(width_px=480, height_px=270, fx_px=345.0, fy_px=345.0, cx_px=239.5, cy_px=134.5, position_mm=(72.5, 72.5, 300.0), carriage_tag_mm=40.0, bed_tag_mm=35.0)


def _detector():
    import cv2

    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), cv2.aruco.DetectorParameters())


def _frames(cfg: WorldConfig, path_x: np.ndarray, y: float, seed: int = 0) -> tuple[list, World]:
    w = World(load_scene("leaf"), cfg, seed=seed)
    w.run(path_x, np.full_like(path_x, y))
    return w.poll_frames(), w


@pytest.fixture(scope="module")
def hd_run():
    """One second of full-size frames: half still, half at 120 mm/s."""
    path = np.concatenate([np.full(500, 40.0), 40.0 + 0.12 * np.arange(1, 501)])
    frames, w = _frames(WorldConfig(camera=True, camera_drop_prob=0.0, start_mm=(40.0, 70.0)), path, 70.0, seed=4)
    yield frames, w
    w.close()


def test_tags_are_found_where_they_are(hd_run) -> None:
    frames, w = hd_run
    det = _detector()
    layout = w.tag_layout
    assert len(frames) == 30 and frames[0].image.shape == (720, 1280) and frames[0].image.dtype == np.uint8
    cam = w._camera_model()
    errs_carriage, errs_bed = [], []
    for f in frames:
        corners, ids, _ = det.detectMarkers(f.image)
        found = {int(i): c.reshape(4, 2) for c, i in zip(corners, ids.ravel(), strict=True)}
        assert set(found) == {layout.carriage_id, *(t.tag_id for t in layout.bed)}
        c = found[layout.carriage_id].mean(axis=0)
        xy = cam.backproject(c[None], layout.carriage_height_mm)[0]
        errs_carriage.append(np.hypot(xy[0] - f.true_x_mm - layout.carriage_offset_mm[0], xy[1] - f.true_y_mm - layout.carriage_offset_mm[1]))
        for t in layout.bed:
            bxy = cam.backproject(found[t.tag_id].mean(axis=0)[None], t.z_mm)[0]
            errs_bed.append(np.hypot(bxy[0] - t.x_mm, bxy[1] - t.y_mm))
    assert max(errs_bed) < 0.5
    assert max(errs_carriage) < 0.6  # mm, blurred frames included


def test_solvepnp_recovers_the_tag_pose(hd_run) -> None:
    import cv2

    frames, w = hd_run
    f = frames[3]  # still
    K, dist, _ = w.camera_intrinsics
    R, t = w.camera_pose
    layout = w.tag_layout
    corners, ids, _ = _detector().detectMarkers(f.image)
    got = {int(i): c.reshape(4, 2) for c, i in zip(corners, ids.ravel(), strict=True)}[layout.carriage_id]
    s = layout.carriage_size_mm / 2
    cx, cy = f.true_x_mm + layout.carriage_offset_mm[0], f.true_y_mm + layout.carriage_offset_mm[1]
    true_world = np.array([[cx - s, cy + s], [cx + s, cy + s], [cx + s, cy - s], [cx - s, cy - s]])
    true_px = w._camera_model().project(np.column_stack([true_world, np.full(4, layout.carriage_height_mm)]))
    # OpenCV's corner order is whatever it is (OpenCV 5 changed it): match by position
    order = [int(np.argmin(np.linalg.norm(true_px - p, axis=1))) for p in got]
    assert sorted(order) == [0, 1, 2, 3]
    assert np.max(np.linalg.norm(true_px[order] - got, axis=1)) < 1.0
    local = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], dtype=np.float64)[order]
    ok, _rvec, tvec = cv2.solvePnP(local, got.astype(np.float64), K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    assert ok
    expected = R @ np.array([cx, cy, layout.carriage_height_mm]) + t
    got_t = tvec.ravel()
    assert np.linalg.norm(got_t[:2] - expected[:2]) < 1.0  # across the view: sub-millimetre
    assert abs(got_t[2] - expected[2]) < 0.015 * expected[2]  # depth from one tag's size: ~1 %


def test_motion_blur_at_speed(hd_run) -> None:
    frames, w = hd_run
    cam = w._camera_model()

    def sharpness(f) -> float:
        u, v = cam.project(np.array([[f.true_x_mm, f.true_y_mm, w.tag_layout.carriage_height_mm]]))[0]
        roi = f.image[int(v) - 40 : int(v) + 40, int(u) - 40 : int(u) + 40].astype(float)
        return float((np.diff(roi, axis=1) ** 2).mean())  # blur keeps total variation, not energy

    still = [sharpness(f) for f in frames if f.t_exposure_true_s < 0.45]
    moving = [sharpness(f) for f in frames if f.t_exposure_true_s > 0.6]
    assert np.mean(moving) < 0.7 * np.mean(still)


def test_latency_drops_and_camera_clock() -> None:
    cfg = WorldConfig(camera=True, camera_params=SMALL, camera_drop_prob=0.2, camera_latency_s=0.05, camera_latency_jitter_s=0.004, start_mm=(50.0, 70.0))
    path = 50.0 + 0.0125 * np.arange(1, 6001)
    frames, w = _frames(cfg, path, 70.0, seed=9)
    w.close()
    idx = np.array([f.index for f in frames])
    n_total = 180  # 6 s at 30 Hz
    assert np.all(np.diff(idx) >= 1) and idx.max() <= n_total - 1
    dropped = 1 - len(frames) / n_total
    assert dropped == pytest.approx(0.2, abs=0.08)
    lat = np.array([f.t_deliver_s - f.t_exposure_true_s for f in frames])
    assert lat.mean() == pytest.approx(0.05, abs=0.002)
    assert lat.std() == pytest.approx(0.004, rel=0.35)
    mid = np.array([f.t_exposure_true_s for f in frames])
    np.testing.assert_allclose(mid, SMALL.exposure_s / 2 + idx / 30.0, atol=1e-12)
    dev = np.array([f.t_device_s for f in frames])
    clock = cfg.camera_clock
    resid = dev - (clock.offset_s + (1 + clock.drift_ppm * 1e-6) * mid)
    assert np.abs(resid).max() < 5 * clock.jitter_s and resid.std() == pytest.approx(clock.jitter_s, rel=0.3)
    # ground truth: the carriage at mid-exposure
    np.testing.assert_allclose([f.true_x_mm for f in frames], 50.0 + 12.5 * mid, atol=0.02)
    # a small frame still shows detectable tags
    _corners, ids, _ = _detector().detectMarkers(frames[5].image)
    assert ids is not None and 0 in ids.ravel()


def test_no_frames_without_the_camera() -> None:
    with World(load_scene("leaf"), WorldConfig(camera=False), seed=0) as w:
        for _ in range(100):
            w.step(72.5, 72.5)
        assert w.poll_frames() == []
        K, dist, size = w.camera_intrinsics  # geometry is there all the same
        assert size == (1280, 720) and K[0, 0] == 920.0 and np.all(dist == 0)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"width_px": 10}, "width_px"),
        ({"fx_px": 0.0}, "fx_px"),
        ({"exposure_s": 0.5}, "exposure_s"),
        ({"bed_tag_ids": (0, 2, 3, 4)}, "tag ids"),
        ({"position_mm": (0.0, 0.0, 100.0)}, "position_mm"),
    ],
)
def test_bad_camera_config(kwargs: dict, needle: str) -> None:
    with pytest.raises(SimConfigError, match=needle):
        CameraConfig(**kwargs)
