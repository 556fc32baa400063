"""BioTac bridge: the frame codec (plain data), the reader on a real pty, electrode health. (The
loop's tare, `hapctl.loop.tare`, is tested in tests/loop/test_tare.py.)"""

from __future__ import annotations

import binascii
import itertools
import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hapctl import devices
from rig import biotac as B
from rig.transport import SerialTransport
from tests.rig.fakes import FakeBridge

counts_st = st.lists(st.integers(0, 4095), min_size=19, max_size=19)
extras_st = st.none() | st.tuples(st.integers(0, 4095), st.integers(0, 4095), st.integers(0, 4095))


def frame(seq: int, value: int = 2000, extras=None, t_us: int | None = None) -> bytes:
    return B.encode_frame(seq, seq * 10_000 if t_us is None else t_us, [value + i for i in range(19)], extras)


# --- codec --------------------------------------------------------------------------------


def test_crc_is_ccitt_false() -> None:
    assert B.crc16(b"123456789") == 0x29B1  # the catalogued check value of CRC-16/CCITT-FALSE
    assert B.crc16_bitwise(b"123456789") == 0x29B1
    assert B.crc16(b"") == 0xFFFF


@given(st.binary(max_size=80))
def test_crc_table_and_bitwise_agree(data: bytes) -> None:
    assert B.crc16(data) == B.crc16_bitwise(data) == binascii.crc_hqx(data, 0xFFFF)


def test_frame_layout_known_answer() -> None:
    data = B.encode_frame(7, 1_000_000, list(range(19)))
    assert len(data) == B.FRAME_LEN == 56
    assert data[:2] == b"\xa5\x5a" and data[2] == 1 and data[3] == 0
    assert struct.unpack_from("<I", data, 4)[0] == 7
    assert struct.unpack_from("<Q", data, 8)[0] == 1_000_000
    assert struct.unpack_from("<19H", data, 16) == tuple(range(19))
    assert struct.unpack_from("<H", data, 54)[0] == B.crc16(data[2:54])
    data = B.encode_frame(7, 1_000_000, list(range(19)), (1, 2, 3))
    assert len(data) == B.FRAME_LEN_EXTRAS == 62 and data[3] == 1
    assert struct.unpack_from("<3H", data, 54) == (1, 2, 3)
    f = B.decode_frame(data)
    assert f.seq == 7 and f.t_device_s == pytest.approx(1.0) and f.extras == (1, 2, 3)
    assert f.counts.tolist() == list(range(19))


@settings(max_examples=200)
@given(st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1), counts_st, extras_st)
def test_encode_decode_are_inverse(seq, t_us, counts, extras) -> None:
    data = B.encode_frame(seq, t_us, counts, extras)
    f = B.decode_frame(data)
    assert (f.seq, f.extras, f.counts.tolist()) == (seq, extras, counts)
    assert f.t_device_s == t_us * 1e-6
    assert B.encode_frame(f.seq, t_us, f.counts, f.extras) == data


@pytest.mark.parametrize("kwargs,match", [
    (dict(counts=[0] * 18), "19"),
    (dict(counts=[4096] + [0] * 18), "0..4095"),
    (dict(counts=[-1] + [0] * 18), "0..4095"),
    (dict(counts=[0.5] * 19), "integers"),
    (dict(seq=2**32), "uint32"),
    (dict(t_device_us=-1), "uint64"),
    (dict(extras=(1, 2)), "extras"),
    (dict(extras=(1, 2, 5000)), "extras"),
])
def test_encode_refuses_what_the_format_cannot_carry(kwargs, match) -> None:
    args = dict(seq=1, t_device_us=0, counts=[0] * 19, extras=None) | kwargs
    with pytest.raises(B.FrameError, match=match):
        B.encode_frame(**args)


def test_decode_names_what_is_wrong() -> None:
    good = frame(3)
    cases = {
        "truncated": good[:30],
        "header needs": good[:10],
        "too long": good + b"\x00",
        "bad sync": b"\x00\x00" + good[2:],
        "version": good[:2] + b"\x02" + good[3:],
        "reserved flag": good[:3] + b"\x02" + good[4:],
        "CRC": good[:20] + bytes([good[20] ^ 1]) + good[21:],
    }
    for match, data in cases.items():
        with pytest.raises(B.FrameError, match=match):
            B.decode_frame(data)
    body = bytearray(good[:-2])
    struct.pack_into("<H", body, 16, 0xF000)  # upper 4 bits set
    bad = bytes(body) + struct.pack("<H", B.crc16(bytes(body[2:])))
    with pytest.raises(B.FrameError, match="upper 4 bits"):
        B.decode_frame(bad)


def test_stream_with_garbage_corrupt_truncated_and_out_of_order_frames() -> None:
    corrupt = bytearray(frame(3))
    corrupt[30] ^= 0xFF
    stream = (
        b"\x00\x13garbage\xa5" + frame(1) + frame(2) + bytes(corrupt) + frame(4) + frame(5)[:20]
        + frame(6) + frame(5) + frame(6) + b"\xa5\x5a\x07\x00" + frame(9) + frame(10, extras=(1, 2, 3))
    )
    dec = B.FrameDecoder()
    got = dec.feed(stream, t_host_s=12.5)
    assert [f.seq for f in got] == [1, 2, 4, 6, 9, 10]
    assert all(f.t_host_s == 12.5 for f in got)
    s = dec.stats
    assert s.crc_errors == 2  # the corrupt frame, and the truncated one (its CRC runs into frame 6)
    assert s.out_of_order == 1 and s.duplicates == 1
    assert s.gaps == 3 and s.lost_frames == 1 + 1 + 2  # 3, 5, 7-8
    assert s.garbage_bytes >= 10
    assert got[-1].extras == (1, 2, 3)
    assert s.frames == 6
    devices.check_tactile_frames(got)


def test_truncated_frame_inside_a_frame_resynchronises() -> None:
    """A frame cut short by a newer frame: its CRC spans into the next, fails, and the reader
    finds the next frame inside the bytes it already has."""
    dec = B.FrameDecoder()
    got = dec.feed(frame(1)[:40] + frame(2) + frame(3))
    assert [f.seq for f in got] == [2, 3]
    assert dec.stats.crc_errors == 1


@settings(max_examples=50)
@given(st.lists(st.integers(1, 64), min_size=1, max_size=40), st.integers(0, 2**32 - 1))
def test_chunking_does_not_change_the_result(cuts, seq0) -> None:
    data = b"".join(frame((seq0 + k) % 2**32, value=100 + k) for k in range(8)) + b"\x00junk"
    whole = B.FrameDecoder().feed(data)
    dec = B.FrameDecoder()
    parts = []
    i = 0
    for c in cuts:
        parts += dec.feed(data[i:i + c])
        i += c
    parts += dec.feed(data[i:])
    assert [f.seq for f in parts] == [f.seq for f in whole]
    assert len(whole) == 8
    assert all(b.seq == a.seq + 1 for a, b in itertools.pairwise(whole))  # unwrapped


def test_seq_wraps_and_restarts_keep_increasing() -> None:
    dec = B.FrameDecoder()
    got = dec.feed(frame(2**32 - 2) + frame(2**32 - 1) + frame(0) + frame(1))
    assert [f.seq for f in got] == [2**32 - 2, 2**32 - 1, 2**32, 2**32 + 1]
    assert [f.seq_raw for f in got] == [2**32 - 2, 2**32 - 1, 0, 1]
    assert dec.stats.gaps == 0
    got = dec.feed(frame(500_000_000) + frame(500_000_001))  # a restart far ahead
    assert dec.restarts == 1 and got[0].seq > 2**32 + 1 and got[1].seq == got[0].seq + 1
    dec2 = B.FrameDecoder()
    dec2.feed(frame(90_000) + frame(90_001))
    got = dec2.feed(frame(0) + frame(1))  # the bridge rebooted: seq back to 0
    assert dec2.restarts == 1 and [f.seq_raw for f in got] == [0, 1]
    assert got[0].seq > 90_001


@pytest.mark.parametrize("frames_before", [3, 500, 1000])
def test_a_bridge_reboot_soon_after_start_is_a_restart_not_late_frames(frames_before: int) -> None:
    dec = B.FrameDecoder()
    dec.feed(b"".join(frame(k) for k in range(frames_before)))
    got = dec.feed(b"".join(frame(k) for k in range(5)))  # rebooted: seq and clock from 0
    assert dec.restarts == 1 and dec.stats.out_of_order == 0
    assert [f.seq_raw for f in got] == [0, 1, 2, 3, 4]
    assert got[0].seq > frames_before - 1 and all(b.seq == a.seq + 1 for a, b in itertools.pairwise(got))
    # a frame a few behind is still a late frame, dropped
    late = dec.feed(frame(2))
    assert late == [] and dec.stats.out_of_order == 1


# --- reader on a real pty -----------------------------------------------------------------

pty = pytest.mark.pty


def open_reader(fake: FakeBridge, **cfg) -> B.BiotacReader:
    return B.BiotacReader(SerialTransport(fake.port, dtr_reset=False), B.ReaderConfig(**cfg),
                          port_name=fake.port)


def collect(reader: B.BiotacReader, seconds: float) -> list[B.BridgeFrame]:
    out: list[B.BridgeFrame] = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        out += reader.drain()
        time.sleep(0.02)
    return out


def assert_prefix_of_sent(frames, fake: FakeBridge, n_sent: int, slack: int) -> None:
    """Every frame the fake sent is in hand, in order: those sent before the port was opened
    (pyserial flushes its input on open) and, with `slack`, the last few still in flight when a
    pty's master closed."""
    raw = [f.seq_raw for f in fake.sent]
    k0 = raw.index(frames[0].seq_raw)
    assert k0 <= 3
    assert [f.seq_raw for f in frames] == raw[k0:k0 + len(frames)]
    assert n_sent - slack <= k0 + len(frames) <= n_sent


@pty
def test_reader_rate_stamps_and_the_tactile_checker() -> None:
    fake = FakeBridge(extras=True)
    reader = open_reader(fake)
    try:
        frames = collect(reader, 0.8)
        assert 60 <= len(frames) <= 90
        devices.check_tactile_frames(frames)
        devices.check_tactile(reader)
        s = reader.stats()
        assert s["rate_hz"] == pytest.approx(100.0, rel=0.15)
        assert s["crc_errors"] == 0 and s["gaps"] == 0
        assert any(f.seq_raw < 100 for f in frames)  # crossed the 2^32 wrap
        sent = {f.seq_raw: f for f in fake.sent}
        for f in frames:
            assert np.array_equal(f.counts, sent[f.seq_raw].counts)
            assert f.t_device_s == sent[f.seq_raw].t_device_s and f.extras == (100, 2000, 2100)
        assert all(b.t_host_s >= a.t_host_s for a, b in itertools.pairwise(frames))
    finally:
        reader.close()
        fake.close()


@pty
def test_reader_counts_crc_errors_garbage_and_gaps_and_keeps_going() -> None:
    fake = FakeBridge()
    fake.corrupt_every, fake.garbage_every, fake.skip_every = 17, 11, 23
    reader = open_reader(fake)
    try:
        frames = collect(reader, 1.0)
        s = reader.stats()
        assert s["crc_errors"] >= 3 and s["garbage_bytes"] >= 50 and s["gaps"] >= 2
        assert reader.fault is None
        good = {f.seq_raw for f in fake.sent}
        assert {f.seq_raw for f in frames} <= good  # no corrupt frame got through
        devices.check_tactile_frames(frames)
    finally:
        reader.close()
        fake.close()


@pty
def test_a_burst_of_crc_errors_is_a_fault_and_keeps_the_frames_before_it() -> None:
    fake = FakeBridge()
    fake.corrupt_from = 40
    reader = open_reader(fake, max_bad_per_s=10)
    try:
        frames: list[B.BridgeFrame] = []
        with pytest.raises(B.BridgeCorrupt, match="bad frames within 1 s"):
            for _ in range(200):
                frames += reader.drain()
                time.sleep(0.02)
        assert_prefix_of_sent(frames, fake, 39, slack=0)
    finally:
        reader.close()
        fake.close()


@pty
def test_disconnect_is_reported_after_the_frames_before_it() -> None:
    fake = FakeBridge()
    fake.disconnect_after = 30
    reader = open_reader(fake)
    try:
        frames: list[B.BridgeFrame] = []
        with pytest.raises(B.BridgeDisconnected, match="link lost"):
            for _ in range(200):
                frames += reader.drain()
                time.sleep(0.02)
        assert_prefix_of_sent(frames, fake, 30, slack=2)
    finally:
        reader.close()
        fake.close()


@pty
def test_a_silent_bridge_times_out() -> None:
    fake = FakeBridge()
    fake.stop_after = 20
    reader = open_reader(fake, stale_s=0.3)
    try:
        frames: list[B.BridgeFrame] = []
        with pytest.raises(B.BridgeTimeout, match="no frame since the last"):
            for _ in range(200):
                frames += reader.drain()
                time.sleep(0.02)
        assert_prefix_of_sent(frames, fake, 20, slack=0)
    finally:
        reader.close()
        fake.close()


# --- electrode health ---------------------------------------------------------------------


def rest_capture(rng, n=300, base=None):
    base = 2000 + 300 * rng.standard_normal(19) if base is None else base
    c = base + 10 * rng.standard_normal((n, 19))
    c[rng.integers(0, n, 5), rng.integers(0, 19, 5)] += 150  # one-sample glitches
    return np.round(c).astype(np.int64), base


def test_saturation_and_stuck_electrodes(rng) -> None:
    rest, _ = rest_capture(rng)
    h = B.electrode_health(rest)
    assert h.ok and h.saturated == () and h.stuck == ()
    bad = rest.copy()
    bad[:, 4] = 1234  # stuck
    bad[:100, 11] = 4095  # saturated a third of the time
    h = B.electrode_health(bad)
    assert not h.ok and h.stuck == (4,) and h.saturated == (11,)
    assert "stuck" in " ".join(h.reasons) and "saturated" in " ".join(h.reasons)


@pty
def test_reader_sees_a_stuck_and_a_saturated_electrode() -> None:
    fake = FakeBridge(stuck=7, saturate=2)
    reader = open_reader(fake)
    try:
        frames = collect(reader, 0.4)
        h = B.electrode_health(np.array([f.counts for f in frames]))
        assert h.stuck == (7,) and h.saturated == (2,)
    finally:
        reader.close()
        fake.close()
