"""BioTac over a microcontroller bridge: the frame codec (pure), a reader thread, tare.

Frame (little-endian, 100 frames/s; docs/biotac-bridge.md):

    offset size field
    0      2    sync 0xA5 0x5A
    2      1    version = 1
    3      1    flags: bit0 = pdc, tac, tdc present; bits 1-7 zero
    4      4    seq, uint32, +1 per frame (wraps at 2^32)
    8      8    t_device_us, uint64, bridge clock at the end of the electrode scan
    16     38   19 electrodes, uint16, 12-bit counts
    54     0/6  pdc, tac, tdc, uint16 (when flags bit0)
    end    2    CRC-16/CCITT-FALSE over bytes 2 .. end-1 (binascii.crc_hqx(data, 0xFFFF))

`FrameDecoder` is the streaming decoder (resynchronises on the sync bytes, drops and counts
frames with a bad CRC, counts garbage bytes, gaps and out-of-order frames, unwraps seq).
`BiotacReader` runs it on a thread over a transport and stamps host receive times. `Tare` is the
pure-numpy baseline/range normalisation (no serial needed; hapctl uses it on simulated data).
"""

from __future__ import annotations

import binascii
import collections
import math
import struct
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

N_ELECTRODES = 19
COUNTS_MAX = 4095
SYNC = b"\xa5\x5a"
VERSION = 1
FLAG_EXTRAS = 0x01
HEADER = struct.Struct("<2sBBIQ")  # sync, version, flags, seq, t_device_us
FRAME_LEN = HEADER.size + 2 * N_ELECTRODES + 2  # 56
FRAME_LEN_EXTRAS = FRAME_LEN + 6  # 62
SEQ_MOD = 1 << 32


class BridgeError(RuntimeError):
    """A fault of the BioTac bridge link; frames received before it stay drainable."""


class BridgeDisconnected(BridgeError, ConnectionError):
    """The bridge's serial port went away."""


class BridgeTimeout(BridgeError, TimeoutError):
    """No valid frame for longer than the reader allows."""


class BridgeCorrupt(BridgeError):
    """Too many bad frames (CRC failures, garbage) in a short time: the link is not reliable."""


class FrameError(ValueError):
    """A byte string is not a valid bridge frame (names the reason)."""


@dataclass(frozen=True, slots=True)
class BridgeFrame:
    """One decoded frame (satisfies hapctl.devices.TactileFrame once the reader stamps it)."""

    seq: int  # unwrapped by the decoder (raw 32-bit value in seq_raw)
    t_device_s: float  # bridge clock
    t_host_s: float  # host receive time (nan from the pure decoder)
    counts: np.ndarray  # (19,) int64, 0..4095
    extras: tuple[int, int, int] | None = None  # pdc, tac, tdc
    seq_raw: int = 0


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xorout)."""
    return binascii.crc_hqx(data, 0xFFFF)


def crc16_bitwise(data: bytes) -> int:
    """The same CRC written out bit by bit (reference for tests and firmware authors)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def encode_frame(
    seq: int,
    t_device_us: int,
    counts: Iterable[int],
    extras: tuple[int, int, int] | None = None,
) -> bytes:
    """Encode one frame. Raises FrameError for values the format cannot carry."""
    c = np.asarray(list(counts) if not isinstance(counts, np.ndarray) else counts)
    if c.shape != (N_ELECTRODES,):
        raise FrameError(f"need {N_ELECTRODES} electrode counts, got shape {c.shape}")
    if not np.issubdtype(c.dtype, np.integer):
        if not np.all(np.isfinite(c)) or not np.all(c == np.round(c)):
            raise FrameError("electrode counts must be integers")
        c = c.astype(np.int64)
    if c.min() < 0 or c.max() > COUNTS_MAX:
        raise FrameError(f"electrode counts must be 0..{COUNTS_MAX}, got {c.min()}..{c.max()}")
    if not (0 <= seq < SEQ_MOD):
        raise FrameError(f"seq must be a uint32, got {seq}")
    if not (0 <= t_device_us < 1 << 64):
        raise FrameError(f"t_device_us must be a uint64, got {t_device_us}")
    flags = 0
    payload = struct.pack(f"<{N_ELECTRODES}H", *(int(v) for v in c))
    if extras is not None:
        if len(extras) != 3 or not all(0 <= int(v) <= COUNTS_MAX for v in extras):
            raise FrameError(f"extras must be three counts 0..{COUNTS_MAX}, got {extras!r}")
        flags = FLAG_EXTRAS
        payload += struct.pack("<3H", *(int(v) for v in extras))
    body = HEADER.pack(SYNC, VERSION, flags, seq, t_device_us) + payload
    return body + struct.pack("<H", crc16(body[2:]))


def frame_length(flags: int) -> int:
    return FRAME_LEN_EXTRAS if flags & FLAG_EXTRAS else FRAME_LEN


def decode_frame(data: bytes, t_host_s: float = math.nan) -> BridgeFrame:
    """Decode exactly one frame (seq not unwrapped). Raises FrameError naming the problem."""
    if len(data) < HEADER.size:
        raise FrameError(f"truncated frame: {len(data)} bytes, header needs {HEADER.size}")
    sync, version, flags, seq, t_us = HEADER.unpack_from(data)
    if sync != SYNC:
        raise FrameError(f"bad sync bytes {sync.hex()}")
    if version != VERSION:
        raise FrameError(f"unknown frame version {version}")
    if flags & ~FLAG_EXTRAS:
        raise FrameError(f"reserved flag bits set: 0x{flags:02x}")
    n = frame_length(flags)
    if len(data) < n:
        raise FrameError(f"truncated frame: {len(data)} bytes, expected {n}")
    if len(data) > n:
        raise FrameError(f"frame too long: {len(data)} bytes, expected {n}")
    (crc,) = struct.unpack_from("<H", data, n - 2)
    if crc != crc16(data[2 : n - 2]):
        raise FrameError(f"CRC mismatch (frame seq {seq})")
    vals = struct.unpack_from(f"<{N_ELECTRODES}H", data, HEADER.size)
    counts = np.array(vals, dtype=np.int64)
    if counts.max() > COUNTS_MAX:
        raise FrameError(f"electrode count above {COUNTS_MAX} (upper 4 bits set) in seq {seq}")
    extras = None
    if flags & FLAG_EXTRAS:
        e = struct.unpack_from("<3H", data, HEADER.size + 2 * N_ELECTRODES)
        if max(e) > COUNTS_MAX:
            raise FrameError(f"extra channel above {COUNTS_MAX} in seq {seq}")
        extras = (e[0], e[1], e[2])
    return BridgeFrame(seq, t_us * 1e-6, t_host_s, counts, extras, seq)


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


@dataclass
class Tare:
    """Per-electrode baseline and range: x = (counts - lo) / (hi - lo), clipped to [0, 1].

    `baseline` is the rest value (median of a capture at rest); `lo`/`hi` the range scaled to
    [0, 1]. Values outside it are clipped and counted per electrode (`clipped_low/high`).
    Contact lowers BioTac electrode impedance counts, so `from_rest` puts rest near the top of
    the range and `span_counts` below it."""

    baseline: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    noise: np.ndarray
    created_unix_s: float = 0.0
    clipped_low: np.ndarray = field(default_factory=lambda: np.zeros(N_ELECTRODES, np.int64))
    clipped_high: np.ndarray = field(default_factory=lambda: np.zeros(N_ELECTRODES, np.int64))
    n_samples: int = 0

    def __post_init__(self) -> None:
        for name in ("baseline", "lo", "hi", "noise"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (N_ELECTRODES,) or not np.all(np.isfinite(v)):
                raise ValueError(f"Tare.{name} must be {N_ELECTRODES} finite numbers")
            setattr(self, name, v)
        if not np.all(self.hi > self.lo):
            bad = int(np.argmax(~(self.hi > self.lo)))
            raise ValueError(f"Tare: electrode {bad} has an empty range lo={self.lo[bad]} hi={self.hi[bad]}")

    @classmethod
    def from_rest(
        cls,
        rest_counts: np.ndarray,
        *,
        span_counts: float | np.ndarray = 1000.0,
        headroom_sigma: float = 4.0,
        created_unix_s: float | None = None,
    ) -> Tare:
        """Baseline from a capture at rest; range [baseline - span, baseline + headroom]."""
        rest = _capture(rest_counts)
        base = np.median(rest, axis=0)
        noise = _robust_std(rest)
        head = np.maximum(headroom_sigma * noise, 1.0)
        span = np.broadcast_to(np.asarray(span_counts, dtype=float), (N_ELECTRODES,))
        if not np.all(span > 0):
            raise ValueError("Tare.from_rest: span_counts must be positive")
        lo = np.clip(base - span, 0, COUNTS_MAX)
        hi = np.clip(base + head, 0, COUNTS_MAX)
        return cls(base, lo, hi, noise, time.time() if created_unix_s is None else created_unix_s)

    @classmethod
    def from_range(
        cls,
        rest_counts: np.ndarray,
        samples: np.ndarray,
        *,
        percentiles: tuple[float, float] = (0.5, 99.5),
        created_unix_s: float | None = None,
    ) -> Tare:
        """Baseline from a rest capture; range from percentiles of an exploration capture."""
        rest = _capture(rest_counts)
        s = _capture(samples)
        base = np.median(rest, axis=0)
        noise = _robust_std(rest)
        lo = np.percentile(np.vstack([s, rest]), percentiles[0], axis=0)
        hi = np.percentile(np.vstack([s, rest]), percentiles[1], axis=0)
        hi = np.maximum(hi, lo + 1.0)
        return cls(base, lo, hi, noise, time.time() if created_unix_s is None else created_unix_s)

    def normalise(self, counts: np.ndarray) -> np.ndarray:
        """Scale (..., 19) counts to [0, 1]; clipped values are counted."""
        c = np.asarray(counts, dtype=float)
        if c.shape[-1] != N_ELECTRODES:
            raise ValueError(f"last axis must be {N_ELECTRODES} electrodes, got shape {c.shape}")
        x = (c - self.lo) / (self.hi - self.lo)
        flat = x.reshape(-1, N_ELECTRODES)
        self.clipped_low += (flat < 0).sum(axis=0)
        self.clipped_high += (flat > 1).sum(axis=0)
        self.n_samples += flat.shape[0]
        return np.clip(x, 0.0, 1.0)

    def denormalise(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) * (self.hi - self.lo) + self.lo

    @property
    def clipped_fraction(self) -> float:
        total = self.n_samples * N_ELECTRODES
        return float((self.clipped_low.sum() + self.clipped_high.sum()) / total) if total else 0.0

    def to_mapping(self) -> dict[str, Any]:
        return {
            "created_unix_s": float(self.created_unix_s),
            "baseline": [float(v) for v in self.baseline],
            "lo": [float(v) for v in self.lo],
            "hi": [float(v) for v in self.hi],
            "noise": [float(v) for v in self.noise],
            "clipped_low": [int(v) for v in self.clipped_low],
            "clipped_high": [int(v) for v in self.clipped_high],
            "n_samples": int(self.n_samples),
        }

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> Tare:
        known = {"created_unix_s", "baseline", "lo", "hi", "noise", "clipped_low", "clipped_high", "n_samples"}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"Tare: unknown field {sorted(unknown)[0]!r}")
        for k in ("baseline", "lo", "hi", "noise"):
            if k not in data:
                raise ValueError(f"Tare: missing field {k!r}")
        t = cls(
            np.asarray(data["baseline"], float), np.asarray(data["lo"], float),
            np.asarray(data["hi"], float), np.asarray(data["noise"], float),
            float(data.get("created_unix_s", 0.0)),
        )
        if "clipped_low" in data:
            t.clipped_low = np.asarray(data["clipped_low"], np.int64)
            t.clipped_high = np.asarray(data["clipped_high"], np.int64)
            t.n_samples = int(data.get("n_samples", 0))
        return t


def _capture(counts: np.ndarray) -> np.ndarray:
    c = np.asarray(counts, dtype=float)
    if c.ndim != 2 or c.shape[1] != N_ELECTRODES or c.shape[0] < 2:
        raise ValueError(f"need an (n >= 2, 19) capture of counts, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("capture contains NaN or infinite counts")
    return c


def _robust_std(c: np.ndarray) -> np.ndarray:
    """Standard deviation from the median absolute deviation (ignores one-sample glitches)."""
    mad = np.median(np.abs(c - np.median(c, axis=0)), axis=0)
    return 1.4826 * mad
