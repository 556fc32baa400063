"""Fault-injecting fake devices on REAL pseudo-terminals (and a TCP socket for the camera).

`FakeGrbl` stays for what the firmware-true emulator (`sim.grbl`, tests/rig/emulated.py, `hapctl
sim serve`) cannot be made to do: faults below the protocol (another firmware's banner, a
silent port, garbage lines, a port that vanishes mid-stream, reports that stop, a reset from
nowhere, a machine built the other way round) on a real pty. Where timing or state matter, the
driver's tests run on the emulator (tests/rig/test_grbl_on_emulator.py,
tests/core/test_conformance.py, tests/rig/test_virtual_rig.py).

Each fake is a thread on the master end of an `os.openpty()` pair playing the device; the
driver under test opens the slave path with pyserial exactly as it would open /dev/ttyACM0.
The fakes log what they received (real-time bytes with times, lines) so that fault tests can
assert the machine was stopped (jog cancel, then feed hold) and nothing overflowed.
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


def _settings(travel: tuple[float, float], rate: float, acc: float, soft: int, homing_dir: int) -> dict[int, str]:
    return {
        0: "10", 1: "25", 2: "0", 3: "0", 4: "0", 5: "0", 6: "0", 10: "1", 11: "0.010",
        12: "0.002", 13: "0", 20: str(soft), 21: "0", 22: "1", 23: str(homing_dir), 24: "25.000",
        25: "500.000", 26: "250", 27: "1.000", 30: "1000", 31: "0", 32: "0", 100: "40.000",
        101: "40.000", 102: "188.976", 110: f"{rate:.3f}", 111: f"{rate:.3f}", 112: "500.000",
        120: f"{acc:.3f}", 121: f"{acc:.3f}", 122: "50.000", 130: f"{travel[0]:.3f}",
        131: f"{travel[1]:.3f}", 132: "100.000",
    }


class FakeGrbl:
    """A GRBL 1.1 look-alike: line protocol, character-counted 128-byte receive buffer,
    15-block planner, constant-feed motion (no acceleration), soft limits, real-time bytes,
    and faults on request (set the attributes before or during a test)."""

    def __init__(
        self,
        *,
        travel: tuple[float, float] = (200.0, 200.0),
        wco: tuple[float, float, float] = (0.0, 0.0, 0.0),
        force_origin: bool = True,
        start: tuple[float, float] = (10.0, 10.0),
        rate_mm_min: float = 7200.0,
        acc_mm_s2: float = 500.0,
        soft_limits: bool = True,
        version: str = "1.1h",
        report_wpos: bool = False,
        report_bf: bool = True,
        alarm_at_start: bool = False,
        silent: bool = False,
        banner: bytes = BANNER,
        opt: str | None = None,
    ) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tty.setraw(self.master)
        self.port = os.ttyname(self.slave)
        self.travel = travel
        self.wco = wco
        self.force_origin = force_origin
        homing_dir = 3 if force_origin else 0
        self.settings = _settings(travel, rate_mm_min, acc_mm_s2, int(soft_limits), homing_dir)
        self.version = version
        self.report_wpos = report_wpos
        self.report_bf = report_bf
        self.silent = silent  # answers nothing at all (wrong device on the port)
        self.rx_size = 128
        self.pos = [start[0] + wco[0], start[1] + wco[1], 0.0]  # machine coordinates
        self.blocks: list[tuple[float, float, float]] = []  # machine x, y, feed mm/min
        self.state = "Alarm" if alarm_at_start else "Idle"
        self.substate: int | None = None
        self.check = False
        self.rx = bytearray()
        self.lines_in: list[str] = []  # complete lines waiting to be executed
        self.received: list[tuple[float, str]] = []
        self.realtime: list[tuple[float, bytes]] = []
        self.overflow = 0
        self.max_rx_used = 0
        self.max_planner = 0
        self.n_jogs = 0
        self.n_status = 0
        self.first_report = True
        self.homing_until = math.nan
        self.feed_now = 0.0
        # faults
        self.drop_ok_on_jog: int | None = None
        self.garbage_on_jog: int | None = None
        self.alarm_on_jog: int | None = None
        self.disconnect_on_jog: int | None = None
        self.error_on_jog: tuple[int, int] | None = None
        self.reset_on_jog: int | None = None
        self.freeze_status = False
        self.home_to_origin = False  # $H leaves the fake where it is (its switches are there)
        self.fault_pos: tuple[float, float] | None = None
        self.queued_at_fault_mm = math.nan
        self.disconnected = False
        self._out = bytearray()
        self._lock = threading.Lock()
        self._stop = False
        self._t = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self.banner = banner
        self.opt = opt if opt is not None else ("VZ" if force_origin else "V")
        if not silent:
            self._send(banner)
            if alarm_at_start:
                self._send(b"[MSG:'$H'|'$X' to unlock]\r\n")

    # -- helpers for tests --------------------------------------------------------------
    @property
    def work_pos(self) -> tuple[float, float]:
        return self.pos[0] - self.wco[0], self.pos[1] - self.wco[1]

    def stopped(self) -> bool:
        with self._lock:
            return not self.blocks and self.state in ("Idle", "Hold", "Alarm")

    def realtime_bytes(self) -> bytes:
        return b"".join(b for _, b in self.realtime)

    def saw_cancel_without_hold(self) -> bool:
        """A jog cancel was sent and no feed hold (which would leave GRBL suspended)."""
        rt = self.realtime_bytes().replace(b"?", b"")
        return b"\x85" in rt and b"!" not in rt

    def jog_lines(self) -> list[str]:
        return [line for _, line in self.received if line.startswith("$J=")]

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def queued_mm(self) -> float:
        """Path length still in the planner (what the machine would still run)."""
        x, y = self.pos[0], self.pos[1]
        total = 0.0
        for tx, ty, _ in self.blocks:
            total += math.hypot(tx - x, ty - y)
            x, y = tx, ty
        return total

    def disconnect(self) -> None:
        """Pull the cable: the master end closes, the host's reads fail with EIO."""
        with self._lock:
            self.disconnected = True
            self.fault_pos = self.work_pos
            try:
                os.close(self.master)
            except OSError:
                pass

    # -- device loop -------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        with self._lock:
            self._out.extend(data)

    def _run(self) -> None:
        while not self._stop:
            if self.disconnected:
                time.sleep(0.005)
                continue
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
            if out and not self.disconnected and not self.silent:
                try:
                    os.write(self.master, out)
                except OSError:
                    pass

    def _byte(self, b: bytes, now: float) -> None:
        if self.silent:
            return
        if b in (b"?", b"!", b"~", b"\x18", b"\x85"):
            self.realtime.append((now, b))
            with self._lock:
                if b == b"?":
                    if not self.freeze_status and self.state != "Home" and not (
                        self.state == "Alarm" and self.substate == -1
                    ):
                        self._out.extend(self._status().encode() + b"\r\n")
                elif b == b"\x85":
                    if self.state == "Jog":
                        self.blocks.clear()
                        self.state = "Idle"
                elif b == b"!":
                    if self.state == "Jog":
                        self.blocks.clear()
                        self.state = "Idle"
                    elif self.state == "Idle":
                        self.state, self.substate = "Hold", 0
                elif b == b"~":
                    if self.state == "Hold":
                        self.state, self.substate = "Idle", None
                elif b == b"\x18":
                    if self.state == "Jog":
                        self._out.extend(b"ALARM:3\r\n")
                        self.state = "Alarm"
                    elif self.state != "Alarm":
                        self.state = "Idle"
                    self.substate = None if self.state != "Alarm" else self.substate
                    if self.substate == -1:
                        self.substate = None
                    self.blocks.clear()
                    self.rx.clear()
                    self.lines_in.clear()
                    self.check = False
                    self.first_report = True
                    self._out.extend(self.banner)
            return
        self.rx.extend(b)
        if len(self.rx) > self.rx_size - 1:
            self.overflow += 1
            del self.rx[-1]
            return
        self.max_rx_used = max(self.max_rx_used, len(self.rx))

    def _status(self) -> str:
        self.n_status += 1
        head = self.state if self.substate is None or self.substate < 0 else f"{self.state}:{self.substate}"
        if self.report_wpos:
            p = self.work_pos
            pos = f"WPos:{p[0]:.3f},{p[1]:.3f},0.000"
        else:
            pos = f"MPos:{self.pos[0]:.3f},{self.pos[1]:.3f},{self.pos[2]:.3f}"
        fields = [head, pos]
        if self.report_bf:
            fields.append(f"Bf:{15 - len(self.blocks)},{self.rx_size - 1 - len(self.rx)}")
        fields.append(f"FS:{self.feed_now:.0f},0")
        if self.first_report or self.n_status % 10 == 0:
            fields.append("WCO:{:.3f},{:.3f},{:.3f}".format(*self.wco))
            self.first_report = False
        return "<" + "|".join(fields) + ">"

    def _step(self, now: float) -> None:
        dt = now - self._t
        self._t = now
        if self.state == "Home":
            if now >= self.homing_until:
                self.state = "Idle"
                if self.home_to_origin:
                    self.pos = [0.0 if self.force_origin else -1.0, 0.0 if self.force_origin else -1.0, 0.0]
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

    def _envelope(self) -> tuple[float, float, float, float]:
        tx, ty = self.travel
        if self.force_origin:
            return 0.0, 0.0, tx, ty
        return -tx, -ty, 0.0, 0.0

    def _execute_lines(self, now: float) -> None:
        while True:
            if self.state == "Home":
                return
            i = self.rx.find(b"\n")
            if i < 0:
                return
            line = bytes(self.rx[:i]).decode("ascii", "replace").strip().upper()
            is_jog = line.startswith("$J=")
            if is_jog and len(self.blocks) >= 15:
                return  # planner full: the line waits in the receive buffer
            del self.rx[: i + 1]
            self.received.append((now, line))
            reply = self._line(line, now)
            if reply is not None:
                self._out.extend(reply.encode() + b"\r\n")
            self.max_planner = max(self.max_planner, len(self.blocks))
            if self.disconnected:
                return

    def _line(self, line: str, now: float) -> str | None:
        if line == "":
            return "ok"
        if line == "$$":
            body = "".join(f"${k}={v}\r\n" for k, v in self.settings.items())
            return body + "ok"
        if line == "$I":
            return f"[VER:{self.version}.20190825:]\r\n[OPT:{self.opt},15,128]\r\nok"
        if line == "$G":
            return "[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]\r\nok"
        if line == "$X":
            if self.state == "Alarm":
                self.state, self.substate = "Idle", None
            return "[MSG:Caution: Unlocked]\r\nok"
        if line == "$H":
            self.state = "Home"
            self.homing_until = now + 0.2
            return None  # ok when homing completes
        if line == "$C":
            self.check = not self.check
            if self.check:
                self.state = "Check"
                return "[MSG:Enabled]\r\nok"
            self.state = "Idle"
            self.first_report = True
            return "[MSG:Disabled]\r\nok\r\n" + BANNER.decode().strip()
        m = re.fullmatch(r"\$(\d+)=(.*)", line)
        if m:
            if self.state not in ("Idle", "Alarm"):
                return "error:8"
            self.settings[int(m.group(1))] = m.group(2)
            return "ok"
        if line.startswith("$J="):
            return self._jog(line[3:], now)
        if line.startswith("$"):
            return "error:3"
        if line.startswith("G4"):
            return "ok"
        return "error:20"

    def _jog(self, body: str, now: float) -> str | None:
        self.n_jogs += 1
        n = self.n_jogs
        if self.disconnect_on_jog == n:
            self.fault_pos = self.work_pos
            self.queued_at_fault_mm = self.queued_mm()
            self.disconnected = True
            try:
                os.close(self.master)
            except OSError:
                pass
            return None
        if self.alarm_on_jog == n:
            self.fault_pos = self.work_pos
            self.blocks.clear()
            self.state, self.substate = "Alarm", -1  # hard limit: no status until reset
            return "ALARM:1\r\n[MSG:Reset to continue]"
        if self.error_on_jog is not None and self.error_on_jog[0] == n:
            self.fault_pos = self.work_pos
            return f"error:{self.error_on_jog[1]}"
        if self.state not in ("Idle", "Jog", "Check"):
            return "error:8"
        words = dict(re.findall(r"([A-Z])([-+]?[0-9.]+)", body))
        gs = re.findall(r"G(\d+)", body)
        if "F" not in words:
            return "error:22"
        incremental = "91" in gs
        machine = "53" in gs
        tx, ty = self.pos[0], self.pos[1]
        if "X" in words:
            v = float(words["X"])
            tx = tx + v if incremental else v + (0 if machine else self.wco[0])
        if "Y" in words:
            v = float(words["Y"])
            ty = ty + v if incremental else v + (0 if machine else self.wco[1])
        x0, y0, x1, y1 = self._envelope()
        if self.settings[20] == "1" and not (x0 <= tx <= x1 and y0 <= ty <= y1):
            self.fault_pos = self.work_pos
            return "error:15"
        if self.state != "Check":
            self.blocks.append((tx, ty, float(words["F"])))
            self.state = "Jog"
        if self.garbage_on_jog == n:
            self.fault_pos = self.work_pos
            return "ok\r\n\x07\x13%$garbage#\x7f"
        if self.reset_on_jog == n:
            self.fault_pos = self.work_pos
            self.blocks.clear()
            self.state = "Idle"
            return "ok" + BANNER.decode()
        if self.drop_ok_on_jog == n:
            self.fault_pos = self.work_pos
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
    img = np.full((height, width), background, np.float32)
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
