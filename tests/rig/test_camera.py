"""Camera capture: the virtual-rig frame stream over TCP, a video file, freezes and drops."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from hapctl import devices
from rig.apriltag import TagDetector, TagTracker
from rig.camera import Camera, CameraConfig, CameraEnded, CameraError, CameraFrozen
from tests.rig.fakes import FakeCameraServer, bed_to_image_homography


def test_tcp_stream_frames_stamps_and_source_drops() -> None:
    srv = FakeCameraServer(lambda: (72.5, 72.5), drop_every=7)
    cam = Camera(srv.url)
    try:
        frames = [cam.read(timeout_s=1.0) for _ in range(20)]
        idx = [f.index for f in frames]
        assert idx == sorted(idx) and len(set(idx)) == len(idx)
        assert all(f.image.shape == (480, 640) and f.image.dtype == np.uint8 for f in frames)
        assert all(np.isfinite(f.t_device_s) for f in frames)
        assert all(b.t_host_s > a.t_host_s for a, b in itertools.pairwise(frames))
        s = cam.stats()
        assert s["dropped_source"] >= 2  # every 7th frame is not sent: the index skips
        assert s["fps"] == pytest.approx(30 * 6 / 7, rel=0.25)
        assert (s["width"], s["height"]) == (640, 480)
        ids = [d.tag_id for d in TagDetector().detect(frames[-1].image)]
        assert ids == [1, 2, 5]
    finally:
        cam.close()
        srv.close()


def test_one_frame_buffer_counts_what_a_slow_reader_missed() -> None:
    srv = FakeCameraServer(lambda: (72.5, 72.5))
    cam = Camera(srv.url)
    try:
        a = cam.read(timeout_s=1.0)
        time.sleep(0.35)
        b = cam.read(timeout_s=1.0)
        assert b.index - a.index >= 5  # the newest frame, not the next in a queue
        assert cam.stats()["dropped_host"] >= b.index - a.index - 1 - cam.stats()["dropped_source"]
        assert cam.stats()["dropped_host"] >= 4
    finally:
        cam.close()
        srv.close()


@pytest.mark.parametrize("mode,match", [("stop", "no new frame"), ("repeat", "identical frames")])
def test_a_frozen_camera_is_reported(mode: str, match: str) -> None:
    srv = FakeCameraServer(lambda: (72.5, 72.5))
    cam = Camera(srv.url, CameraConfig(stale_s=0.4, identical_limit=6))
    try:
        before = [cam.read(timeout_s=1.0) for _ in range(3)]
        srv.freeze = mode
        got = []
        with pytest.raises(CameraFrozen, match=match):
            for _ in range(100):
                got.append(cam.read())
        assert before[-1].index < (got[-1].index if got else 10**9)
    finally:
        cam.close()
        srv.close()


def test_tracker_keeps_its_observations_when_the_camera_freezes() -> None:
    from tests.rig.fakes import bed_to_image_homography

    pos = [10.0, 20.0]
    srv = FakeCameraServer(lambda: (pos[0], pos[1]))
    H = np.linalg.inv(bed_to_image_homography())
    cam = Camera(srv.url, CameraConfig(stale_s=0.4))
    tracker = TagTracker(cam, H, tag_id=5)
    try:
        time.sleep(0.4)
        devices.check_poses(tracker)  # drains what it has: the PoseSource contract
        time.sleep(0.3)
        srv.freeze = "stop"
        obs = []
        with pytest.raises(CameraFrozen):
            for _ in range(100):
                obs += tracker.drain()
                time.sleep(0.05)
        assert len(obs) >= 5
        devices.check_tag_observations(obs)
        xy = np.array([[o.x_mm, o.y_mm] for o in obs])
        assert np.allclose(xy, [10.0, 20.0], atol=0.3)
    finally:
        tracker.close()
        cam.close()
        srv.close()


def test_video_file_source(tmp_path) -> None:
    import cv2

    from tests.rig.fakes import bed_to_image_homography, render_tags

    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (640, 480), False)
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    H = bed_to_image_homography()
    for k in range(6):
        vw.write(render_tags([(5, 20.0 + 10 * k, 50.0)], H))
    vw.release()
    cam = Camera(str(path))
    try:
        frames = []
        with pytest.raises(CameraEnded, match="end of video after 6 frames"):
            for _ in range(20):
                frames.append(cam.read(timeout_s=1.0))
        assert [f.index for f in frames][-1] == 5 and len(frames) >= 3
        det = TagDetector().detect(frames[-1].image)
        assert [d.tag_id for d in det] == [5]
    finally:
        cam.close()


def test_bad_sources_are_named() -> None:
    with pytest.raises(CameraError, match="no such device or file"):
        Camera("/nonexistent/clip.mp4")
    with pytest.raises(CameraError, match="cannot connect"):
        Camera("tcp://127.0.0.1:1")
    with pytest.raises(CameraError, match="tcp://HOST:PORT"):
        Camera("tcp://nowhere")


class _Cal:
    """What TagTracker uses of a rig.calibration.Calibration."""

    def __init__(self, H_img_to_bed: np.ndarray, refs: dict, size: tuple[int, int]) -> None:
        self.H = H_img_to_bed
        self.reference_tags = refs
        self.image_size = size

    def image_to_bed(self, p: np.ndarray) -> np.ndarray:
        from rig.apriltag import apply_homography

        return apply_homography(self.H, p)


def _bed_tag_refs(srv: FakeCameraServer) -> dict:
    from rig.apriltag import apply_homography

    return {tid: tuple(apply_homography(srv.H, np.array([[x, y]]))[0]) for tid, x, y in srv.bed_tags}


def test_a_bumped_camera_stops_the_tracker() -> None:
    from rig.apriltag import CameraMoved

    srv = FakeCameraServer(lambda: (40.0, 60.0))
    cal = _Cal(np.linalg.inv(bed_to_image_homography()), _bed_tag_refs(srv), (640, 480))
    cam = Camera(srv.url)
    tracker = TagTracker(cam, cal, tag_id=5)
    try:
        time.sleep(0.6)
        assert tracker.drain() and tracker.reference_shift_px < 1.0  # in place: no fault
        srv.bed_tags = [(tid, x + 2.0, y - 1.0) for tid, x, y in srv.bed_tags]  # ~6 px at 2.8 px/mm
        with pytest.raises(CameraMoved, match="bumped"):
            for _ in range(100):
                tracker.drain()
                time.sleep(0.05)
        assert tracker.reference_shift_px > 3.0
    finally:
        tracker.close()
        cam.close()
        srv.close()


def test_frames_of_another_size_than_the_calibration_are_refused() -> None:
    from rig.apriltag import CameraMoved, check_image_size

    srv = FakeCameraServer(lambda: (40.0, 60.0))
    cal = _Cal(np.linalg.inv(bed_to_image_homography()), {}, (1280, 720))
    cam = Camera(srv.url)
    tracker = TagTracker(cam, cal, tag_id=5)
    try:
        with pytest.raises(CameraMoved, match="640x480 frames but the calibration was made at 1280x720"):
            for _ in range(100):
                tracker.drain()
                time.sleep(0.05)
        check_image_size(_Cal(cal.H, {}, (0, 0)), 640, 480)  # no size recorded: not checked
    finally:
        tracker.close()
        cam.close()
        srv.close()
