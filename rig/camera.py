"""Camera capture on a grab thread with a one-frame buffer, host stamps and drop counts.

Sources: a device index (`0`), a device path (`/dev/video0`), a video file (paced at its frame
rate, like a live camera), or the virtual rig's frame stream `tcp://127.0.0.1:PORT` (32-byte
header `<4sIdIHHQ`: b"HFRM", frame index, t_device_s, payload length, width, height, 0; then
width*height bytes of 8-bit grey). Webcams buffer frames: the grab thread always holds only the
newest frame, so a slow consumer sees fresh frames and the frames it skipped are counted.

A camera that stops delivering (no new frame for `stale_s`) or delivers the same image over and
over (`identical_limit` frames in a row: a frozen driver) raises CameraFrozen from `read()`.
"""

from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

FRAME_HEADER = struct.Struct("<4sIdIHHQ")
FRAME_MAGIC = b"HFRM"


class CameraError(RuntimeError):
    """The camera cannot be opened or failed (names the source)."""


class CameraFrozen(CameraError):
    """No new frame for too long, or the same image over and over."""


class CameraDisconnected(CameraError, ConnectionError):
    """The stream or device went away."""


class CameraEnded(CameraError, EOFError):
    """A video file has no more frames."""


@dataclass(frozen=True, slots=True)
class CameraFrame:
    index: int  # the source's frame number (skips where the source dropped frames)
    t_host_s: float  # host time the frame was received
    t_device_s: float  # capture time on the camera clock; nan if the backend gives none
    image: np.ndarray  # (H, W) uint8 grey

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


@dataclass(frozen=True)
class CameraConfig:
    stale_s: float = 1.0
    """No new frame for this long is CameraFrozen, s."""
    identical_limit: int = 30
    """This many pixel-identical frames in a row is CameraFrozen (0 disables)."""
    connect_timeout_s: float = 5.0
    width: int | None = None
    """Requested width for devices (None: the driver's default)."""
    height: int | None = None
    fps: float | None = None
    pace_files: bool = True
    """Deliver video-file frames at the file's frame rate (as a live camera would)."""

    def __post_init__(self) -> None:
        for name in ("stale_s", "connect_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CameraConfig.{name} must be positive, got {v!r}")
        if self.identical_limit < 0:
            raise ValueError("CameraConfig.identical_limit must be >= 0")


class _TcpSource:
    def __init__(self, url: str, timeout_s: float) -> None:
        rest = url[len("tcp://"):]
        host, sep, port_text = rest.rpartition(":")
        if not sep or not port_text.isdigit():
            raise CameraError(f"camera source {url!r}: expected tcp://HOST:PORT")
        self.url = url
        try:
            self.sock = socket.create_connection((host or "127.0.0.1", int(port_text)), timeout=timeout_s)
        except OSError as exc:
            raise CameraError(f"cannot connect to camera stream {url}: {exc}") from exc
        self.sock.settimeout(0.5)
        self._closed = False

    def _recv_exact(self, n: int) -> bytes | None:
        chunks = []
        got = 0
        while got < n:
            if self._closed:
                return None
            try:
                b = self.sock.recv(n - got)
            except TimeoutError:
                if got == 0:
                    return b""  # nothing yet: let the caller check for closing / staleness
                continue
            except OSError as exc:
                raise CameraDisconnected(f"{self.url}: {exc}") from exc
            if not b:
                raise CameraDisconnected(f"{self.url}: the stream closed")
            chunks.append(b)
            got += len(b)
        return b"".join(chunks)

    def read(self) -> tuple[int, float, np.ndarray] | None:
        head = self._recv_exact(FRAME_HEADER.size)
        if head is None or head == b"":
            return None
        magic, index, t_dev, n, w, h, _ = FRAME_HEADER.unpack(head)
        if magic != FRAME_MAGIC:
            raise CameraError(f"{self.url}: bad frame magic {magic!r} (not a frame stream?)")
        if n != w * h or n == 0:
            raise CameraError(f"{self.url}: payload {n} bytes does not match {w}x{h}")
        payload = None
        while payload is None or payload == b"":
            payload = self._recv_exact(n)
            if payload is None:
                return None
        img = np.frombuffer(payload, dtype=np.uint8).reshape(h, w)
        return int(index), float(t_dev), img

    def close(self) -> None:
        self._closed = True
        try:
            self.sock.close()
        except OSError:
            pass


class _CvSource:
    def __init__(self, source: int | str, config: CameraConfig) -> None:
        import cv2

        self.cv2 = cv2
        self.is_file = isinstance(source, str) and os.path.isfile(source)
        if isinstance(source, int):
            cap = cv2.VideoCapture(source)
        elif source.startswith("/dev/video"):
            cap = cv2.VideoCapture(source, cv2.CAP_V4L2)
        else:
            cap = cv2.VideoCapture(source)
        if not cap.isOpened():
            raise CameraError(f"cannot open camera source {source!r}")
        if not self.is_file:
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            if config.width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, config.width)
            if config.height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, config.height)
            if config.fps:
                cap.set(cv2.CAP_PROP_FPS, config.fps)
        self.cap = cap
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = fps if fps and math.isfinite(fps) and fps > 0 else 30.0
        self.pace = self.is_file and config.pace_files
        self.source = source
        self._index = 0
        self._t_next = time.monotonic()

    def read(self) -> tuple[int, float, np.ndarray] | None:
        cv2 = self.cv2
        if self.pace:
            now = time.monotonic()
            if now < self._t_next:
                time.sleep(self._t_next - now)
            self._t_next = max(self._t_next + 1.0 / self.fps, time.monotonic() - 1.0)
        ok, img = self.cap.read()
        if not ok or img is None:
            if self.is_file:
                raise CameraEnded(f"{self.source}: end of video after {self._index} frames")
            raise CameraDisconnected(f"camera {self.source!r} stopped delivering frames")
        ms = self.cap.get(cv2.CAP_PROP_POS_MSEC)
        t_dev = ms / 1000.0 if ms and math.isfinite(ms) and ms > 0 else math.nan
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        idx = self._index
        self._index += 1
        return idx, t_dev, img

    def close(self) -> None:
        self.cap.release()


def open_source(source: int | str, config: CameraConfig) -> Any:
    if isinstance(source, str) and source.isdigit():
        source = int(source)
    if isinstance(source, str) and source.startswith("tcp://"):
        return _TcpSource(source, config.connect_timeout_s)
    if isinstance(source, str) and not (source.startswith("/dev/") or os.path.exists(source) or "://" in source):
        raise CameraError(f"camera source {source!r}: no such device or file")
    return _CvSource(source, config)


class Camera:
    """Frames from `source` on a grab thread; `read()` returns the newest unseen frame."""

    def __init__(
        self,
        source: int | str,
        config: CameraConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or CameraConfig()
        self.source_name = str(source)
        self._clock = clock
        self._src = open_source(source, self.config)
        self._cond = threading.Condition()
        self._latest: CameraFrame | None = None
        self._seq = 0  # frames received
        self._seq_read = 0
        self._fault: CameraError | None = None
        self._closing = False
        self.n_frames = 0
        self.dropped_source = 0  # index skips in the source's numbering
        self.dropped_host = 0  # frames overwritten before anyone read them
        self._identical = 0
        self._last_index: int | None = None
        self._t_first = math.nan
        self._t_last = math.nan
        self._t_open = clock()
        self._thread = threading.Thread(target=self._loop, name="camera-grab", daemon=True)
        self._thread.start()

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _loop(self) -> None:
        prev: np.ndarray | None = None
        while not self._closing:
            try:
                got = self._src.read()
            except CameraError as exc:
                self._set_fault(exc)
                return
            except Exception as exc:  # a backend failure: report it, never hang
                self._set_fault(CameraError(f"{self.source_name}: {exc!r}"))
                return
            if got is None:
                continue
            index, t_dev, img = got
            t = self._clock()
            limit = self.config.identical_limit
            if limit and prev is not None and prev.shape == img.shape and np.array_equal(prev, img):
                self._identical += 1
                if self._identical >= limit:
                    self._set_fault(CameraFrozen(
                        f"{self.source_name}: {self._identical + 1} identical frames in a row "
                        "(frozen camera driver?)"))
                    return
            else:
                self._identical = 0
            prev = img
            frame = CameraFrame(index, t, t_dev, np.ascontiguousarray(img))
            with self._cond:
                if self._last_index is not None and index > self._last_index + 1:
                    self.dropped_source += index - self._last_index - 1
                self._last_index = index
                if self._seq > self._seq_read and self._latest is not None:
                    self.dropped_host += 1
                self._latest = frame
                self._seq += 1
                self.n_frames += 1
                if math.isnan(self._t_first):
                    self._t_first = t
                self._t_last = t
                self._cond.notify_all()

    def _set_fault(self, err: CameraError) -> None:
        with self._cond:
            if self._fault is None:
                self._fault = err
            self._cond.notify_all()

    def read(self, timeout_s: float | None = None) -> CameraFrame:
        """The newest frame not returned before; waits for one. Raises CameraFrozen when none
        arrives within `stale_s` (or `timeout_s` if shorter), or the source's fault."""
        limit = self.config.stale_s if timeout_s is None else min(timeout_s, self.config.stale_s)
        with self._cond:
            deadline = self._clock() + limit
            while self._seq == self._seq_read:
                if self._fault is not None:
                    raise self._fault
                left = deadline - self._clock()
                if left <= 0:
                    since = self._clock() - (self._t_last if not math.isnan(self._t_last) else self._t_open)
                    err = CameraFrozen(f"{self.source_name}: no new frame for {since:.2f} s")
                    if since >= self.config.stale_s:
                        self._fault = self._fault or err
                    raise err
                self._cond.wait(left)
            self._seq_read = self._seq
            assert self._latest is not None
            return self._latest

    def latest(self) -> CameraFrame | None:
        with self._cond:
            return self._latest

    @property
    def fault(self) -> CameraError | None:
        return self._fault

    def stats(self) -> dict[str, float]:
        with self._cond:
            span = self._t_last - self._t_first
            fps = (self.n_frames - 1) / span if self.n_frames > 1 and span > 0 else math.nan
            lat = self._latest
            return {
                "frames": float(self.n_frames),
                "fps": fps,
                "dropped_source": float(self.dropped_source),
                "dropped_host": float(self.dropped_host),
                "width": float(lat.width) if lat is not None else math.nan,
                "height": float(lat.height) if lat is not None else math.nan,
            }

    def close(self) -> None:
        self._closing = True
        self._thread.join(timeout=2.0)  # the source reads time out within 0.5 s
        try:
            self._src.close()
        except Exception:
            pass
