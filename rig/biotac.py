"""BioTac over a microcontroller bridge: the streaming decoder and a reader thread. The frame
codec is `wire.bridge` (shared with the simulated bridge in `sim`); the tare (normalisation) is
the loop's, `hapctl.loop.tare`.

The frame layout (little-endian, 100 frames/s) is documented once, in `wire.bridge` and
docs/biotac-bridge.md.

`FrameDecoder` is the streaming decoder (resynchronises on the sync bytes, drops and counts
frames with a bad CRC, counts garbage bytes, gaps and out-of-order frames, unwraps seq).
`BiotacReader` runs it on a thread over a transport and stamps host receive times.
"""

from __future__ import annotations

import collections
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from wire.bridge import (  # noqa: F401 (the codec, re-exported)
    COUNTS_MAX,
    FLAG_EXTRAS,
    FRAME_LEN,
    FRAME_LEN_EXTRAS,
    HEADER,
    N_ELECTRODES,
    SEQ_MOD,
    SYNC,
    VERSION,
    BridgeFrame,
    FrameError,
    crc16,
    crc16_bitwise,
    decode_frame,
    encode_frame,
    frame_length,
)


class BridgeError(RuntimeError):
    """A fault of the BioTac bridge link; frames received before it stay drainable."""


class BridgeDisconnected(BridgeError, ConnectionError):
    """The bridge's serial port went away."""


class BridgeTimeout(BridgeError, TimeoutError):
    """No valid frame for longer than the reader allows."""


class BridgeCorrupt(BridgeError):
    """Too many bad frames (CRC failures, garbage) in a short time: the link is not reliable."""


@dataclass
class DecoderStats:
    frames: int = 0
    crc_errors: int = 0  # frames dropped for a bad CRC
    bad_frames: int = 0  # frames dropped for another reason (reserved bits, counts > 4095)
    garbage_bytes: int = 0  # bytes skipped while looking for a frame
    gaps: int = 0  # seq jumps forward by more than 1
    lost_frames: int = 0  # frames missing inside those gaps
    out_of_order: int = 0  # frames older than the last one (dropped)
    duplicates: int = 0  # the same seq again (dropped)

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class FrameDecoder:
    """Streaming decoder: feed it bytes, get frames in seq order."""

    # a forward jump larger than this is treated as a device restart, not a gap
    MAX_GAP = 1 << 20
    # a frame at most this far behind the last one is a late (out-of-order) frame; further
    # back, or back to seq 0, is a restart of the bridge (a reboot restarts seq and its clock
    # together, so only plausibility tells the two apart: a serial link does not deliver a
    # frame 160 ms late)
    REORDER_WINDOW = 16

    def __init__(self) -> None:
        self._buf = bytearray()
        self.stats = DecoderStats()
        self._last_raw: int | None = None
        self._epoch = 0  # multiples of 2^32 added to seq
        self.last_seq: int | None = None
        self.restarts = 0

    def feed(self, data: bytes, t_host_s: float = math.nan) -> list[BridgeFrame]:
        self._buf.extend(data)
        out: list[BridgeFrame] = []
        buf = self._buf
        while True:
            i = buf.find(SYNC)
            if i < 0:
                keep = 1 if buf.endswith(SYNC[:1]) else 0
                self.stats.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if i > 0:
                self.stats.garbage_bytes += i
                del buf[:i]
            if len(buf) < HEADER.size:
                break
            version, flags = buf[2], buf[3]
            if version != VERSION or flags & ~FLAG_EXTRAS:
                self.stats.garbage_bytes += 1  # not a frame start: a stray sync pattern
                del buf[:1]
                continue
            n = frame_length(flags)
            if len(buf) < n:
                break
            chunk = bytes(buf[:n])
            (crc,) = struct.unpack_from("<H", chunk, n - 2)
            if crc != crc16(chunk[2 : n - 2]):
                self.stats.crc_errors += 1
                del buf[:1]  # the next real frame may start inside this one
                continue
            try:
                frame = decode_frame(chunk, t_host_s)
            except FrameError:
                self.stats.bad_frames += 1
                del buf[:1]
                continue
            del buf[:n]
            f = self._sequence(frame)
            if f is not None:
                out.append(f)
        return out

    def _sequence(self, frame: BridgeFrame) -> BridgeFrame | None:
        raw = frame.seq_raw
        if self._last_raw is None:
            seq = raw
        else:
            delta = (raw - self._last_raw) % SEQ_MOD
            back = (self._last_raw - raw) % SEQ_MOD
            if delta == 0:
                self.stats.duplicates += 1
                return None
            if back <= self.REORDER_WINDOW and raw != 0:
                self.stats.out_of_order += 1  # a late frame: seq must keep increasing
                return None
            rebooted = back <= self.REORDER_WINDOW  # back to 0 shortly after the last start
            if raw < self._last_raw:
                self._epoch += 1  # wrapped at 2^32, or the bridge restarted
            if rebooted:
                self.restarts += 1
            elif delta > self.MAX_GAP:
                self.restarts += 1
                if raw >= self._last_raw:
                    self._epoch += 1
            elif delta > 1:
                self.stats.gaps += 1
                self.stats.lost_frames += delta - 1
            seq = self._epoch * SEQ_MOD + raw
        if self.last_seq is not None and seq <= self.last_seq:  # pragma: no cover - invariant
            raise RuntimeError(f"decoder seq {seq} does not increase after {self.last_seq}")
        self._last_raw = raw
        self.last_seq = seq
        self.stats.frames += 1
        return BridgeFrame(seq, frame.t_device_s, frame.t_host_s, frame.counts, frame.extras, raw)


@dataclass(frozen=True)
class ReaderConfig:
    stale_s: float = 0.5
    """No valid frame for this long is a BridgeTimeout, s."""
    max_bad_per_s: int = 10
    """More bad frames (CRC or otherwise) than this within one second is BridgeCorrupt."""
    max_buffer: int = 100_000
    """Frames kept for drain() at most (oldest dropped and counted beyond it)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stale_s) and self.stale_s > 0):
            raise ValueError(f"ReaderConfig.stale_s must be positive, got {self.stale_s!r}")
        if self.max_bad_per_s < 0:
            raise ValueError("ReaderConfig.max_bad_per_s must be >= 0")
        if self.max_buffer < 1:
            raise ValueError("ReaderConfig.max_buffer must be >= 1")


class BiotacReader:
    """Reads bridge frames on a thread. Satisfies hapctl.devices.TactileSensor.

    `drain()` returns the frames received since the last call; once the link has faulted and
    every frame received before the fault has been drained, it raises the BridgeError."""

    def __init__(
        self,
        transport: Any,
        config: ReaderConfig | None = None,
        *,
        port_name: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.transport = transport
        self.config = config or ReaderConfig()
        self.port_name = port_name
        self._clock = clock
        self.decoder = FrameDecoder()
        self._lock = threading.Lock()
        self._frames: collections.deque[BridgeFrame] = collections.deque()
        self._fault: BridgeError | None = None
        self._closing = False
        self._t_start = clock()
        self._t_last_frame = math.nan
        self._bad_times: collections.deque[float] = collections.deque()
        self.n_frames = 0
        self.n_overflow = 0
        self._first_host = math.nan
        self._last_host = math.nan
        self._thread = threading.Thread(target=self._loop, name="biotac-reader", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, port: str, config: ReaderConfig | None = None, baudrate: int = 1_000_000) -> BiotacReader:
        from rig.transport import SerialTransport

        return cls(SerialTransport(port, baudrate, dtr_reset=False), config, port_name=port)

    def __enter__(self) -> BiotacReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _loop(self) -> None:
        from rig.transport import TransportClosed

        while not self._closing:
            try:
                data = self.transport.read(4096)
            except (TransportClosed, OSError) as exc:
                if not self._closing:
                    self._set_fault(BridgeDisconnected(
                        f"{self.port_name or 'BioTac bridge'}: serial link lost: {exc}"))
                return
            now = self._clock()
            if data:
                before = self.decoder.stats.crc_errors + self.decoder.stats.bad_frames
                frames = self.decoder.feed(data, now)
                bad = self.decoder.stats.crc_errors + self.decoder.stats.bad_frames - before
                with self._lock:
                    for f in frames:
                        self._frames.append(f)
                        if len(self._frames) > self.config.max_buffer:
                            self._frames.popleft()
                            self.n_overflow += 1
                    if frames:
                        self.n_frames += len(frames)
                        self._t_last_frame = now
                        if math.isnan(self._first_host):
                            self._first_host = now
                        self._last_host = now
                for _ in range(bad):
                    self._bad_times.append(now)
                while self._bad_times and now - self._bad_times[0] > 1.0:
                    self._bad_times.popleft()
                if len(self._bad_times) > self.config.max_bad_per_s:
                    s = self.decoder.stats
                    self._set_fault(BridgeCorrupt(
                        f"{self.port_name or 'BioTac bridge'}: {len(self._bad_times)} bad frames "
                        f"within 1 s (CRC errors {s.crc_errors}, other {s.bad_frames} in total)"))
                    return
            ref = self._t_last_frame if not math.isnan(self._t_last_frame) else self._t_start
            if now - ref > self.config.stale_s:
                what = "no frame" if math.isnan(self._t_last_frame) else "no frame since the last"
                self._set_fault(BridgeTimeout(
                    f"{self.port_name or 'BioTac bridge'}: {what} for {now - ref:.2f} s "
                    f"(limit {self.config.stale_s:.2f} s)"))
                return

    def _set_fault(self, err: BridgeError) -> None:
        with self._lock:
            if self._fault is None:
                self._fault = err

    @property
    def fault(self) -> BridgeError | None:
        return self._fault

    def drain(self) -> list[BridgeFrame]:
        with self._lock:
            out = list(self._frames)
            self._frames.clear()
            fault = self._fault
        if not out and fault is not None:
            raise fault
        return out

    def stats(self) -> dict[str, float]:
        """Counters and the measured frame rate (frames per second of host time)."""
        s = self.decoder.stats.as_dict()
        with self._lock:
            span = self._last_host - self._first_host
            rate = (self.n_frames - 1) / span if self.n_frames > 1 and span > 0 else math.nan
        out: dict[str, float] = {k: float(v) for k, v in s.items()}
        out["rate_hz"] = rate
        out["overflow"] = float(self.n_overflow)
        return out

    def close(self) -> None:
        self._closing = True
        self._thread.join(timeout=2.0)
        try:
            self.transport.close()
        except Exception:
            pass


# --- tare and normalisation (pure numpy) -------------------------------------------------


@dataclass(frozen=True)
class ElectrodeHealth:
    saturated: tuple[int, ...]  # electrodes at 0 or 4095 in more than `saturation_frac` of samples
    stuck: tuple[int, ...]  # electrodes that did not change while others did
    noise_counts: tuple[float, ...]  # per-electrode standard deviation
    ok: bool
    reasons: tuple[str, ...]


def electrode_health(
    counts: np.ndarray,
    *,
    saturation_frac: float = 0.01,
    stuck_std_counts: float = 0.5,
) -> ElectrodeHealth:
    """Saturation (samples on the ADC rails) and stuck electrodes (no change at all while the
    others show their usual ~10-count jitter) in a (n, 19) capture."""
    c = np.asarray(counts)
    if c.ndim != 2 or c.shape[1] != N_ELECTRODES or c.shape[0] < 2:
        raise ValueError(f"need an (n >= 2, 19) array of counts, got shape {c.shape}")
    rail = ((c <= 0) | (c >= COUNTS_MAX)).mean(axis=0)
    std = c.std(axis=0)
    saturated = tuple(int(i) for i in np.flatnonzero(rail > saturation_frac))
    live = std > stuck_std_counts
    stuck: tuple[int, ...] = ()
    if live.sum() >= N_ELECTRODES // 2:  # the others move: a flat one is stuck
        stuck = tuple(int(i) for i in np.flatnonzero(~live) if i not in saturated)
    reasons = []
    if saturated:
        reasons.append(f"electrodes {list(saturated)} saturated (at 0 or {COUNTS_MAX})")
    if stuck:
        reasons.append(f"electrodes {list(stuck)} stuck (std <= {stuck_std_counts} counts)")
    return ElectrodeHealth(saturated, stuck, tuple(float(v) for v in std), not reasons, tuple(reasons))
