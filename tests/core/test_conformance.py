"""One conformance suite: the shared checkers of `hapctl.devices` over every device
implementation. Each checker exercises its device (follow, busy, stop; frames that keep coming)
and checks the records it produced.

Gantries: `sim.devices.SimRig` (lockstep), the GRBL driver on the emulator in memory, the GRBL
driver and the driver in its own process through `hapctl sim serve`. Tactile: the simulator's,
the BioTac reader on the simulated bridge (serve) and on recorded bridge frames. Poses: the
simulator's, and rig's tag tracker on frames the simulated camera rendered."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from hapctl import devices
from rig.biotac import BiotacReader
from rig.grbl import Grbl, GrblConfig
from sim.devices import SimRig
from sim.grbl import PROJECT_SETTINGS
from sim.scenes import load_scene
from sim.world import World, WorldConfig
from tests.rig.emulated import EmulatedGrbl
from wire.bridge import encode_frame


def sim_rig(**world_kw) -> SimRig:
    world = World(load_scene("acrylic_shapes"), WorldConfig(settle_s=0.05, **world_kw), seed=0)
    return SimRig(world, seed=0)


def ready(g) -> None:
    """Make the position known (the port open reset it: home, or confirm it without homing) and
    stand inside the workspace."""
    if g.settings.homing:
        g.home()
    else:
        g.confirm_position()
    x0, y0, x1, y1 = g.limits.workspace_mm
    g.move_to((x0 + x1) / 2 - 20.0, (y0 + y1) / 2 - 10.0, 6000)
    g.wait(10)


# ----------------------------------------------------------------------------------- gantries


def test_sim_gantry() -> None:
    rig = sim_rig()
    try:
        devices.check_gantry(rig.gantry, wait=rig.advance)
    finally:
        rig.close()


def test_grbl_driver_on_the_emulator_in_memory() -> None:
    emu = EmulatedGrbl(settings={**PROJECT_SETTINGS, 22: 0})  # no homing: a real-time $H takes 6 s
    g = Grbl(emu, GrblConfig(reset_on_connect="soft"), port_name="emulator")
    try:
        g.connect()
        ready(g)
        devices.check_gantry(g)
    finally:
        g.close()
        emu.stop()


@pytest.mark.pty
def test_grbl_driver_through_sim_serve(serve) -> None:
    g = Grbl.open(serve["gantry"])
    try:
        ready(g)
        devices.check_gantry(g)
    finally:
        g.close()


@pytest.mark.pty
def test_grbl_driver_process_through_sim_serve(serve) -> None:
    from rig.grbl.process import GrblProcess

    g = GrblProcess.open(serve["gantry"], GrblConfig())
    try:
        ready(g)
        devices.check_gantry(g)
    finally:
        g.close()


# ----------------------------------------------------------------------------------- tactile


def test_sim_tactile_and_poses() -> None:
    rig = sim_rig()
    try:
        devices.check_tactile(rig.tactile, wait=rig.advance)
        assert rig.poses is not None
        devices.check_poses(rig.poses, wait=rig.advance)
    finally:
        rig.close()


@pytest.mark.pty
def test_biotac_reader_on_the_simulated_bridge(serve) -> None:
    reader = BiotacReader.open(serve["biotac"])
    try:
        devices.check_tactile(reader)
    finally:
        reader.close()


class RecordedBridge:
    """A transport replaying a recorded bridge byte stream at its 100 frames/s."""

    def __init__(self, data: bytes, frame_bytes: int = 56) -> None:
        self.data, self.n, self.pos = data, frame_bytes, 0
        self.closed = threading.Event()

    def read(self, size: int) -> bytes:
        if self.closed.is_set() or self.pos >= len(self.data):
            self.closed.wait(0.05)
            return b""
        time.sleep(0.01)
        out = self.data[self.pos:self.pos + min(size, self.n)]
        self.pos += len(out)
        return out

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        self.closed.set()


def test_biotac_reader_on_recorded_frames() -> None:
    rig = sim_rig()
    try:
        rig.advance(1.5)
        frames = rig.tactile.drain()
    finally:
        rig.close()
    assert len(frames) >= 100
    data = b"".join(encode_frame(f.seq, round(f.t_device_s * 1e6), np.asarray(f.counts)) for f in frames)
    reader = BiotacReader(RecordedBridge(data), port_name="recorded")
    try:
        devices.check_tactile(reader)
    finally:
        reader.close()


# ----------------------------------------------------------------------------------- poses


class RenderedCamera:
    """The simulated camera's rendered frames, as `rig.camera.Camera.read` returns them."""

    def __init__(self, frames: list) -> None:
        self.frames = list(frames)
        self.fault = None

    def read(self, timeout_s: float | None = None):
        from rig.camera import CameraEnded, CameraFrame

        if not self.frames:
            time.sleep(timeout_s or 0.1)
            raise CameraEnded("no more frames")
        f = self.frames.pop(0)
        time.sleep(0.01)
        return CameraFrame(f.frame_index, time.monotonic(), f.t_device_s, f.image)


def test_tag_tracker_on_simulated_frames() -> None:
    import cv2

    from rig.apriltag import TagTracker

    rig = sim_rig(camera=True)
    try:
        w = rig.world
        K, _, _ = w.camera_intrinsics
        R, t = w.camera_pose
        ox, oy = w.tag_layout.carriage_offset_mm
        z = w.tag_layout.carriage_height_mm
        bed = np.array([(x, y) for x in (20.0, 70.0, 125.0) for y in (20.0, 70.0, 125.0)])
        cam_pts = np.column_stack([bed[:, 0] + ox, bed[:, 1] + oy, np.full(len(bed), z)]) @ R.T + t
        uv = cam_pts @ K.T
        H, _ = cv2.findHomography(uv[:, :2] / uv[:, 2:3], bed)  # image -> carriage position
        x0, y0 = rig.gantry.position_mm()
        rig.gantry.follow(np.array([0.0, 1.0]), np.array([x0, x0 + 20.0]), np.array([y0, y0]))
        rig.advance(1.0)
        assert rig.frames is not None
        frames = rig.frames.drain()
    finally:
        rig.close()
    assert len(frames) >= 20
    tracker = TagTracker(RenderedCamera(frames), H, tag_id=w.tag_layout.carriage_id)
    try:
        devices.check_poses(tracker)
    finally:
        tracker.close()


class _StopIgnored:
    """A gantry whose stop() does nothing: the checker must catch it."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def __getattr__(self, name):
        return getattr(self.inner, name)

    @property
    def limits(self):
        return self.inner.limits

    def follow(self, t, x, y):
        self.inner.follow(t, x, y)

    def move_to(self, x, y, feed):
        self.inner.move_to(x, y, feed)

    def busy(self):
        return self.inner.busy()

    def stop(self):
        pass

    def position_mm(self):
        return self.inner.position_mm()

    def drain_commands(self):
        return self.inner.drain_commands()

    def drain_status(self):
        return self.inner.drain_status()

    def close(self):
        pass


def test_the_gantry_checker_catches_a_stop_that_does_not_stop() -> None:
    rig = sim_rig()
    try:
        with pytest.raises(AssertionError, match="still reached its end"):
            devices.check_gantry(_StopIgnored(rig.gantry), wait=rig.advance)
    finally:
        rig.close()
