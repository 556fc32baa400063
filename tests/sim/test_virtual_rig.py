"""`hapctl sim serve` as a user runs it: a subprocess, pyserial on its pseudo-terminals, the camera
socket, the control interface, faults, and a clean exit on SIGINT."""

from __future__ import annotations

import binascii
import itertools
import json
import math
import os
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

pytestmark = pytest.mark.pty

HAPCTL = str(Path(sys.executable).parent / "hapctl")
STATUS_RE = re.compile(r"<(?P<state>[A-Za-z]+(:\d)?)\|MPos:(?P<x>-?[\d.]+),(?P<y>-?[\d.]+),(?P<z>-?[\d.]+)\|Bf:(?P<bf>\d+),(?P<rx>\d+)\|FS:(?P<f>\d+),\d+(\|WCO:(?P<wx>-?[\d.]+),(?P<wy>-?[\d.]+),-?[\d.]+)?")
ACCEL = 500.0
STEP_MM = 1 / 40.0  # the emulator's $100 and $101: MPos is reported in whole steps (sim/grbl.py)


def decode_bridge(data: bytes) -> tuple[list[tuple[int, int, tuple[int, ...]]], int, bytes]:
    """An independent reader of the bridge frame spec: (frames, bad CRC count, leftover)."""
    frames: list[tuple[int, int, tuple[int, ...]]] = []
    bad, i = 0, 0
    while True:
        j = data.find(b"\xa5\x5a", i)
        if j < 0 or len(data) - j < 4:
            return frames, bad, data[j if j >= 0 else len(data) :]
        flags = data[j + 3]
        n = 62 if flags & 1 else 56
        if data[j + 2] != 1 or flags & 0xFE:
            i = j + 1
            continue
        if len(data) - j < n:
            return frames, bad, data[j:]
        body, crc = data[j + 2 : j + n - 2], struct.unpack_from("<H", data, j + n - 2)[0]
        if binascii.crc_hqx(body, 0xFFFF) != crc:
            bad += 1
            i = j + 1
            continue
        seq, t_us = struct.unpack_from("<IQ", data, j + 4)
        counts = struct.unpack_from("<19H", data, j + 16)
        frames.append((seq, t_us, counts))
        i = j + n


class BridgeTap:
    """Reads an in-process virtual rig's BioTac pty in a thread: (receive time, seq, t_device_us)
    of every frame, until `stop()`."""

    def __init__(self, path: str) -> None:
        import threading

        self.frames: list[tuple[float, int, int]] = []
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(path,), daemon=True)
        self._thread.start()

    def _read(self, path: str) -> None:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        buf = b""
        try:
            while not self._done.is_set():
                if select.select([fd], [], [], 0.05)[0]:
                    t = time.monotonic()
                    buf += os.read(fd, 4096)
                    frames, _, buf = decode_bridge(buf)
                    self.frames.extend((t, f[0], f[1]) for f in frames)
        finally:
            os.close(fd)

    def stop(self) -> None:
        self._done.set()
        self._thread.join(2)


# ------------------------------------------------------------------------------------------------
# the pieces, without a running rig


def test_crc_is_ccitt_false() -> None:
    from sim.bridge import crc16

    assert crc16(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE


def test_bridge_frame_layout() -> None:
    import numpy as np

    from sim.bridge import FRAME_LEN, FRAME_LEN_EXTRAS, FrameError, encode_frame

    counts = np.arange(19) * 200 + 7
    frame = encode_frame(2**32 + 5, 123456789, counts)
    assert len(frame) == FRAME_LEN == 56
    assert frame[:4] == b"\xa5\x5a\x01\x00"
    assert struct.unpack_from("<IQ", frame, 4) == (5, 123456789)  # seq wraps at 2^32
    assert struct.unpack_from("<19H", frame, 16) == tuple(int(c) for c in counts)
    frames, bad, rest = decode_bridge(b"\x00\xa5junk" + frame + frame[:10])
    assert bad == 0 and frames == [(5, 123456789, tuple(int(c) for c in counts))] and rest == frame[:10]
    extra = encode_frame(1, 2, counts, (2100, 2048, 2600))
    assert len(extra) == FRAME_LEN_EXTRAS and extra[3] == 1
    assert decode_bridge(extra)[0][0][0] == 1
    with pytest.raises(FrameError, match=r"0\.\.4095"):
        encode_frame(0, 0, np.full(19, 4096))
    with pytest.raises(FrameError, match="shape"):
        encode_frame(0, 0, np.zeros(18, dtype=int))


def test_bridge_faults_have_the_configured_rates() -> None:
    from types import SimpleNamespace

    import numpy as np

    from sim.bridge import BioTacBridge, BridgeFaults

    br = BioTacBridge(faults=BridgeFaults(crc_prob=0.1, drop_prob=0.05, garbage_prob=0.1), seed=3)
    data = b""
    for k in range(2000):
        sample = SimpleNamespace(seq=k, t_device_s=3.2 + 0.01 * k, t_true_s=0.01 * k, counts=np.full(19, 2000), force_n=1.5)
        data += br.encode(sample)
    frames, bad, _ = decode_bridge(data)
    assert bad == br.frames_corrupted
    assert br.frames_dropped / 2000 == pytest.approx(0.05, abs=0.015)
    assert bad / 2000 == pytest.approx(0.1 * 0.95, abs=0.025)
    assert len(frames) == 2000 - br.frames_dropped - br.frames_corrupted  # garbage never costs a frame
    missing = set(range(2000)) - {f[0] for f in frames}  # the reader sees them as seq gaps
    assert len(missing) == br.frames_dropped + br.frames_corrupted


def test_camera_stream_server_sends_whole_frames() -> None:
    import numpy as np

    from sim.camstream import HEADER_BYTES, CameraStreamServer

    assert HEADER_BYTES == 32
    srv = CameraStreamServer(max_queued_frames=2)
    try:
        img = (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64)
        srv.send_frame(0, 1.0, img)  # no client: discarded
        assert srv.frames_discarded == 1
        sock = socket.create_connection((srv.host, srv.port), timeout=2)
        for _ in range(50):
            srv.poll()
            if srv.connected:
                break
            time.sleep(0.01)
        assert srv.connected
        for i in range(1, 4):
            srv.send_frame(i, 1.0 + i / 30, img)
        got = b""
        while len(got) < 3 * (32 + img.size):
            got += sock.recv(1 << 16)
        for k in range(3):
            off = k * (32 + img.size)
            magic, idx, _t, n, w, h, res = struct.unpack_from("<4sIdIHHQ", got, off)
            assert (magic, idx, n, w, h, res) == (b"HFRM", k + 1, img.size, 64, 48, 0)
            assert got[off + 32 : off + 32 + n] == img.tobytes()
        sock.close()
        for _ in range(50):
            srv.poll()
            if not srv.connected:
                break
            time.sleep(0.01)
        assert not srv.connected  # noticed the client leaving
    finally:
        srv.close()


def test_fault_specs() -> None:
    from sim.serve import ServeError, parse_fault

    assert parse_fault("gantry.alarm=1@5").code == 1
    f = parse_fault("biotac.disconnect=3:1.5")
    assert (f.at_s, f.duration_s) == (3.0, 1.5)
    assert parse_fault("camera.drop=0.25").prob == 0.25
    assert parse_fault("gantry.disconnect=2").duration_s is None
    for bad, match in [("gantry", "DEVICE.KIND"), ("laser.drop=1", "unknown device"), ("camera.crc=0.1", "unknown kind"),
                       ("biotac.crc=1.5", "0..1"), ("gantry.alarm=12@1", "1..9"), ("gantry.disconnect=-1", ">= 0")]:
        with pytest.raises(ServeError, match=match):
            parse_fault(bad)


def test_real_time_lock_and_slow_physics_warning(caplog) -> None:
    import logging
    import threading

    from sim.serve import ServeConfig, VirtualRig

    rig = VirtualRig(ServeConfig(scene="acrylic_shapes", camera=False, control_port=-1))
    try:
        threading.Timer(1.3, rig.stop).start()
        rig.serve_forever(install_signals=False, rtf_window_s=0.5)
        assert rig.rtf == pytest.approx(1.0, abs=0.06)  # simulated time follows the wall clock
        step = rig.world.step

        def slow_step(x: float, y: float) -> None:  # physics at under half real time
            time.sleep(0.0025)
            step(x, y)

        rig.world.step = slow_step  # type: ignore[method-assign,assignment]
        threading.Timer(1.3, rig.stop).start()
        with caplog.at_level(logging.WARNING, logger="sim.serve"):
            rig.serve_forever(install_signals=False, rtf_window_s=0.5)
        assert rig.rtf < 0.5
        assert "physics cannot keep up" in caplog.text and "real-time factor" in caplog.text
    finally:
        rig.close()


def test_bridge_clock_keeps_wall_time_when_the_physics_falls_behind() -> None:
    """A BioTac's crystal keeps real time whatever the host does. With the physics slowed to
    under half real time, the bridge's stamps still advance with the receive times (slope 1);
    stamped in simulated time they would advance at the physics's pace (under 0.5), which the
    alignment reads as a clock drifting by half a million ppm."""
    import threading

    from sim.serve import ServeConfig, VirtualRig

    rig = VirtualRig(ServeConfig(scene="acrylic_shapes", camera=False, control_port=-1))
    step = rig.world.step

    def slow_step(x: float, y: float) -> None:
        time.sleep(0.0025)
        step(x, y)

    rig.world.step = slow_step  # type: ignore[method-assign,assignment]
    tap = BridgeTap(rig.biotac_port.path)
    try:
        time.sleep(0.2)
        threading.Timer(3.0, rig.stop).start()
        rig.serve_forever(install_signals=False, rtf_window_s=0.5)
    finally:
        tap.stop()
        rig.close()
    got = [(t, t_us) for t, _, t_us in tap.frames]
    assert rig.rtf < 0.5
    t_recv = np.array([g[0] for g in got])
    stamp = 1e-6 * np.array([g[1] for g in got])
    late = t_recv > t_recv[0] + 1.0  # after the lead's half-second window has filled
    assert late.sum() > 30
    slope = np.polyfit(t_recv[late], stamp[late], 1)[0]
    assert slope == pytest.approx(1.0, abs=0.05), slope
    assert rig.status()["device_clock_lead_s"] > 0.3


# ------------------------------------------------------------------------------------------------
# the running virtual rig


class VirtualRigClient:
    def __init__(self, proc: subprocess.Popen, info: dict):
        self.proc = proc
        self.info = info
        self.gantry = serial.Serial(info["gantry"], 115200, timeout=0.05)
        host, port = info["control"].removeprefix("tcp://").split(":")
        self.ctl = socket.create_connection((host, int(port)), timeout=5)
        self.ctl_buf = b""
        self.lines: list[str] = []
        self.buf = b""
        self.wco = (math.nan, math.nan)
        assert "Grbl 1.1h ['$' for help]" in self.wait_for(lambda ln: ln.startswith("Grbl"), 5.0)
        self.home()

    def home(self) -> None:
        """After a port open (a DTR reset: MPos 0 wherever the carriage is): buffer state in the
        reports ($10=3, the virtual rig has the stock $10=1), then $H finds the carriage."""
        assert self.command("$10=3")[-1] == "ok"
        assert self.command("$H", timeout=15.0)[-1] == "ok"

    # gantry ----------------------------------------------------------------------------------
    def _read_some(self) -> list[str]:
        self.buf += self.gantry.read(self.gantry.in_waiting or 1)
        *done, self.buf = self.buf.split(b"\r\n")
        return [d.decode("latin-1") for d in done]

    def read_lines(self, duration: float = 0.05) -> list[str]:
        end = time.monotonic() + duration
        out = []
        while time.monotonic() < end:
            out += self._read_some()
        return out

    def wait_for(self, pred, timeout: float = 3.0) -> list[str]:
        end = time.monotonic() + timeout
        got: list[str] = []
        while time.monotonic() < end:
            got += self._read_some()
            if any(pred(line) for line in got):
                return got
        raise AssertionError(f"timed out; received {got}")

    def command(self, line: str, timeout: float = 3.0) -> list[str]:
        self.gantry.write(line.encode() + b"\n")
        return self.wait_for(lambda ln: ln == "ok" or ln.startswith("error:"), timeout)

    def status(self) -> dict:
        self.gantry.write(b"?")
        lines = self.wait_for(lambda ln: ln.startswith("<"), 2.0)
        m = STATUS_RE.match([ln for ln in lines if ln.startswith("<")][-1])
        assert m, lines
        d = m.groupdict()
        if d["wx"] is not None:
            self.wco = (float(d["wx"]), float(d["wy"]))
        # as a host does: the scene (work) frame is WPos = MPos - WCO
        x, y = float(d["x"]) - self.wco[0], float(d["y"]) - self.wco[1]
        return {"state": d["state"], "x": round(x, 3), "y": round(y, 3), "mx": float(d["x"]), "my": float(d["y"]),
                "f": float(d["f"]), "bf": int(d["bf"]), "rx": int(d["rx"])}

    def wait_idle(self, timeout: float = 5.0) -> dict:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            s = self.status()
            if s["state"] == "Idle":
                return s
            time.sleep(0.03)
        raise AssertionError("the gantry did not come to rest")

    def reset(self) -> None:
        """Soft reset (GRBL keeps its position), unlock, move to the workspace centre."""
        self.gantry.write(b"\x18")
        self.wait_for(lambda ln: ln.startswith("Grbl"))
        self.read_lines(0.05)
        assert self.command("$X")[-1] == "ok"
        assert self.command("$J=G90X72.5Y72.5F7200")[-1] == "ok"
        self.wait_idle()

    # control ---------------------------------------------------------------------------------
    def control(self, line: str) -> dict:
        self.ctl.sendall(line.encode() + b"\n")
        while b"\n" not in self.ctl_buf:
            self.ctl_buf += self.ctl.recv(65536)
        reply, _, self.ctl_buf = self.ctl_buf.partition(b"\n")
        return json.loads(reply)


def read_json_line(proc: subprocess.Popen, timeout: float) -> dict:
    assert proc.stdout is not None
    end = time.monotonic() + timeout
    buf = b""
    while time.monotonic() < end:
        r, _, _ = select.select([proc.stdout], [], [], 0.1)
        if r:
            ch = os.read(proc.stdout.fileno(), 1)
            if not ch:
                break
            buf += ch
            if ch == b"\n":
                return json.loads(buf)
    raise AssertionError(f"no JSON line from hapctl sim serve within {timeout} s (got {buf!r}); stderr: {proc.stderr.read() if proc.poll() is not None and proc.stderr else ''}")


@pytest.fixture(scope="module")
def vrig():
    proc = subprocess.Popen(
        [HAPCTL, "sim", "serve", "--scene", "acrylic_shapes", "--seed", "1", "--no-homing-lock", "--boot-s", "0.2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    try:
        info = read_json_line(proc, 90.0)
        assert set(info) >= {"gantry", "biotac", "camera"}
        assert info["gantry"].startswith("/dev/pts/") and info["biotac"].startswith("/dev/pts/")
        assert re.fullmatch(r"tcp://127\.0\.0\.1:\d+", info["camera"])
        client = VirtualRigClient(proc, info)
        yield client
        client.gantry.close()
        client.ctl.close()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                code = proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                raise
            assert code == 0, proc.stderr.read() if proc.stderr else ""


def test_status_reports_and_settings(vrig: VirtualRigClient) -> None:
    vrig.reset()
    s = vrig.status()
    assert (s["state"], s["x"], s["y"], s["bf"], s["rx"]) == ("Idle", 72.5, 72.5, 15, 128)
    assert vrig.wco == (-7.5, -7.5) and (s["mx"], s["my"]) == (65.0, 65.0)  # machine zero at the workspace corner
    assert "[OPT:VZL,15,128]" in vrig.command("$I")  # L: --no-homing-lock
    out = vrig.command("$$")
    settings = dict(line.split("=", 1) for line in out if line.startswith("$"))
    assert settings["$110"] == "7200.000" and settings["$120"] == "500.000"
    assert settings["$130"] == settings["$131"] == "130.000"  # acrylic_shapes: workspace 7.5..137.5
    assert settings["$20"] == "1"


def test_jog_moves_mpos_at_the_limited_speed(vrig: VirtualRigClient) -> None:
    vrig.reset()
    vrig.command("$J=G90X12.5Y12.5F7200")
    vrig.wait_idle()
    # A diagonal asking for 333 mm/s: each axis may run at $110/$111 = 120 mm/s.
    assert vrig.command("$J=G90X132.5Y132.5F20000")[-1] == "ok"
    samples = []
    for _ in range(200):
        s = vrig.status()
        t = vrig.control("status")["t_sim_s"]  # simulated time: robust to a loaded machine
        samples.append((t, s["x"], s["y"], s["f"], s["state"]))
        if s["state"] == "Idle":
            break
    top = round(120 * math.sqrt(2) * 60)  # the reported feed along the diagonal
    cruise = [(t, x, y) for t, x, y, f, _ in samples if f == top]
    assert len(cruise) >= 3, samples
    (t0, x0, y0), (t1, x1, y1) = cruise[0], cruise[-1]
    assert (x1 - x0) / (t1 - t0) == pytest.approx(120.0, rel=0.03)
    assert (y1 - y0) / (t1 - t0) == pytest.approx(120.0, rel=0.03)
    assert max(f for *_, f, _ in samples) == top
    s = vrig.wait_idle()
    assert (s["x"], s["y"]) == (132.5, 132.5)


def test_jog_cancel_stops_within_the_deceleration_distance(vrig: VirtualRigClient) -> None:
    vrig.reset()
    vrig.command("$J=G90X10F7200")
    for _ in range(6):
        vrig.command("$J=G91Y5F7200")  # queued behind: must be flushed by the cancel
    while vrig.status()["f"] < 7200:
        time.sleep(0.01)
    vrig.gantry.write(b"\x85")
    during = []
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        s = vrig.status()
        during.append(s)
        if s["state"] == "Idle":
            break
    final = during[-1]
    assert final["state"] == "Idle" and final["bf"] == 15
    assert final["y"] == 72.5  # the queued jogs never ran
    decel = [s for s in during if s["state"] == "Jog" and 5 < s["f"] < 7000]
    assert decel, during
    for s in decel:
        v = s["f"] / 60.0
        # From a report at speed v the carriage stops exactly v^2 / 2a further on; each of the
        # two reports is rounded to the step grid, so their difference is off by up to a step.
        assert s["x"] - final["x"] == pytest.approx(v * v / (2 * ACCEL), abs=0.02 + STEP_MM)
    assert vrig.command("$J=G91X1F1000")[-1] == "ok"  # jogging works again
    vrig.wait_idle()


@pytest.mark.parametrize("jog", ["$J=X150F1000", "$J=G91Y-70F1000", "$J=G90X5Y50F1000", "$J=Z2F100"])
def test_soft_limits_refuse_out_of_range_jogs(vrig: VirtualRigClient, jog: str) -> None:
    vrig.reset()
    assert vrig.command(jog)[-1] == "error:15"
    time.sleep(0.05)
    s = vrig.status()
    assert (s["state"], s["x"], s["y"]) == ("Idle", 72.5, 72.5)


def test_receive_buffer_overrun_over_the_pty(vrig: VirtualRigClient) -> None:
    vrig.reset()
    lost0 = vrig.control("status")["gantry"]["rx_lost_bytes"]
    for i in range(16):  # fills the 15 planner blocks: the controller stops reading
        vrig.gantry.write(f"G1X{73 + i}F30\n".encode())
    vrig.read_lines(0.3)
    assert vrig.status()["bf"] == 0
    vrig.gantry.write(b"G1X90Y72.5F30\n" * 20)  # 280 bytes into 128 free
    time.sleep(0.3)  # 115200 baud: ~25 ms on the wire
    s = vrig.status()
    assert s["rx"] == 0  # '?' is real-time: answered with the buffer full
    lost = vrig.control("status")["gantry"]["rx_lost_bytes"] - lost0
    assert lost == 280 - 128
    vrig.reset()


def test_bridge_frames_decode_with_crc(vrig: VirtualRigClient) -> None:
    lead0 = vrig.control("status")["device_clock_lead_s"]
    with serial.Serial(vrig.info["biotac"], 115200, timeout=0.1) as port:
        t_end = time.monotonic() + 1.0
        data = b""
        while time.monotonic() < t_end:
            data += port.read(4096)
    lead1 = vrig.control("status")["device_clock_lead_s"]
    frames, bad, _ = decode_bridge(data)
    assert bad == 0
    assert len(frames) > 40
    seqs = [f[0] for f in frames]
    assert all(b - a == 1 for a, b in itertools.pairwise(seqs))
    dts = [b[1] - a[1] for a, b in itertools.pairwise(frames)]
    assert all(d > 0 for d in dts)  # monotone, whatever the physics did
    if lead0 == lead1:  # the physics kept up: 100 Hz on the bridge's clock (40 ppm fast); when it
        # fell behind meanwhile, the clock kept wall time instead (sim.clocks.WallLead; tested above)
        assert all(abs(d - 10000) <= 2 for d in dts)
    assert all(0 <= c <= 4095 for f in frames for c in f[2])


def test_camera_stream_delivers_frames(vrig: VirtualRigClient) -> None:
    host, port = vrig.info["camera"].removeprefix("tcp://").split(":")
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        frames: list[tuple[int, float, int, int, bytes]] = []
        buf = b""
        while len(frames) < 4:
            while len(buf) < 32:
                buf += sock.recv(1 << 20)
            magic, idx, t_dev, n, w, h, reserved = struct.unpack_from("<4sIdIHHQ", buf)
            assert (magic, reserved, n) == (b"HFRM", 0, w * h)
            while len(buf) < 32 + n:
                buf += sock.recv(1 << 20)
            frames.append((idx, t_dev, w, h, buf[32 : 32 + n]))
            buf = buf[32 + n :]
    assert all((w, h) == (1280, 720) for _, _, w, h, _ in frames)
    idx = [f[0] for f in frames]
    assert idx == sorted(idx) and len(set(idx)) == len(idx)
    for (i0, t0, *_), (i1, t1, *_) in itertools.pairwise(frames):
        assert (t1 - t0) == pytest.approx((i1 - i0) / 30.0, abs=0.003)  # camera clock, 30 Hz
    img = frames[-1][4]
    assert len(set(img[:: 997])) > 10  # an image, not a blank
    # The disconnect fault closes the client's connection; later the camera is back.
    assert vrig.control("disconnect camera 0.3")["ok"]
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        pass
    time.sleep(0.6)
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        assert len(sock.recv(32)) > 0


def test_faults_through_the_control_interface(vrig: VirtualRigClient) -> None:
    vrig.reset()
    # lost replies
    assert vrig.control("fault gantry.drop_reply=1")["ok"]
    vrig.gantry.write(b"G21\n")
    assert not any(ln == "ok" for ln in vrig.read_lines(0.3))
    assert vrig.control("clear")["ok"]
    assert vrig.command("G21") == ["ok"]
    # garbage on the line before the replies
    assert vrig.control("fault gantry.garbage=1")["ok"]
    try:
        vrig.gantry.write(b"G21\n")
        out = vrig.wait_for(lambda ln: ln.endswith("ok"))
    finally:
        vrig.control("clear")
    assert out[-1] != "ok" and len(out[-1]) > 2
    # CRC errors on the bridge
    assert vrig.control("fault biotac.crc=0.5")["ok"]
    with serial.Serial(vrig.info["biotac"], 115200, timeout=0.1) as port:
        data = b""
        t_end = time.monotonic() + 0.6
        while time.monotonic() < t_end:
            data += port.read(4096)
    vrig.control("clear")
    frames, bad, _ = decode_bridge(data)
    assert bad > 5 and len(frames) > 5
    # an alarm: ALARM:1 waits for a reset
    assert vrig.control("alarm 1")["ok"]
    assert "ALARM:1" in vrig.wait_for(lambda ln: ln == "[MSG:Reset to continue]")
    vrig.reset()
    assert vrig.control("fault nonsense")["ok"] is False


def test_truth_log_holds_every_frame_with_where_the_carriage_was(tmp_path) -> None:
    """`--truth`: one row per BioTac sample, keyed by the seq its frame carries, with the
    carriage's true position; a 20 mm jog shows in the rows as it happens in the world."""
    import threading

    from hapctl.study.diagnostics import read_truth
    from sim.serve import TRUTH_HEADER, ServeConfig, VirtualRig

    path = tmp_path / "truth.csv"
    rig = VirtualRig(ServeConfig(scene="acrylic_shapes", camera=False, control_port=-1, homing_lock=False,
                                 boot_s=0.0, truth_path=str(path)))
    x0, y0 = rig.world.carriage_mm()
    tap = BridgeTap(rig.biotac_port.path)
    try:
        time.sleep(0.2)
        rig.grbl.receive(b"$J=G91 X20 F2400\n")  # 40 mm/s: half a second and the ramps
        threading.Timer(1.5, rig.stop).start()
        rig.serve_forever(install_signals=False, rtf_window_s=0.5)
        x1, y1 = rig.world.carriage_mm()
    finally:
        tap.stop()
        rig.close()
    got = [seq for _, seq, _ in tap.frames]
    assert path.read_text().splitlines()[0] == ",".join(TRUTH_HEADER)
    t = read_truth(path)
    n = len(t["seq"])
    assert n > 100 and np.all(np.diff(t["seq"]) == 1)  # every sample, sent or not
    assert np.allclose(np.diff(t["t_sim_s"]), 0.01, atol=1e-6)  # 100 Hz of simulated time
    assert len(got) > 50 and set(got) <= set(t["seq"].tolist())  # every frame has its row
    # the jog begins with the first step: 0.025 mm at 500 mm/s^2 by the end of the first window
    assert t["x_mm"][0] == pytest.approx(x0 + 0.025, abs=1e-3) and t["y_mm"][0] == pytest.approx(y0, abs=1e-3)
    assert x1 == pytest.approx(x0 + 20.0, abs=0.05) and y1 == pytest.approx(y0, abs=1e-6)  # the jog ended in time
    assert t["x_mm"][-1] == pytest.approx(x1, abs=1e-3) and np.all(np.abs(t["y_mm"] - y0) < 1e-3)
    assert np.all(np.diff(t["x_mm"]) >= -1e-6) and np.max(np.diff(t["x_mm"])) == pytest.approx(0.4, abs=0.01)


def test_truth_log_bad_path_is_one_line_error(tmp_path, capsys) -> None:
    from hapctl.cli import main

    assert main(["sim", "serve", "--scene", "leaf", "--truth", str(tmp_path / "no" / "dir" / "t.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "truth log" in err


def test_bad_options_are_one_line_errors(capsys) -> None:
    from hapctl.cli import main

    assert main(["sim", "serve", "--scene", "acrylic_shapes", "--fault", "gantry.melt=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "melt" in err
    assert main(["sim", "serve", "--scene", "no_such_scene"]) == 2
    assert "no_such_scene" in capsys.readouterr().err
    assert main(["sim", "serve", "--scene", "leaf", "--fault", "biotac.crc=2"]) == 2
    assert "0..1" in capsys.readouterr().err


def test_rig_drivers_run_unmodified(vrig: VirtualRigClient) -> None:
    """rig's GRBL driver, BioTac reader and camera client against the virtual rig."""
    import numpy as np

    import rig.grbl as rig_grbl
    from rig.biotac import BiotacReader
    from rig.camera import Camera

    vrig.gantry.close()  # one client per port
    try:
        g = rig_grbl.Grbl.open(vrig.info["gantry"])
        try:
            # inferred from $$, $I, WCO; 0.05 mm inside the soft limits
            assert g.limits.workspace_mm == pytest.approx((7.55, 7.55, 137.45, 137.45))
            assert g.limits.vmax_mm_s == (120.0, 120.0) and g.limits.amax_mm_s2 == (500.0, 500.0)
            assert not g.position_known  # the port open reset the board
            g.home()
            assert g.position_mm() == pytest.approx((7.5, 7.5))  # the switches: machine zero
            g.move_to(72.5, 72.5, 6000)
            g.wait(10)
            g.drain_status()
            x0, y0 = g.position_mm()
            t = np.linspace(0.0, 1.5, 151)
            x, y = x0 + 15 * np.sin(2 * np.pi * t / 1.5), y0 + 8 * np.sin(4 * np.pi * t / 1.5)
            g.follow(t, x, y)
            end = time.monotonic() + 10
            while g.busy() and time.monotonic() < end:
                time.sleep(0.05)
            assert not g.busy()
            status = g.drain_status()
            assert len(status) > 10 and g.drain_commands()
            for st in status[::5]:  # reported positions lie on the planned curve
                assert np.min(np.hypot(x - st.x_mm, y - st.y_mm)) < 1.0
        finally:
            g.close()
        reader = BiotacReader.open(vrig.info["biotac"])
        try:
            time.sleep(0.5)
            frames = reader.drain()
            assert len(frames) > 20 and all(f.counts.shape == (19,) for f in frames)
        finally:
            reader.close()
        cam = Camera(vrig.info["camera"])
        try:
            frame = cam.read(timeout_s=5.0)
            assert (frame.width, frame.height) == (1280, 720)
        finally:
            cam.close()
    finally:
        vrig.gantry = serial.Serial(vrig.info["gantry"], 115200, timeout=0.05)
        vrig.buf = b""
        vrig.wait_for(lambda ln: ln.startswith("Grbl"), 5.0)  # opening resets the board
        vrig.home()


def test_disconnect_and_reconnect(vrig: VirtualRigClient) -> None:
    """Last: the gantry port vanishes and comes back on a new path."""
    assert vrig.control("disconnect gantry 0.5")["ok"]
    with pytest.raises(serial.SerialException):
        for _ in range(50):
            vrig.gantry.read(1)
            vrig.gantry.write(b"?")
            time.sleep(0.01)
    events = [read_json_line(vrig.proc, 5.0)]
    while "reconnect" not in [e["event"] for e in events if "gantry" in e]:
        events.append(read_json_line(vrig.proc, 5.0))
    gantry_events = [e for e in events if "gantry" in e]  # (earlier tests' camera events too)
    assert gantry_events[0] == {"event": "disconnect", "gantry": vrig.info["gantry"]}
    event = gantry_events[1]
    assert event["event"] == "reconnect" and event["gantry"].startswith("/dev/pts/")
    assert vrig.control("status")["gantry"]["path"] == event["gantry"]
    vrig.gantry.close()
    vrig.gantry = serial.Serial(event["gantry"], 115200, timeout=0.05)
    vrig.buf = b""
    vrig.wait_for(lambda ln: ln.startswith("Grbl"), 5.0)  # opening resets the board
    assert math.isfinite(vrig.status()["x"])
