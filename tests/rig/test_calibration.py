"""Camera-to-gantry calibration: the fit (two implementations against a known answer), RANSAC,
refusal over the threshold, TOML files, and a grid run on a fake gantry and camera."""

from __future__ import annotations

import numpy as np
import pytest

from rig.apriltag import apply_homography
from rig.calibration import (
    Calibration,
    CalibrationError,
    CalibrationFileError,
    GridCapture,
    calibrate_from_capture,
    calibration_from_points,
    capture_grid,
    fit_homography,
    grid_points,
    homography_dlt,
    reference_shift_px,
)
from tests.rig.fakes import bed_to_image_homography

H_TRUE = np.linalg.inv(bed_to_image_homography())  # image px -> bed mm


def points(rng, n=25):
    mm = grid_points((0, 0, 145, 145), 5, 5, 5.0)[:n]
    px = apply_homography(np.linalg.inv(H_TRUE), mm)
    return px, mm


def test_dlt_and_opencv_recover_a_known_homography(rng) -> None:
    px, mm = points(rng)
    H1 = homography_dlt(px, mm)
    H2 = fit_homography(px, mm).H
    for H in (H1, H2):
        assert np.allclose(H / H[2, 2], H_TRUE / H_TRUE[2, 2], rtol=1e-6, atol=1e-9)
    test = rng.uniform(0, 600, (50, 2))
    assert np.allclose(apply_homography(H1, test), apply_homography(H2, test), atol=1e-6)


def test_ransac_rejects_outliers_and_reports_residuals(rng) -> None:
    px, mm = points(rng)
    px = px + rng.normal(0, 0.1, px.shape)
    px[[3, 17]] += (25.0, -18.0)  # two bad detections
    fit = fit_homography(px, mm, ransac_mm=1.0)
    assert fit.inliers.sum() == 23 and not fit.inliers[3] and not fit.inliers[17]
    assert fit.rms_mm < 0.1 and fit.residuals_mm[3] > 5 and fit.residuals_mm.shape == (25,)
    cal = calibration_from_points(px, mm, tag_id=5, threshold_mm=0.5)
    assert cal.ok and cal.rms_mm == pytest.approx(fit.rms_mm)


def test_refusal_over_the_threshold_carries_the_fit(rng) -> None:
    px, mm = points(rng)
    px = px + rng.normal(0, 0.7 * 2.8, px.shape)  # ~1 mm of noise on the bed
    with pytest.raises(CalibrationError, match=r"over the 0\.500 mm threshold") as ei:
        calibration_from_points(px, mm, tag_id=5, ransac_mm=10.0)
    assert ei.value.calibration is not None and ei.value.calibration.rms_mm > 0.5
    px2 = px.copy()
    px2[:10] += 40
    with pytest.raises(CalibrationError, match="grid points fit the map"):
        calibration_from_points(px2, mm, tag_id=5, ransac_mm=1.0)
    with pytest.raises(CalibrationError, match="at least 4"):
        fit_homography(px[:3], mm[:3])


def test_toml_round_trip_and_bad_files(rng, tmp_path) -> None:
    px, mm = points(rng)
    cal = calibration_from_points(px, mm, tag_id=5, image_size=(640, 480),
                                  reference_tags={1: (10.0, 20.0)})
    path = cal.save(tmp_path / "sub" / "cal.toml")
    again = Calibration.load(path)
    assert np.allclose(again.H, cal.H) and again.created == cal.created and "T" in again.created
    assert again.tag_id == 5 and again.image_size == (640, 480) and again.reference_tags == {1: (10.0, 20.0)}
    assert np.allclose(again.residuals_mm, cal.residuals_mm) and again.inliers.all()
    assert np.allclose(again.image_to_bed(px), mm, atol=1e-6)
    assert np.allclose(again.bed_to_image(mm), px, atol=1e-4)
    with pytest.raises(CalibrationFileError, match="not found"):
        Calibration.load(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("H = [1, 2")
    with pytest.raises(CalibrationFileError, match="invalid TOML"):
        Calibration.load(tmp_path / "bad.toml")
    (tmp_path / "short.toml").write_text('created = "x"\nH = [[1, 0], [0, 1]]\n')
    with pytest.raises(CalibrationFileError, match="3x3"):
        Calibration.load(tmp_path / "short.toml")


def test_grid_points_serpentine_inside_the_margins() -> None:
    g = grid_points((0, 0, 145, 145), 5, 5, 5.0)
    assert g.shape == (25, 2) and g.min() == 5.0 and g.max() == 140.0
    assert list(g[:5, 0]) == sorted(g[:5, 0]) and list(g[5:10, 0]) == sorted(g[5:10, 0], reverse=True)
    with pytest.raises(ValueError, match="2 x 2"):
        grid_points((0, 0, 145, 145), 1, 5)
    with pytest.raises(ValueError, match="no room"):
        grid_points((0, 0, 8, 145), 3, 3, 5.0)


def test_carriage_tag_is_the_one_that_moves() -> None:
    cap = GridCapture()
    for k in range(9):
        cap.gantry_mm.append((10.0 * k, 5.0 * k))
        cap.tags_px.append({1: (600.0, 50.0), 5: (100.0 + 28 * k, 400.0 - 14 * k), 2: (600.0, 300.0)})
    assert cap.carriage_tag() == 5
    cal_cap = GridCapture([(0.0, 0.0)] * 5, [{1: (1.0, 1.0)}] * 5)
    with pytest.raises(CalibrationError, match="no tag was seen"):
        cal_cap.carriage_tag()


def test_grid_calibration_on_the_emulated_gantry_and_a_fake_camera() -> None:
    from rig.apriltag import TagDetector
    from rig.camera import Camera
    from rig.grbl import Grbl, GrblConfig
    from sim.grbl import PROJECT_SETTINGS
    from tests.rig.emulated import EmulatedGrbl
    from tests.rig.fakes import FakeCameraServer

    emu = EmulatedGrbl(start_mm=(72.5, 72.5), settings={**PROJECT_SETTINGS, 25: 6000.0, 24: 600.0})
    srv = FakeCameraServer(lambda: emu.do(lambda e: e.position_mm), offset_mm=(8.0, -6.0))
    g = Grbl(emu, GrblConfig(), port_name="emulator")
    g.connect()
    g.home()  # the port open reset GRBL's position
    cam = Camera(srv.url)
    try:
        pts = grid_points(g.limits.workspace_mm, 3, 3, 10.0)
        cap = capture_grid(g, cam, pts, feed_mm_min=7200, settle_s=0.05, frames_per_point=3)
        cal = calibrate_from_capture(cap, threshold_mm=0.5)
        assert cal.tag_id == 5 and cal.ok and cal.rms_mm < 0.2
        assert set(cal.reference_tags) == {1, 2}
        # the map sends the tag's image centre to the gantry position (tag offset absorbed)
        det = next(d for d in TagDetector().detect(cam.read().image) if d.tag_id == 5)
        assert np.allclose(cal.image_to_bed(det.center[None])[0], g.position_mm(), atol=0.3)
        shifts = reference_shift_px(cal, TagDetector().detect(cam.read().image))
        assert set(shifts) == {1, 2} and max(shifts.values()) < 0.5
    finally:
        cam.close()
        g.close()
        srv.close()
        emu.stop()
