"""Byte formats that `sim` (the simulated devices) and `rig` (the drivers) share, so that each
format lives once: the BioTac bridge frame (docs/biotac-bridge.md). Imports numpy only.

Frame (little-endian, 100 frames/s):

    offset size field
    0      2    sync 0xA5 0x5A
    2      1    version = 1
    3      1    flags: bit0 = pdc, tac, tdc present; bits 1-7 zero
    4      4    seq, uint32, +1 per frame (wraps at 2^32)
    8      8    t_device_us, uint64, bridge clock at the end of the electrode scan
    16     38   19 electrodes, uint16, 12-bit counts
    54     0/6  pdc, tac, tdc, uint16 (when flags bit0)
    end    2    CRC-16/CCITT-FALSE over bytes 2 .. end-1 (binascii.crc_hqx(data, 0xFFFF))
"""

from __future__ import annotations

import binascii
import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass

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
