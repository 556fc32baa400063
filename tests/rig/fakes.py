"""Fault-injecting fake devices on REAL pseudo-terminals (and a TCP socket for the camera).

`FakeGrbl` stays for what the firmware-true emulator (`sim.grbl`; tests/rig/emulated.py, in
memory or on a pty; `hapctl sim serve`) cannot be made to do, faults that break the protocol
itself: another firmware's banner, a garbage line, an ok that never comes, status reports that
stop while the rest talks. Everything else the driver's tests run on the emulator
(tests/rig/test_grbl_device.py, test_grbl_on_emulator.py, tests/core/test_conformance.py,
tests/rig/test_virtual_rig.py).

Each fake is a thread on the master end of an `os.openpty()` pair playing the device; the
driver under test opens the slave path with pyserial exactly as it would open /dev/ttyACM0.
The fakes log what they received (real-time bytes with times, lines) so that fault tests can
assert the machine was stopped (jog cancel, and no feed hold).
"""

from __future__ import annotations

import math
import os
import re
import select
import socket
import struct
import threading
import time
import tty

import numpy as np

from rig import biotac

BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
TRAVEL_MM = (200.0, 200.0)

SETTINGS = {
    0: "10", 1: "25", 2: "0", 3: "0", 4: "0", 5: "0", 6: "0", 10: "3", 11: "0.010",
    12: "0.002", 13: "0", 20: "1", 21: "0", 22: "1", 23: "3", 24: "25.000",
    25: "500.000", 26: "250", 27: "1.000", 30: "1000", 31: "0", 32: "0", 100: "40.000",
    101: "40.000", 102: "188.976", 110: "7200.000", 111: "7200.000", 112: "500.000",
    120: "500.000", 121: "500.000", 122: "50.000", 130: f"{TRAVEL_MM[0]:.3f}",
    131: f"{TRAVEL_MM[1]:.3f}", 132: "100.000",
}


class FakeGrbl:
    """A GRBL 1.1 look-alike that breaks the protocol on request: line protocol, character-
    counted 128-byte receive buffer, 15-block planner, constant-feed motion (no acceleration),
    soft limits over [0, 200] mm (homing towards -X -Y, `Z` in [OPT:]), real-time bytes; `$H`
    leaves it where it is (10, 10). Faults: `banner` (another firmware), and set before or
    during a test `garbage_on_jog`, `drop_ok_on_jog` (the n-th jog), `freeze_status`,
    `drop_status_replies` (ignore that many `?`, as a reset or a garbled byte would)."""

    def __init__(self, *, banner: bytes = BANNER) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tty.setraw(self.master)
        self.port = os.ttyname(self.slave)
        self.settings = dict(SETTINGS)
        self.rx_size = 128
        self.pos = [10.0, 10.0, 0.0]  # machine = work coordinates
        self.blocks: list[tuple[float, float, float]] = []  # x, y, feed mm/min
        self.state = "Idle"
        self.rx = bytearray()
        self.received: list[tuple[float, str]] = []
        self.realtime: list[tuple[float, bytes]] = []
        self.n_jogs = 0
        self.n_status = 0
        self.first_report = True
        self.homing_until = math.nan
        self.feed_now = 0.0
        # faults
        self.drop_ok_on_jog: int | None = None
        self.garbage_on_jog: int | None = None
        self.freeze_status = False
        self.drop_status_replies = 0
        self.query_times: list[float] = []  # when each `?` arrived
        self._out = bytearray()
        self._lock = threading.Lock()
        self._stop = False
        self._t = time.monotonic()
        self.banner = banner
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self._send(banner)

    # -- helpers for tests --------------------------------------------------------------
    def stopped(self) -> bool:
        with self._lock:
            return not self.blocks and self.state in ("Idle", "Hold", "Alarm")

    def realtime_bytes(self) -> bytes:
        return b"".join(b for _, b in self.realtime)

    def saw_cancel_without_hold(self) -> bool:
        """A jog cancel was sent and no feed hold (which would leave GRBL suspended)."""
        rt = self.realtime_bytes().replace(b"?", b"")
        return b"\x85" in rt and b"!" not in rt

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    # -- device loop -------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        with self._lock:
            self._out.extend(data)

    def _run(self) -> None:
        while not self._stop:
            try:
                r, _, _ = select.select([self.master], [], [], 0.002)
            except (OSError, ValueError):
                return
            now = time.monotonic()
            if r:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b""
                for b in data:
                    self._byte(bytes([b]), now)
            with self._lock:
                self._step(now)
                self._execute_lines(now)
                out, self._out = bytes(self._out), bytearray()
            if out:
                try:
                    os.write(self.master, out)
                except OSError:
                    pass

    def _byte(self, b: bytes, now: float) -> None:
        if b in (b"?", b"!", b"~", b"\x18", b"\x85"):
            self.realtime.append((now, b))
            with self._lock:
                if b == b"?":
                    self.query_times.append(now)
                    if self.drop_status_replies > 0:
                        self.drop_status_replies -= 1
                    elif not self.freeze_status and self.state != "Home":
                        self._out.extend(self._status().encode() + b"\r\n")
                elif b in (b"\x85", b"!"):
                    if self.state == "Jog":
                        self.blocks.clear()
                        self.state = "Idle"
                    elif b == b"!" and self.state == "Idle":
                        self.state = "Hold"
                elif b == b"~":
                    if self.state == "Hold":
                        self.state = "Idle"
                elif b == b"\x18":
                    if self.state == "Jog":
                        self._out.extend(b"ALARM:3\r\n")
                        self.state = "Alarm"
                    elif self.state != "Alarm":
                        self.state = "Idle"
                    self.blocks.clear()
                    self.rx.clear()
                    self.first_report = True
                    self._out.extend(self.banner)
            return
        if len(self.rx) < self.rx_size - 1:
            self.rx.extend(b)

    def _status(self) -> str:
        self.n_status += 1
        head = "Hold:0" if self.state == "Hold" else self.state
        fields = [head, f"MPos:{self.pos[0]:.3f},{self.pos[1]:.3f},{self.pos[2]:.3f}",
                  f"Bf:{15 - len(self.blocks)},{self.rx_size - 1 - len(self.rx)}", f"FS:{self.feed_now:.0f},0"]
        if self.first_report or self.n_status % 10 == 0:
            fields.append("WCO:0.000,0.000,0.000")
            self.first_report = False
        return "<" + "|".join(fields) + ">"

    def _step(self, now: float) -> None:
        dt = now - self._t
        self._t = now
        if self.state == "Home":
            if now >= self.homing_until:
                self.state = "Idle"
                self._out.extend(b"ok\r\n")
            return
        if self.state != "Jog":
            self.feed_now = 0.0
            return
        while dt > 0 and self.blocks:
            tx, ty, feed = self.blocks[0]
            v = feed / 60.0
            dx, dy = tx - self.pos[0], ty - self.pos[1]
            d = math.hypot(dx, dy)
            step = v * dt
            self.feed_now = feed
            if step >= d:
                self.pos[0], self.pos[1] = tx, ty
                dt -= d / v if v > 0 else dt
                self.blocks.pop(0)
            else:
                self.pos[0] += dx / d * step
                self.pos[1] += dy / d * step
                dt = 0
        if not self.blocks:
            self.state = "Idle"

    def _execute_lines(self, now: float) -> None:
        while self.state != "Home":
            i = self.rx.find(b"\n")
            if i < 0:
                return
            line = bytes(self.rx[:i]).decode("ascii", "replace").strip().upper()
            if line.startswith("$J=") and len(self.blocks) >= 15:
                return  # planner full: the line waits in the receive buffer
            del self.rx[: i + 1]
            self.received.append((now, line))
            reply = self._line(line, now)
            if reply is not None:
                self._out.extend(reply.encode() + b"\r\n")

    def _line(self, line: str, now: float) -> str | None:
        if line == "":
            return "ok"
        if line == "$$":
            return "".join(f"${k}={v}\r\n" for k, v in self.settings.items()) + "ok"
        if line == "$I":
            return "[VER:1.1h.20190825:]\r\n[OPT:VZ,15,128]\r\nok"
        if line == "$H":
            self.state = "Home"
            self.homing_until = now + 0.2
            return None  # ok when homing completes
        m = re.fullmatch(r"\$(\d+)=(.*)", line)
        if m:
            if self.state not in ("Idle", "Alarm"):
                return "error:8"
            self.settings[int(m.group(1))] = m.group(2)
            return "ok"
        if line.startswith("$J="):
            return self._jog(line[3:])
        return "error:3" if line.startswith("$") else "error:20"

    def _jog(self, body: str) -> str | None:
        self.n_jogs += 1
        if self.state not in ("Idle", "Jog"):
            return "error:8"
        words = dict(re.findall(r"([A-Z])([-+]?[0-9.]+)", body))
        if "F" not in words:
            return "error:22"
        incremental = "91" in re.findall(r"G(\d+)", body)
        tx, ty = self.pos[0], self.pos[1]
        if "X" in words:
            tx = tx + float(words["X"]) if incremental else float(words["X"])
        if "Y" in words:
            ty = ty + float(words["Y"]) if incremental else float(words["Y"])
        if not (0.0 <= tx <= TRAVEL_MM[0] and 0.0 <= ty <= TRAVEL_MM[1]):
            return "error:15"
        self.blocks.append((tx, ty, float(words["F"])))
        self.state = "Jog"
        if self.garbage_on_jog == self.n_jogs:
            return "ok\r\n\x07\x13%$garbage#\x7f"
        if self.drop_ok_on_jog == self.n_jogs:
            return None
        return "ok"


class FakeBridge:
    """A BioTac bridge on a pty: frames at `rate_hz` with faults on request."""

    def __init__(self, *, rate_hz: float = 100.0, seed: int = 0, extras: bool = False,
                 baseline: float = 2000.0, stuck: int | None = None, saturate: int | None = None) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tty.setraw(self.master)
        self.port = os.ttyname(self.slave)
        self.rate_hz = rate_hz
        self.extras = extras
        self.rng = np.random.default_rng(seed)
        self.base = baseline + 300.0 * self.rng.standard_normal(biotac.N_ELECTRODES)
        self.stuck = stuck
        self.saturate = saturate
        self.seq = 4_294_967_266  # 30 frames before the wrap, so every test crosses it
        self.t0_us = 123_456_789
        self.sent: list[biotac.BridgeFrame] = []  # frames sent intact
        self.n_sent = 0
        self.corrupt_every: int | None = None
        self.garbage_every: int | None = None
        self.skip_every: int | None = None
        self.corrupt_from: int | None = None  # every frame from this one on has a bad CRC
        self.stop_after: int | None = None
        self.disconnect_after: int | None = None
        self.disconnected = False
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def counts(self, k: int) -> np.ndarray:
        c = self.base + 10.0 * self.rng.standard_normal(biotac.N_ELECTRODES)
        if self.stuck is not None:
            c[self.stuck] = 1234.0
        if self.saturate is not None:
            c[self.saturate] = 4095.0
        return np.clip(np.round(c), 0, 4095).astype(np.int64)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        t_next = time.monotonic()
        k = 0
        while not self._stop:
            now = time.monotonic()
            if now < t_next:
                time.sleep(min(t_next - now, 0.005))
                continue
            t_next += period
            if self.disconnected or (self.stop_after is not None and k >= self.stop_after):
                continue
            if self.disconnect_after is not None and k >= self.disconnect_after:
                self.disconnected = True
                os.close(self.master)
                continue
            k += 1
            seq = self.seq % biotac.SEQ_MOD
            self.seq += 1
            if self.skip_every and k % self.skip_every == 0:
                continue  # a lost frame: seq skips
            counts = self.counts(k)
            extras = (100, 2000, 2100) if self.extras else None
            t_us = self.t0_us + int(k * period * 1e6)
            data = bytearray(biotac.encode_frame(seq, t_us, counts, extras))
            bad = (self.corrupt_every and k % self.corrupt_every == 0) or (
                self.corrupt_from is not None and k >= self.corrupt_from)
            if bad:
                data[20] ^= 0x5A
            else:
                self.sent.append(biotac.BridgeFrame(seq, t_us * 1e-6, math.nan, counts, extras, seq))
            if self.garbage_every and k % self.garbage_every == 0:
                data = bytearray(b"\x00\xa5\x13garbage\xa5") + data
            try:
                os.write(self.master, bytes(data))
            except OSError:
                return
            self.n_sent += 1

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        for fd in ((self.master,) if not self.disconnected else ()) + (self.slave,):
            try:
                os.close(fd)
            except OSError:
                pass


# --- camera -------------------------------------------------------------------------------


def bed_to_image_homography(width: int = 640, height: int = 480, px_per_mm: float = 2.8) -> np.ndarray:
    """A camera above the bed, slightly tilted: bed mm (y up) -> image px (v down)."""
    A = np.array([[px_per_mm, 0.0, 60.0], [0.0, -px_per_mm, height - 40.0], [0.0, 0.0, 1.0]])
    tilt = np.array([[1.0, 0.02, 0.0], [0.01, 1.0, 0.0], [2e-5, -3e-5, 1.0]])
    H = tilt @ A
    return H / H[2, 2]


def render_tags(
    tags: list[tuple[int, float, float]],
    H_bed_to_img: np.ndarray,
    *,
    size_mm: float = 16.0,
    width: int = 640,
    height: int = 480,
    rng: np.random.Generator | None = None,
    background: int = 170,
) -> np.ndarray:
    """Grey image with tag36h11 tags centred at bed positions (mm), upright (tag top = +y)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    img: np.ndarray = np.full((height, width), background, np.float32)
    for tag_id, x, y in tags:
        S = 100
        quiet = 20
        mark = cv2.aruco.generateImageMarker(d, int(tag_id), S)
        tile = np.full((S + 2 * quiet, S + 2 * quiet), 255, np.uint8)
        tile[quiet:quiet + S, quiet:quiet + S] = mark
        half = size_mm / 2 * (S + 2 * quiet) / S
        bed = np.array([[x - half, y + half], [x + half, y + half], [x + half, y - half], [x - half, y - half]])
        q = np.hstack([bed, np.ones((4, 1))]) @ H_bed_to_img.T
        dst = (q[:, :2] / q[:, 2:3]).astype(np.float32)
        n = S + 2 * quiet
        src = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]], np.float32)
        M = cv2.getPerspectiveTransform(src, dst)
        warped = cv2.warpPerspective(tile.astype(np.float32), M, (width, height), flags=cv2.INTER_LINEAR, borderValue=-1.0)
        mask = cv2.warpPerspective(np.ones_like(tile, np.float32), M, (width, height), flags=cv2.INTER_LINEAR, borderValue=0.0)
        img = img * (1 - mask) + np.where(mask > 0, warped, 0) * mask
    if rng is not None:
        img += rng.normal(0.0, 2.0, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


class FakeCameraServer:
    """The virtual-rig camera stream protocol (tcp://127.0.0.1:PORT): renders the carriage tag
    where `position()` says (plus fixed bed tags) at `fps`, with drops and freezes on request."""

    def __init__(self, position, *, carriage_id: int = 5, bed_tags=((1, 178.0, 20.0), (2, 178.0, 125.0)),
                 fps: float = 30.0, width: int = 640, height: int = 480, offset_mm=(0.0, 0.0),
                 drop_every: int | None = None, seed: int = 0) -> None:
        self.position = position
        self.carriage_id = carriage_id
        self.bed_tags = list(bed_tags)
        self.fps = fps
        self.width, self.height = width, height
        self.offset = offset_mm
        self.H = bed_to_image_homography(width, height)
        self.drop_every = drop_every
        self.freeze: str | None = None  # "stop" or "repeat"
        self.rng = np.random.default_rng(seed)
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.url = f"tcp://127.0.0.1:{self.srv.getsockname()[1]}"
        self.n_sent = 0
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def frame(self) -> np.ndarray:
        x, y = self.position()
        tags = [(self.carriage_id, x + self.offset[0], y + self.offset[1]), *self.bed_tags]
        return render_tags(tags, self.H, width=self.width, height=self.height, rng=self.rng)

    def _run(self) -> None:
        self.srv.settimeout(0.2)
        while not self._stop:  # one client at a time; the next may connect when it leaves
            try:
                conn, _ = self.srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self._serve(conn)

    def _serve(self, conn: socket.socket) -> None:
        t0 = time.monotonic()
        k = 0
        last = None
        while not self._stop:
            t_next = t0 + k / self.fps
            now = time.monotonic()
            if now < t_next:
                time.sleep(t_next - now)
            k += 1
            if self.freeze == "stop":
                continue
            if self.drop_every and k % self.drop_every == 0:
                continue
            img = last if (self.freeze == "repeat" and last is not None) else self.frame()
            last = img
            head = struct.pack("<4sIdIHHQ", b"HFRM", k, 1000.0 + k / self.fps, img.size, img.shape[1], img.shape[0], 0)
            try:
                conn.sendall(head + img.tobytes())
            except OSError:
                return
            self.n_sent += 1
        conn.close()

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        self.srv.close()
