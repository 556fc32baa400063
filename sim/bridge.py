"""The BioTac bridge, firmware side: World tactile samples as the bridge's serial frames.

The frame (`wire.bridge`, the codec `rig`'s reader decodes with; little-endian, 100 frames/s):

| offset | size | field |
|---|---|---|
| 0 | 2 | sync bytes 0xA5 0x5A |
| 2 | 1 | version = 1 |
| 3 | 1 | flags: bit0 = the 3 extra channels (pdc, tac, tdc) are present; bits 1-7 zero |
| 4 | 4 | seq, uint32, +1 per frame (wraps at 2^32) |
| 8 | 8 | t_device_us, uint64, the bridge's microsecond clock at the end of the 19-electrode scan |
| 16 | 38 | 19 electrode values, uint16, 12-bit counts (0..4095) |
| 54 | 0 or 6 | pdc, tac, tdc as uint16 when flags bit0 |
| end | 2 | CRC-16/CCITT-FALSE over bytes 2 .. end-1 (`binascii.crc_hqx(data, 0xFFFF)`) |

56 bytes per frame, 62 with the extras. The bridge's clock is the World's tactile clock (its
`micros()`); seq is the World's sample number plus `seq_start` (modulo 2^32), so a frame the
bridge drops leaves a gap the reader sees.

The extra channels, when enabled, are a plain model (the simulated skin has no fluid pressure
or thermistor): pdc = 2000 + 110 counts/N of normal force, tac = 2048 and tdc = 2600 with a slow
thermal drift, each with ~3 counts of noise. The loop uses only the electrodes.

Faults (for the readers' reliability tests): `crc_prob` flips one bit of a frame's data (its CRC
no longer matches), `garbage_prob` puts 1..`garbage_max_bytes` random bytes before a frame (the
reader must resynchronise on the sync bytes), `drop_prob` leaves a frame out (a seq gap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wire.bridge import FRAME_LEN, FRAME_LEN_EXTRAS, N_ELECTRODES, SEQ_MOD, FrameError, crc16
from wire.bridge import encode_frame as _encode

__all__ = ["FRAME_LEN", "FRAME_LEN_EXTRAS", "N_ELECTRODES", "BioTacBridge", "BridgeConfigError",
           "BridgeFaults", "FrameError", "crc16", "encode_frame"]


class BridgeConfigError(ValueError):
    """Fault rates of the simulated bridge out of range."""


def encode_frame(seq: int, t_device_us: int, counts: np.ndarray | list[int],
                 extras: tuple[int, int, int] | None = None) -> bytes:
    """One bridge frame (`wire.bridge.encode_frame`) with seq wrapped at 2^32 and t_device_us at
    2^64, as the firmware's counters wrap. FrameError for values the frame cannot carry."""
    return _encode(int(seq) % SEQ_MOD, int(t_device_us) % (1 << 64), counts, extras)


@dataclass(frozen=True)
class BridgeFaults:
    crc_prob: float = 0.0
    garbage_prob: float = 0.0
    garbage_max_bytes: int = 16
    drop_prob: float = 0.0

    def __post_init__(self) -> None:
        for name in ("crc_prob", "garbage_prob", "drop_prob"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise BridgeConfigError(f"{name}: a probability in 0..1 expected, got {v!r}")
        if not (isinstance(self.garbage_max_bytes, int) and 1 <= self.garbage_max_bytes <= 4096):
            raise BridgeConfigError(f"garbage_max_bytes: 1..4096 expected, got {self.garbage_max_bytes!r}")


class BioTacBridge:
    """Turns World TactileSamples into the bridge's byte stream (with optional faults)."""

    def __init__(self, *, extras: bool = False, seq_start: int = 0, faults: BridgeFaults | None = None, seed: int = 0):
        self.extras = extras
        self.seq_start = int(seq_start)
        self.faults = faults or BridgeFaults()
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 5151]))
        self.frames_encoded = 0
        self.frames_dropped = 0
        self.frames_corrupted = 0
        self.garbage_bytes = 0

    def _extras(self, sample) -> tuple[int, int, int]:
        r = self._rng
        t = float(sample.t_true_s)
        pdc = 2000.0 + 110.0 * float(sample.force_n) + r.normal(0.0, 3.0)
        tac = 2048.0 + r.normal(0.0, 3.0)
        tdc = 2600.0 + 15.0 * math.sin(2 * math.pi * t / 900.0) + r.normal(0.0, 3.0)
        return tuple(int(min(4095, max(0, round(v)))) for v in (pdc, tac, tdc))  # type: ignore[return-value]

    def frame(self, sample) -> bytes:
        """The clean frame for one sample (no faults)."""
        t_us = round(float(sample.t_device_s) * 1e6)
        return encode_frame(self.seq_start + int(sample.seq), t_us, sample.counts, self._extras(sample) if self.extras else None)

    def encode(self, sample) -> bytes:
        """The bytes the bridge sends for one sample, faults applied (may be empty)."""
        f = self.faults
        r = self._rng
        data = self.frame(sample)
        self.frames_encoded += 1
        if f.drop_prob and r.random() < f.drop_prob:
            self.frames_dropped += 1
            return b""
        if f.crc_prob and r.random() < f.crc_prob:
            buf = bytearray(data)
            i = int(r.integers(4, len(buf) - 2))  # a data byte (seq .. last value)
            buf[i] ^= 1 << int(r.integers(0, 8))
            data = bytes(buf)
            self.frames_corrupted += 1
        if f.garbage_prob and r.random() < f.garbage_prob:
            n = int(r.integers(1, f.garbage_max_bytes + 1))
            junk = r.integers(0, 256, n, dtype=np.uint8).tobytes()
            self.garbage_bytes += n
            data = junk + data
        return data
