"""The virtual rig: the simulated gantry, BioTac and camera on real device endpoints, in real time.

`VirtualRig(ServeConfig(scene=...))` builds a World and three endpoints:

- the gantry: a GRBL 1.1 controller (`sim.grbl.GrblEmulator`) on a pseudo-terminal, set up as
  a homed X-Carve: machine zero at the workspace's lower-left corner (HOMING_FORCE_SET_ORIGIN,
  soft limits [0, $130] x [0, $131] = the reachable workspace), and the G54 work offset preset so
  that the work frame is the scene frame (WPos = MPos - WCO = scene mm; z is 0). Settings:
  `VIRTUAL_RIG_SETTINGS` (homing and soft limits on, $10=1 without `Bf:`). As on the board, a
  power-up clears the machine position while the carriage stays where it is: every port open
  starts in Alarm and the driver must home (`$H`) before the position means anything.
  `machine_origin="scene"` makes MPos itself the scene frame instead. Bytes cross
  the link at the UART's rate (115200 baud, 11.5 bytes/ms), so the 128-byte receive buffer fills
  as on the board. Opening the port resets the controller as the DTR pulse resets an Arduino:
  after `boot_s` (the bootloader; bytes sent meanwhile are lost) the banner comes. With soft
  limits off, driving the carriage past the end of the simulated frame trips a hard limit
  (ALARM:1).
- the BioTac bridge: frames of `sim.bridge` on a second pseudo-terminal, 100 per second, sent
  while a client has the port open (a native-USB bridge: opening does not reset it, its clock and
  seq run on).
- the camera: `sim.camstream`'s frame stream on 127.0.0.1 (`tcp://127.0.0.1:PORT`), frames sent
  at their delivery time.

`serve_forever()` keeps simulated time locked to the wall clock: each loop iteration steps the
physics (World + motion) up to the wall clock in 1 ms steps, moves bytes, then sleeps until the
next chunk or until input arrives. When the physics cannot keep up it says so: a warning with
the real-time factor (simulated seconds per wall second) is logged (at most every 5 s), and
simulated time is allowed to fall behind rather than to run in bursts. The BioTac's and the
camera's clocks keep wall time meanwhile, as their crystals would (`sim.clocks.WallLead`): their
stamps are simulated time plus the sustained part of the backlog, exactly simulated time while
the physics keeps up.

Faults, from the command line (`--fault DEVICE.KIND=VALUE`, repeatable) or the control
interface (`fault DEVICE.KIND=VALUE`):

| spec | effect |
|---|---|
| `gantry.drop_reply=P` | each `ok` / `error:N` reply is lost with probability P |
| `gantry.garbage=P` | before each reply line, with probability P, 1..8 random bytes |
| `gantry.alarm=CODE@T` | ALARM:CODE at T s after start (1, 2 critical: reset needed; others: $X) |
| `gantry.disconnect=T[:D]` | the port vanishes at T s; after D s a new one appears (new path) |
| `biotac.crc=P` | a frame with one flipped bit (bad CRC) with probability P |
| `biotac.garbage=P` | random bytes before a frame with probability P |
| `biotac.drop=P` | a frame not sent (seq gap) with probability P |
| `biotac.disconnect=T[:D]` | as for the gantry |
| `camera.drop=P` | extra dropped frames (index skips) with probability P |
| `camera.disconnect=T[:D]` | the client's connection is closed at T s; accepts again after D s |

Without D a disconnected device stays away. A new path after a reconnect is reported through
`on_event` (the CLI prints it as a JSON line) and by the control interface's `status`.

The control interface: a line protocol on `tcp://127.0.0.1:PORT`, one JSON object per reply:
`status` (simulated time, real-time factors, device paths and counters, the gantry's true
state), `fault SPEC`, `clear` (drop probability faults), `alarm CODE`,
`pins LETTERS|-`, `drop ok N`, `garble status N`, `disconnect gantry|biotac|camera [SECONDS]`, `stop`, `help`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import signal
import socket
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sim.bridge import BioTacBridge, BridgeFaults
from sim.camstream import CameraStreamServer
from sim.clocks import WallLead
from sim.grbl import PROJECT_SETTINGS, EmulatorConfig, GrblEmulator

# The virtual X-Carve: the project's settings (homing, soft limits, 120 mm/s) with the stock
# status mask ($10=1: no Bf:, as a fresh board reports) and a homing cycle quick enough for tests
# (seek at 50 mm/s, locate at 5 mm/s; a real X-Carve seeks at $25=750 mm/min).
VIRTUAL_RIG_SETTINGS: dict[int, float] = {**PROJECT_SETTINGS, 10: 1, 24: 300.0, 25: 3000.0}

log = logging.getLogger("sim.serve")

DEVICES = ("gantry", "biotac", "camera")
USB_BUFFER_BYTES = 256  # what the gantry's USB-serial converter buffers before it stalls the host
PROB_KINDS = {"gantry": ("drop_reply", "garbage"), "biotac": ("crc", "garbage", "drop"), "camera": ("drop",)}
TIMED_KINDS = {"gantry": ("alarm", "disconnect"), "biotac": ("disconnect",), "camera": ("disconnect",)}


class ServeError(ValueError):
    """A bad virtual-rig option or fault specification (names what is wrong)."""


@dataclass(frozen=True)
class Fault:
    """One fault: a probability (`prob`) or a timed event (`at_s`, `duration_s`, `code`)."""

    device: str
    kind: str
    prob: float | None = None
    at_s: float | None = None
    duration_s: float | None = None
    code: int | None = None

    def spec(self) -> str:
        if self.prob is not None:
            return f"{self.device}.{self.kind}={self.prob:g}"
        if self.kind == "alarm":
            return f"{self.device}.alarm={self.code}@{self.at_s:g}"
        return f"{self.device}.{self.kind}={self.at_s:g}" + ("" if self.duration_s is None else f":{self.duration_s:g}")


def _number(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ServeError(f"{what}: expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise ServeError(f"{what}: expected a finite number, got {text!r}")
    return v


def parse_fault(text: str) -> Fault:
    """Parse `DEVICE.KIND=VALUE` (see the module docstring for the kinds and values)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ServeError(f"fault {text!r}: expected DEVICE.KIND=VALUE, e.g. biotac.crc=0.01")
    name, value = text.split("=", 1)
    device, kind = (s.strip() for s in name.split(".", 1))
    value = value.strip()
    if device not in DEVICES:
        raise ServeError(f"fault {text!r}: unknown device {device!r} (devices: {', '.join(DEVICES)})")
    kinds = PROB_KINDS[device] + TIMED_KINDS[device]
    if kind not in kinds:
        raise ServeError(f"fault {text!r}: unknown kind {kind!r} for {device} (kinds: {', '.join(kinds)})")
    if kind in PROB_KINDS[device]:
        p = _number(value, f"fault {text!r}")
        if not 0.0 <= p <= 1.0:
            raise ServeError(f"fault {text!r}: a probability in 0..1 expected, got {p:g}")
        return Fault(device, kind, prob=p)
    if kind == "alarm":
        code_text, _, at_text = value.partition("@")
        code = _number(code_text, f"fault {text!r} alarm code")
        if code != int(code) or not 1 <= code <= 9:
            raise ServeError(f"fault {text!r}: alarm codes are 1..9, got {code_text!r}")
        at = _number(at_text, f"fault {text!r} time") if at_text else 0.0
        if at < 0:
            raise ServeError(f"fault {text!r}: the time must be >= 0 s")
        return Fault(device, kind, at_s=at, code=int(code))
    at_text, _, dur_text = value.partition(":")
    at = _number(at_text, f"fault {text!r} time")
    dur = _number(dur_text, f"fault {text!r} duration") if dur_text else None
    if at < 0 or (dur is not None and dur <= 0):
        raise ServeError(f"fault {text!r}: the time must be >= 0 s and the duration > 0 s")
    return Fault(device, kind, at_s=at, duration_s=dur)


@dataclass(frozen=True)
class ServeConfig:
    """The virtual rig's options (units in the names)."""

    scene: str
    seed: int = 0
    faults: tuple[Fault, ...] = ()
    camera: bool = True  # render and serve camera frames
    homing_lock: bool = True  # power up in Alarm until $H or $X (GRBL with $22=1)
    machine_origin: str = "workspace"  # "workspace": MPos zero at the workspace corner, WPos = scene; "scene": MPos = scene
    biotac_extras: bool = False  # the bridge also sends pdc, tac, tdc
    boot_s: float = 0.5  # port open (DTR reset) to GRBL banner
    baud: int = 115200  # the gantry link's rate (10 bits per byte)
    chunk_s: float = 0.005  # wall time between I/O passes of the real-time loop
    camera_port: int = 0  # 0: any free port
    control_port: int = 0  # 0: any free port; -1: no control interface
    world_overrides: dict[str, Any] = field(default_factory=dict)  # extra WorldConfig fields
    truth_path: str = ""  # "": none; else a CSV of every BioTac sample's ground truth (TRUTH_HEADER)

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ServeError(f"seed: expected a non-negative integer, got {self.seed!r}")
        if not (math.isfinite(self.boot_s) and 0.0 <= self.boot_s <= 10.0):
            raise ServeError(f"boot_s: expected 0..10 s, got {self.boot_s!r}")
        if not (isinstance(self.baud, int) and 1200 <= self.baud <= 4_000_000):
            raise ServeError(f"baud: expected 1200..4000000, got {self.baud!r}")
        if not (math.isfinite(self.chunk_s) and 0.001 <= self.chunk_s <= 0.1):
            raise ServeError(f"chunk_s: expected 0.001..0.1 s, got {self.chunk_s!r}")
        if self.machine_origin not in ("workspace", "scene"):
            raise ServeError(f"machine_origin: expected 'workspace' or 'scene', got {self.machine_origin!r}")
        for name in ("camera_port", "control_port"):
            v = getattr(self, name)
            if not (isinstance(v, int) and -1 <= v <= 65535):
                raise ServeError(f"{name}: expected a port number 0..65535, got {v!r}")


class PtyEndpoint:
    """The device side of a pseudo-terminal; notices when a client opens and closes it."""

    def __init__(self) -> None:
        self.fd = -1
        self.path = ""
        self.connected = False
        self.present = False
        self.bytes_dropped = 0
        self.open()

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # with no slave open the master reports POLLHUP: "nobody listening"
        os.set_blocking(master, False)
        self.fd = master
        self.present = True
        self.connected = False
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN)

    def check(self) -> tuple[bool, bool]:
        """Update `connected`; returns (just_opened, just_closed)."""
        if not self.present:
            return False, False
        events = dict(self._poll.poll(0)).get(self.fd, 0)
        now = not (events & select.POLLHUP)
        opened, closed = now and not self.connected, self.connected and not now
        self.connected = now
        return opened, closed

    def read(self) -> bytes:
        if not (self.present and self.connected):
            return b""
        try:
            return os.read(self.fd, 65536)
        except BlockingIOError:
            return b""
        except OSError:  # EIO: the client closed between check() and read()
            self.connected = False
            return b""

    def write(self, data: bytes) -> None:
        if not data:
            return
        if not (self.present and self.connected):
            self.bytes_dropped += len(data)
            return
        try:
            n = os.write(self.fd, data)
            self.bytes_dropped += len(data) - n
        except BlockingIOError:
            self.bytes_dropped += len(data)  # the client is not reading: the device's buffer overflows
        except OSError:
            self.connected = False
            self.bytes_dropped += len(data)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
        self.fd = -1
        self.present = False
        self.connected = False

    def wait_fd(self) -> int | None:
        return self.fd if (self.present and self.connected) else None


TRUTH_HEADER = ("seq", "t_sim_s", "x_mm", "y_mm", "force_n")
SEQ_MOD = 2**32


class TruthLog:
    """The ground truth of every BioTac sample the virtual rig makes, as CSV (`TRUTH_HEADER`):
    the frame's seq as the bridge sends it (mod 2^32), simulated time, where the carriage truly
    was at the end of the sample's window (scene frame, mm) and the mean normal force. A rig
    run's samples carry their frame's seq, so their labels can be scored against this
    (`hapctl diagnose RUN --truth FILE`) as a simulated run's are against `SimPlant.truth()`.
    Every sample is logged, sent or dropped by a fault; rows are flushed every `flush_s` of
    wall time, so a reader sees all but the last fraction of a second while the rig serves."""

    def __init__(self, path: str, flush_s: float = 0.2) -> None:
        try:
            self._file = open(path, "w", encoding="ascii")  # closed in close()
        except OSError as exc:
            raise ServeError(f"truth log: cannot write {path}: {exc.strerror}") from exc
        self._file.write(",".join(TRUTH_HEADER) + "\n")
        self.flush_s = flush_s
        self._flushed = -math.inf

    def add(self, samples: list[Any], seq_start: int) -> None:
        self._file.writelines(
            f"{(seq_start + int(s.seq)) % SEQ_MOD},{s.t_true_s:.6f},{s.x_mm:.5f},{s.y_mm:.5f},{s.force_n:.5f}\n"
            for s in samples)

    def flush_every(self, t_wall_s: float) -> None:
        if t_wall_s - self._flushed >= self.flush_s:
            self._file.flush()
            self._flushed = t_wall_s

    def close(self) -> None:
        self._file.close()


class VirtualRig:
    """World + GRBL emulator + bridge + camera server, stepped in real time."""

    def __init__(self, config: ServeConfig, on_event: Callable[[dict[str, Any]], None] | None = None):
        from sim.scenes import load_scene
        from sim.world import CarriageError, World, WorldConfig

        self.config = cfg = config
        self.on_event = on_event or (lambda event: None)
        self._truth = TruthLog(cfg.truth_path) if cfg.truth_path else None  # first: a bad path fails fast
        self._CarriageError = CarriageError
        scene = load_scene(cfg.scene)
        self.scene = scene
        self.world = World(scene, WorldConfig(camera=cfg.camera, **cfg.world_overrides), seed=cfg.seed)
        self.grbl = GrblEmulator(EmulatorConfig(workspace_mm=scene.workspace_mm, start_mm=self.world.carriage_mm(),
                                            homing_lock=cfg.homing_lock, machine_origin=cfg.machine_origin,
                                            settings=dict(VIRTUAL_RIG_SETTINGS)))
        self._rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 8080]))
        self.bridge = BioTacBridge(extras=cfg.biotac_extras, seed=cfg.seed)
        self.gantry_port = PtyEndpoint()
        self.biotac_port = PtyEndpoint()
        self.camera = CameraStreamServer(port=cfg.camera_port)
        self._control: socket.socket | None = None
        self._control_clients: dict[socket.socket, bytearray] = {}
        if cfg.control_port >= 0:
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind(("127.0.0.1", cfg.control_port))
            srv.listen(4)
            srv.setblocking(False)
            self._control = srv
        self._prob: dict[tuple[str, str], float] = {}
        self._timed: list[Fault] = []
        for f in cfg.faults:
            self.add_fault(f)
        self._t0 = self.world.time_s
        self._uart_bytes_per_s = cfg.baud / 10.0
        self._rx_fifo = bytearray()
        self._rx_budget = 0.0
        self._tx_partial = b""
        self._boot_until: float | None = None
        self._frames_pending: list = []
        self._reconnect: dict[str, float] = {}
        self._camera_back_s: float | None = None
        self._stop = False
        self.replies_dropped = 0
        self._drop_ok = 0  # control `drop ok N`: the next N oks are lost
        self._garble_status = 0  # control `garble status N`: the next N status reports garbled
        self.garbage_bytes = 0
        self.camera_dropped = 0
        self.hard_limit_trips = 0
        self._physics_wall = 0.0
        self._physics_sim = 0.0
        self.rtf = 1.0  # simulated s per wall s over the last window
        self.wall_lead = WallLead()  # the devices' clocks keep wall time when the physics lags
        self.physics_rtf = math.inf  # simulated s per wall s spent stepping
        self._last_warning = -math.inf

    # -- public ----------------------------------------------------------------------------------
    @property
    def sim_time_s(self) -> float:
        return self.world.time_s - self._t0

    def endpoints(self) -> dict[str, str | None]:
        camera = self.camera.address if self.config.camera else None  # --no-camera: no frames to serve
        out: dict[str, str | None] = {"gantry": self.gantry_port.path, "biotac": self.biotac_port.path, "camera": camera}
        if self._control is not None:
            host, port = self._control.getsockname()[:2]
            out["control"] = f"tcp://{host}:{port}"
        return out

    def add_fault(self, fault: Fault) -> None:
        if fault.prob is not None:
            self._prob[(fault.device, fault.kind)] = fault.prob
            if fault.device == "biotac":
                self.bridge.faults = BridgeFaults(
                    crc_prob=self._prob.get(("biotac", "crc"), 0.0),
                    garbage_prob=self._prob.get(("biotac", "garbage"), 0.0),
                    drop_prob=self._prob.get(("biotac", "drop"), 0.0),
                )
        else:
            self._timed.append(fault)

    def clear_faults(self) -> None:
        self._prob.clear()
        self.bridge.faults = BridgeFaults()

    def status(self) -> dict[str, Any]:
        x, y = self.grbl.position_mm
        mx, my = self.grbl.machine_position_mm
        return {
            "t_sim_s": self.sim_time_s,
            "rtf": self.rtf,
            "physics_rtf": self.physics_rtf,
            "device_clock_lead_s": self.wall_lead.lead_s,
            "gantry": {
                "path": self.gantry_port.path if self.gantry_port.present else None,
                "connected": self.gantry_port.connected,
                "state": self.grbl.state,
                "x_mm": x,  # scene frame (= WPos with the preset G54)
                "y_mm": y,
                "mpos_mm": [mx, my, 0.0],
                "speed_mm_s": self.grbl.planner.speed_mm_s,
                "rx_lost_bytes": self.grbl.rx_lost_bytes,
                "replies_dropped": self.replies_dropped,
                "garbage_bytes": self.garbage_bytes,
                "hard_limit_trips": self.hard_limit_trips,
            },
            "biotac": {
                "path": self.biotac_port.path if self.biotac_port.present else None,
                "connected": self.biotac_port.connected,
                "frames": self.bridge.frames_encoded,
                "dropped": self.bridge.frames_dropped,
                "corrupted": self.bridge.frames_corrupted,
                "garbage_bytes": self.bridge.garbage_bytes,
            },
            "camera": {
                "address": self.camera.address,
                "connected": self.camera.connected,
                "frames_sent": self.camera.frames_sent,
                "frames_discarded": self.camera.frames_discarded,
                "frames_dropped": self.camera_dropped,
            },
            "faults": [f.spec() for f in self._timed] + [f"{d}.{k}={p:g}" for (d, k), p in self._prob.items()],
        }

    def stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        self.gantry_port.close()
        self.biotac_port.close()
        self.camera.close()
        if self._control is not None:
            for c in list(self._control_clients):
                c.close()
            self._control.close()
            self._control = None
        if self._truth is not None:
            self._truth.close()
            self._truth = None
        self.world.close()

    # -- the real-time loop ---------------------------------------------------------------------
    def serve_forever(self, install_signals: bool = True, max_backlog_s: float = 0.25, rtf_window_s: float = 5.0) -> None:
        """Run in real time until `stop()`, SIGINT or SIGTERM. The real-time factor is measured
        (and a shortfall warned about) over windows of `rtf_window_s` wall seconds. A stop
        requested before the call ends it at once; each request ends one run."""
        old: dict[signal.Signals, Any] = {}
        if install_signals:
            for signum in (signal.SIGINT, signal.SIGTERM):
                old[signum] = signal.signal(signum, lambda *_: self.stop())
        try:
            self._loop(max_backlog_s, rtf_window_s)
        finally:
            self._stop = False
            for signum, handler in old.items():
                signal.signal(signum, handler)

    def _loop(self, max_backlog_s: float, window_s: float) -> None:
        cfg = self.config
        dt = self.world.dt_s
        wall0 = time.monotonic()
        sim0 = self.world.time_s
        win_wall, win_sim = wall0, sim0
        start_wall, start_sim, lost0 = wall0, sim0, self.wall_lead.last_lost_s
        while not self._stop:
            t_wall = time.monotonic()
            behind = (sim0 + (t_wall - wall0)) - self.world.time_s
            if behind > max_backlog_s:
                # The physics cannot keep up: let simulated time fall behind, and say so.
                wall0 += behind - max_backlog_s / 2
                behind = max_backlog_s / 2
            self._io_in()
            n = math.floor(behind / dt + 1e-9)
            n = min(n, max(1, round(cfg.chunk_s / dt)))  # I/O at least every chunk_s of sim time
            t_phys = time.monotonic()
            for _ in range(n):
                self._physics_step(dt)
            spent = time.monotonic() - t_phys
            self._physics_wall += spent
            self._physics_sim += n * dt
            t_done = t_phys + spent
            self.wall_lead.update(t_done, lost0 + (t_done - start_wall) - (self.world.time_s - start_sim))
            self._io_out()
            if self._truth is not None:
                self._truth.flush_every(t_wall)
            if t_wall - win_wall >= window_s:
                self.rtf = (self.world.time_s - win_sim) / (t_wall - win_wall)
                self.physics_rtf = self._physics_sim / self._physics_wall if self._physics_wall > 0 else math.inf
                self._physics_wall = self._physics_sim = 0.0
                win_wall, win_sim = t_wall, self.world.time_s
                if self.rtf < 0.97 and t_wall - self._last_warning >= 5.0:
                    self._last_warning = t_wall
                    log.warning("physics cannot keep up with the wall clock: real-time factor %.2f (simulated s per wall s) over the last %.1f s; simulated time runs slow", self.rtf, window_s)
            remaining = cfg.chunk_s - (time.monotonic() - t_wall)
            caught_up = (sim0 + (time.monotonic() - wall0)) - self.world.time_s < dt
            if remaining > 0 and caught_up:
                gantry_fd = self.gantry_port.wait_fd() if len(self._rx_fifo) < USB_BUFFER_BYTES else None
                fds: list[Any] = [] if gantry_fd is None else [gantry_fd]
                fds.append(self.camera.fileno())
                if self._control is not None:
                    fds.append(self._control)
                    fds.extend(self._control_clients)
                try:
                    select.select(fds, [], [], remaining)
                except InterruptedError:
                    pass

    def _physics_step(self, dt: float) -> None:
        g = self.grbl
        # the UART: host bytes reach the controller at the line's rate
        if self._rx_fifo:
            self._rx_budget += self._uart_bytes_per_s * dt
            n = int(self._rx_budget)
            if n:
                self._rx_budget -= n
                chunk = bytes(self._rx_fifo[:n])
                del self._rx_fifo[:n]
                g.receive(chunk)
        else:
            self._rx_budget = 0.0
        before_scene, before_machine = g.position_mm, g.planner.position_mm
        g.step(dt)
        x, y = g.position_mm
        try:
            self.world.step(x, y)
        except self._CarriageError:
            # the carriage reached the end of the simulated frame: a hard limit switch
            self.hard_limit_trips += 1
            g.trigger_alarm(1)
            g.planner.set_position(*before_machine)
            self.world.step(*before_scene)
        samples = self.world.poll_tactile()
        if samples and self.wall_lead.lead_s > 0:  # the bridge's crystal keeps wall time
            lead = self._device_lead(self.world.tactile_clock)
            samples = [replace(s, t_device_s=s.t_device_s + lead) for s in samples]
        for sample in samples:
            self.biotac_port.write(self.bridge.encode(sample))
        if self._truth is not None and samples:
            self._truth.add(samples, self.bridge.seq_start)
        if self.config.camera:
            frames = self.world.poll_frames()
            if frames:
                p = self._prob.get(("camera", "drop"), 0.0)
                for f in frames:
                    if p and self._rng.random() < p:
                        self.camera_dropped += 1
                        continue
                    self._frames_pending.append(f)
            if self._frames_pending:
                now = self.world.time_s
                due = [f for f in self._frames_pending if f.t_deliver_s <= now + 1e-12]
                if due:
                    self._frames_pending = [f for f in self._frames_pending if f.t_deliver_s > now + 1e-12]
                    lead = self._device_lead(self.world.camera_clock) if self.wall_lead.lead_s > 0 else 0.0
                    for f in sorted(due, key=lambda f: f.t_deliver_s):
                        self.camera.send_frame(f.index, f.t_device_s + lead, f.image)

    def _device_lead(self, clock: Any) -> float:
        """The wall lead on a device's clock (its rate applied)."""
        return clock.ideal(self.wall_lead.lead_s) - clock.ideal(0.0)

    def _io_in(self) -> None:
        t = self.sim_time_s
        self._run_timed_faults(t)
        port = self.gantry_port
        opened, closed = port.check()
        if opened:
            self._boot_until = t + self.config.boot_s  # DTR resets the board
            self._rx_fifo.clear()
        if closed:
            self._rx_fifo.clear()
        # The USB-serial converter holds a few hundred bytes; beyond that the host's writes block
        # (USB flow control) instead of piling up here.
        data = port.read() if len(self._rx_fifo) < USB_BUFFER_BYTES else b""
        if self._boot_until is not None:
            if t >= self._boot_until:
                self._boot_until = None
                self.grbl.power_on()
                self._tx_partial = b""
            else:
                data = b""  # the bootloader eats what arrives while it runs
        if data:
            self._rx_fifo += data
        self.biotac_port.check()
        if self._camera_back_s is not None and t >= self._camera_back_s:
            self._camera_back_s = None
            self.camera.accepting = True
        self.camera.poll()
        self._control_io()

    def _io_out(self) -> None:
        data = self._tx_partial + self.grbl.read()
        if not data:
            return
        *lines, self._tx_partial = data.split(b"\r\n")
        out = bytearray()
        p_drop = self._prob.get(("gantry", "drop_reply"), 0.0)
        p_garbage = self._prob.get(("gantry", "garbage"), 0.0)
        for line in lines:
            if line == b"ok" and self._drop_ok > 0:  # `drop ok N`: the next N oks are lost
                self._drop_ok -= 1
                self.replies_dropped += 1
                continue
            if line.startswith(b"<") and self._garble_status > 0:  # `garble status N`
                self._garble_status -= 1
                line = line[: len(line) // 2] + b"\xff" + line[len(line) // 2 + 1:]
            if p_drop and (line == b"ok" or line.startswith(b"error:")) and self._rng.random() < p_drop:
                self.replies_dropped += 1
                continue
            if p_garbage and self._rng.random() < p_garbage:
                n = int(self._rng.integers(1, 9))
                out += self._rng.integers(0, 256, n, dtype=np.uint8).tobytes()
                self.garbage_bytes += n
            out += line + b"\r\n"
        if self._boot_until is None:
            self.gantry_port.write(bytes(out))

    # -- faults ---------------------------------------------------------------------------------
    def _run_timed_faults(self, t: float) -> None:
        if self._timed:
            due = [f for f in self._timed if f.at_s is not None and f.at_s <= t]
            if due:
                self._timed = [f for f in self._timed if f not in due]
                for f in due:
                    if f.kind == "alarm" and f.code is not None:
                        self.grbl.trigger_alarm(f.code)
                    elif f.kind == "disconnect":
                        self.disconnect(f.device, f.duration_s)
        for device, when in list(self._reconnect.items()):
            if t >= when:
                del self._reconnect[device]
                port = self.gantry_port if device == "gantry" else self.biotac_port
                port.open()
                self.on_event({"event": "reconnect", device: port.path})

    def disconnect(self, device: str, duration_s: float | None = None) -> None:
        """Make a device vanish (a pulled USB cable); back after duration_s with a new path."""
        if device not in DEVICES:
            raise ServeError(f"disconnect: unknown device {device!r} (devices: {', '.join(DEVICES)})")
        t = self.sim_time_s
        if device == "camera":
            self.camera.drop_client()
            self.camera.accepting = False
            if duration_s is not None:
                self._camera_back_s = t + duration_s
            self.on_event({"event": "disconnect", "camera": self.camera.address})
            return
        port = self.gantry_port if device == "gantry" else self.biotac_port
        port.close()
        if device == "gantry":
            self._rx_fifo.clear()
            self._boot_until = None
        self.on_event({"event": "disconnect", device: port.path})
        if duration_s is not None:
            self._reconnect[device] = t + duration_s

    # -- control interface -----------------------------------------------------------------------
    def _control_io(self) -> None:
        srv = self._control
        if srv is None:
            return
        while True:
            try:
                conn, _ = srv.accept()
            except (BlockingIOError, InterruptedError):
                break
            conn.setblocking(False)
            self._control_clients[conn] = bytearray()
        for conn, buf in list(self._control_clients.items()):
            try:
                data = conn.recv(4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                conn.close()
                del self._control_clients[conn]
                continue
            buf += data
            while b"\n" in buf:
                line, _, rest = bytes(buf).partition(b"\n")
                buf[:] = rest
                reply = self._control_command(line.decode("utf-8", "replace").strip())
                try:
                    conn.sendall((json.dumps(reply) + "\n").encode())
                except OSError:
                    pass

    def _control_command(self, line: str) -> dict[str, Any]:
        words = line.split()
        if not words:
            return {"ok": False, "error": "empty command"}
        cmd, args = words[0].lower(), words[1:]
        try:
            if cmd == "status":
                return {"ok": True, **self.status()}
            if cmd == "fault" and len(args) == 1:
                self.add_fault(parse_fault(args[0]))
                return {"ok": True, "faults": self.status()["faults"]}
            if cmd == "clear":
                self.clear_faults()
                return {"ok": True}
            if cmd == "alarm" and len(args) == 1:
                code = int(args[0])
                if not 1 <= code <= 9:
                    raise ServeError("alarm: codes are 1..9")
                self.grbl.trigger_alarm(code)
                return {"ok": True}
            if cmd == "pins" and len(args) == 1:
                self.grbl.set_pins("" if args[0] == "-" else args[0].upper())
                return {"ok": True, "pins": self.grbl.pins}
            if cmd == "drop" and len(args) == 2 and args[0] == "ok":
                self._drop_ok = int(args[1])
                return {"ok": True}
            if cmd == "garble" and len(args) == 2 and args[0] == "status":
                self._garble_status = int(args[1])
                return {"ok": True}
            if cmd == "disconnect" and len(args) in (1, 2):
                self.disconnect(args[0], float(args[1]) if len(args) == 2 else None)
                return {"ok": True}
            if cmd == "stop":
                self.stop()
                return {"ok": True}
            if cmd == "help":
                return {"ok": True, "commands": ["status", "fault DEVICE.KIND=VALUE", "clear", "alarm CODE", "pins LETTERS|-", "drop ok N", "garble status N", "disconnect DEVICE [SECONDS]", "stop"]}
        except (ServeError, ValueError) as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": False, "error": f"unknown command {line!r} (try help)"}


def run(config: ServeConfig, on_ready: Callable[[dict[str, str | None]], None], on_event: Callable[[dict[str, Any]], None] | None = None) -> None:
    """Build the virtual rig, report its endpoints, serve until stopped, clean up."""
    rig = VirtualRig(config, on_event=on_event)
    old = {signum: signal.signal(signum, lambda *_: rig.stop()) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        on_ready(rig.endpoints())  # a signal from here on ends the run cleanly
        rig.serve_forever(install_signals=False)
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)
        rig.close()

