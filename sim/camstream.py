"""The virtual camera: a numbered frame stream over a local TCP socket.

Source string `tcp://127.0.0.1:PORT`. The server accepts one client at a time and sends, per
frame, a 32-byte header

    struct.pack("<4sIdIHHQ", b"HFRM", frame_index, t_device_s, payload_len, width, height, 0)

(magic, frame index uint32, mid-exposure time on the camera clock float64 s, payload length
uint32, width and height uint16, reserved uint64 = 0) followed by `payload_len` bytes of 8-bit
greyscale pixels, row-major (payload_len == width * height). Frames are sent when they are
delivered (exposure plus the configured latency); dropped frames are not sent (the index
skips). Frames produced while no client is connected are discarded, as a camera does.

Sending never blocks the simulation: a client that does not keep up loses whole frames (at most
`max_queued_frames` wait; older waiting frames are dropped and counted), never parts of one.
"""

from __future__ import annotations

import errno
import socket
import struct
from collections import deque

import numpy as np

MAGIC = b"HFRM"
HEADER = struct.Struct("<4sIdIHHQ")
HEADER_BYTES = HEADER.size  # 32


class CameraStreamError(ValueError):
    """A frame that does not fit the stream (wrong dtype or shape, size beyond uint16)."""


def encode_frame(frame_index: int, t_device_s: float, image: np.ndarray) -> bytes:
    """Header and payload of one frame."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 2:
        raise CameraStreamError(f"image: expected a 2-D uint8 array, got {img.dtype} {img.shape}")
    h, w = img.shape
    if not (0 < w < 65536 and 0 < h < 65536):
        raise CameraStreamError(f"image: {w} x {h} does not fit the uint16 header fields")
    payload = np.ascontiguousarray(img).tobytes()
    return HEADER.pack(MAGIC, int(frame_index) % (1 << 32), float(t_device_s), len(payload), w, h, 0) + payload


class CameraStreamServer:
    """Non-blocking one-client frame server on 127.0.0.1 (see the module docstring)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, max_queued_frames: int = 3):
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listen.bind((host, port))
        self._listen.listen(1)
        self._listen.setblocking(False)
        self.host, self.port = self._listen.getsockname()[:2]
        self._client: socket.socket | None = None
        self._queue: deque[bytes] = deque()
        self._current: memoryview | None = None
        self.max_queued_frames = max_queued_frames
        self.accepting = True
        self.frames_sent = 0
        self.frames_discarded = 0  # no client, or a slow client
        self.clients_served = 0

    @property
    def address(self) -> str:
        return f"tcp://{self.host}:{self.port}"

    @property
    def connected(self) -> bool:
        return self._client is not None

    def fileno(self) -> int:
        return self._listen.fileno()

    def poll(self) -> None:
        """Accept a waiting client, notice a closed one, push queued bytes."""
        if self._client is None and self.accepting:
            try:
                conn, _ = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                conn = None
            if conn is not None:
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._client = conn
                self.clients_served += 1
        if self._client is None:
            return
        try:
            data = self._client.recv(4096)
            if data == b"":
                self.drop_client()
                return
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self.drop_client()
            return
        self._flush()

    def send_frame(self, frame_index: int, t_device_s: float, image: np.ndarray) -> None:
        if self._client is None:
            self.frames_discarded += 1
            return
        self._queue.append(encode_frame(frame_index, t_device_s, image))
        while len(self._queue) > self.max_queued_frames:
            self._queue.popleft()
            self.frames_discarded += 1
        self._flush()

    def _flush(self) -> None:
        while self._client is not None:
            if self._current is None:
                if not self._queue:
                    return
                self._current = memoryview(self._queue.popleft())
            try:
                n = self._client.send(self._current)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return
                self.drop_client()
                return
            self._current = self._current[n:]
            if len(self._current) == 0:
                self._current = None
                self.frames_sent += 1

    def drop_client(self) -> None:
        """Close the current client (also the 'disconnect' fault)."""
        if self._client is not None:
            try:
                self._client.close()
            finally:
                self._client = None
        self._queue.clear()
        self._current = None

    def close(self) -> None:
        self.drop_client()
        self._listen.close()
