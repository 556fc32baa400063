"""In-process lockstep devices over a `sim.world.World`: gantry, tactile stream, poses, frames.

`SimRig(world)` owns the motion planner (`sim.motion.LookAhead`, GRBL-like) and steps it together
with the physics: `advance(dt_s)` runs whole physics steps, and on each one the gantry's host
logic sends due jog segments, the planner moves the carriage, and `World.step` simulates the
contact at the new carriage position. The devices satisfy `hapctl.devices`' protocols
structurally (this package does not import hapctl):

- `SimGantry` (Gantry): `follow(t, x, y)` cuts the planned path into short line segments with
  `opt.segments.plan_segments`, as the rig's GRBL driver does (at most `segment_s` long, shorter
  where the path turns so that GRBL's junction deviation does not slow the carriage below the
  plan), with a feed each (segment length over its planned duration), and streams them into the 15-block planner as the rig driver streams `$J=` jogs:
  a segment is sent when fewer than `max_queued_blocks` are queued or in flight and its planned
  start is at most `lead_s` away (the rig driver's defaults: 15 blocks, 0.25 s), and reaches the
  planner `command_latency_s` later (the serial link); its feed is scaled by
  `opt.segments.PaceKeeper` from the status reports, as the driver keeps GRBL on the plan's
  clock (`keep_pace`). Each sent segment
  is a `GantryCommand` record (t_host_s = when sent, t_due_s = when the plan meant the carriage
  to be at its end). Status reports are sampled at `status_hz` (GRBL's `?` polling, 10 Hz) and
  received `report_lag_s` later; `position_mm()` is the latest received report, as on the rig.
  Positions are continuous here; GRBL's step grid (0.025 mm at 40 steps/mm, at most half of it
  in error) is emulated by the serial emulator `sim.grbl`, not by this lockstep gantry.
  `stop()` is a jog cancel: the planner decelerates within its limits and drops queued segments.
- `SimTactile` (TactileSensor): the World's 100 Hz samples, received by the host
  `latency_s` (+ uniform jitter) after the end of each sample window; `t_device_s` is the
  sensor's own clock (the World's tactile clock). Ground truth rides along on each frame.
- `SimPoseSource` (PoseSource, when the World renders no frames): tag observations at the
  camera's rate from the carriage's true position at mid-exposure, with the camera's tag
  localisation noise, delivery latency and jitter, and dropped frames (the World's camera
  settings), stamped with the camera clock.
- `SimFrameSource` (when `WorldConfig.camera` is on): the rendered frames, delivered at their
  delivery time; detection is left to the host (hapctl runs rig's AprilTag tracker on them).

Ground truth for tests and evaluation: `SimRig.truth()` (carriage path at every physics step),
the `true_*` fields of frames and observations, and the World itself.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from opt.segments import PaceKeeper, plan_segments
from sim.motion import LookAhead, MotionLimits

if TYPE_CHECKING:  # pragma: no cover
    from sim.world import World


class SimDeviceError(ValueError):
    """An invalid device configuration or command (names the field or the offending point)."""


def _check(cond: bool, name: str, message: str) -> None:
    if not cond:
        raise SimDeviceError(f"{name}: {message}")


def _finite_nonneg(value: float, name: str) -> None:
    _check(isinstance(value, int | float) and math.isfinite(value) and value >= 0, name, f"must be >= 0 and finite, got {value!r}")


# ---------------------------------------------------------------------------------------------
# records (attribute names as hapctl.devices' protocols)


@dataclass(frozen=True, slots=True)
class GantryCommandRecord:
    t_host_s: float  # when the host sent it
    t_due_s: float  # when the plan meant the carriage to reach (x_mm, y_mm)
    x_mm: float
    y_mm: float
    feed_mm_min: float


@dataclass(frozen=True, slots=True)
class GantryStatusRecord:
    t_host_s: float  # when the host received the report
    state: str
    x_mm: float
    y_mm: float
    z_mm: float
    feed_mm_min: float
    t_sample_s: float  # when the controller sampled it (ground truth: t_host_s - report lag)
    t_query_s: float = math.nan  # the host's `?`: lockstep polling has none (timed by arrival)


@dataclass(frozen=True, slots=True)
class TactileFrameRecord:
    seq: int
    t_device_s: float
    t_host_s: float
    counts: np.ndarray  # (19,) int64
    t_true_s: float  # end of the sample window (ground truth)
    x_mm: float  # carriage at the end of the window (ground truth)
    y_mm: float
    force_n: float
    material: str


@dataclass(frozen=True, slots=True)
class TagObservationRecord:
    t_host_s: float
    t_device_s: float
    frame_index: int
    x_mm: float
    y_mm: float
    tag_id: int
    t_exposure_true_s: float  # ground truth
    true_x_mm: float
    true_y_mm: float


@dataclass(frozen=True, slots=True)
class FrameRecord:
    frame_index: int
    t_device_s: float  # mid-exposure on the camera clock
    t_host_s: float  # delivery to the host
    image: np.ndarray  # (H, W) uint8
    t_exposure_true_s: float
    true_x_mm: float
    true_y_mm: float

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


@dataclass(frozen=True)
class SimGantryLimits:
    vmax_mm_s: tuple[float, float]
    amax_mm_s2: tuple[float, float]
    workspace_mm: tuple[float, float, float, float]


# ---------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class GantryConfig:
    """The simulated gantry and how the host streams to it (units in the names)."""

    vmax_mm_s: tuple[float, float] = (120.0, 120.0)  # per axis ($110/$111 = 7200 mm/min)
    amax_mm_s2: tuple[float, float] = (500.0, 500.0)  # per axis ($120/$121)
    junction_deviation_mm: float = 0.010  # $11
    segment_s: float = 0.05  # planned duration of one streamed jog segment (GRBL: 25..60 ms)
    smooth_paths: bool = True  # curvature-aware segments (opt.segments), as the rig driver streams
    lead_s: float = 0.25  # a segment is sent at most this long before its planned start (rig: lookahead_s)
    max_queued_blocks: int = 15  # never more jog blocks queued or in flight (rig: max_queued_blocks, GRBL's 15)
    command_latency_s: float = 0.002  # host send to planner (serial link and parsing)
    status_hz: float = 10.0  # status report polling (rig: poll_hz, follow_poll_hz)
    report_lag_s: float = 0.015  # status sample to host receipt (GRBL's 5-20 ms plus USB)
    start_tolerance_mm: float = 1.0  # follow(): the first point may differ this much from the machine
    keep_pace: bool = True  # scale the feeds still to be sent by the delay behind the plan (rig: keep_pace)
    pace_time_constant_s: float = 1.0  # opt.segments.PaceKeeper's time constant (rig: pace_time_constant_s)
    pace_max_factor: float = 1.15  # never more than this multiple of a planned feed (rig: pace_max_factor)

    def __post_init__(self) -> None:
        MotionLimits(self.vmax_mm_s, self.amax_mm_s2, self.junction_deviation_mm)  # validates
        _check(math.isfinite(self.segment_s) and 0.005 <= self.segment_s <= 2.0, "segment_s", f"must be within 0.005..2 s, got {self.segment_s!r}")
        _check(math.isfinite(self.lead_s) and self.lead_s > 0, "lead_s", f"must be > 0, got {self.lead_s!r}")
        _check(isinstance(self.max_queued_blocks, int) and 1 <= self.max_queued_blocks <= 15, "max_queued_blocks", f"must be 1..15, got {self.max_queued_blocks!r}")
        _finite_nonneg(self.command_latency_s, "command_latency_s")
        _check(math.isfinite(self.status_hz) and 0 < self.status_hz <= 1000, "status_hz", f"must be within 0..1000, got {self.status_hz!r}")
        _finite_nonneg(self.report_lag_s, "report_lag_s")
        _finite_nonneg(self.start_tolerance_mm, "start_tolerance_mm")
        _check(math.isfinite(self.pace_time_constant_s) and self.pace_time_constant_s > 0, "pace_time_constant_s",
               f"must be > 0, got {self.pace_time_constant_s!r}")
        _check(math.isfinite(self.pace_max_factor) and 1.0 <= self.pace_max_factor <= 2.0, "pace_max_factor",
               f"must be within 1..2, got {self.pace_max_factor!r}")

    def motion_limits(self) -> MotionLimits:
        return MotionLimits(self.vmax_mm_s, self.amax_mm_s2, self.junction_deviation_mm)


@dataclass(frozen=True)
class TactileConfig:
    """The BioTac bridge's link to the host."""

    latency_s: float = 0.004  # end of the sample window to host receipt
    jitter_s: float = 0.002  # extra uniform 0..jitter_s receipt delay

    def __post_init__(self) -> None:
        _finite_nonneg(self.latency_s, "latency_s")
        _finite_nonneg(self.jitter_s, "jitter_s")


@dataclass(frozen=True)
class PoseConfig:
    """Tag observations without rendered frames (latency, jitter, drops: the World's camera)."""

    noise_mm: float = 0.15  # tag localisation noise, rms per axis (sub-pixel corners at ~0.4 mm/px)

    def __post_init__(self) -> None:
        _finite_nonneg(self.noise_mm, "noise_mm")


# ---------------------------------------------------------------------------------------------
# the gantry


class SimGantry:
    """A lockstep gantry (see the module docstring). Driven by its SimRig."""

    def __init__(self, rig: SimRig, config: GantryConfig, workspace_mm: tuple[float, float, float, float]):
        self._rig = rig
        self.config = config
        self._planner = rig.planner
        self._limits = SimGantryLimits(config.vmax_mm_s, config.amax_mm_s2, tuple(float(v) for v in workspace_mm))  # type: ignore[arg-type]
        self._segments: deque[tuple[float, float, float, float, float]] = deque()  # x, y, feed, t_start, t_due
        self._in_flight: deque[tuple[float, float, float, float]] = deque()  # t_arrive, x, y, feed
        self._commands: list[GantryCommandRecord] = []
        self._status_wait: deque[GantryStatusRecord] = deque()
        self._status: list[GantryStatusRecord] = []
        x, y = self._planner.position_mm
        self._reported = (x, y)
        self._reported_state = "Idle"
        self._target = (x, y)  # where the machine ends once everything sent has run
        self._plan_end_s = 0.0  # planned end time of what has been queued
        self._next_status_s = 0.0
        self._closed = False
        self._pace: PaceKeeper | None = None  # of the path being followed
        self._pace_t0 = 0.0

    # -- the Gantry protocol --------------------------------------------------------------------
    @property
    def limits(self) -> SimGantryLimits:
        return self._limits

    def follow(self, t_s: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray) -> None:
        self._check_open()
        t = np.asarray(t_s, dtype=float)
        x = np.asarray(x_mm, dtype=float)
        y = np.asarray(y_mm, dtype=float)
        if not (t.ndim == x.ndim == y.ndim == 1 and len(t) == len(x) == len(y)):
            raise SimDeviceError(f"follow: t, x, y must be 1-D of one length, got shapes {t.shape}, {x.shape}, {y.shape}")
        if len(t) < 2:
            raise SimDeviceError("follow: a path needs at least two points")
        if not (np.isfinite(t).all() and np.isfinite(x).all() and np.isfinite(y).all()):
            raise SimDeviceError("follow: t, x and y must be finite")
        if abs(t[0]) > 1e-9:
            raise SimDeviceError(f"follow: times start at 0, got t[0] = {t[0]}")
        if not (np.diff(t) > 0).all():
            i = int(np.argmax(np.diff(t) <= 0)) + 1
            raise SimDeviceError(f"follow: times must increase, t[{i}] = {t[i]} after {t[i - 1]}")
        self._check_workspace(x, y)
        sx, sy = self._target
        d0 = math.hypot(x[0] - sx, y[0] - sy)
        if d0 > self.config.start_tolerance_mm:
            raise SimDeviceError(f"follow: the path starts at ({x[0]:.2f}, {y[0]:.2f}) mm, {d0:.2f} mm from the machine's position ({sx:.2f}, {sy:.2f})")
        now = self._rig.time_s
        t0 = max(now, self._plan_end_s) if self.busy() else now
        cfg = self.config
        segs = plan_segments(t, x, y, cfg.segment_s, smooth=cfg.smooth_paths,
                             junction_accel_mm_s2=min(cfg.amax_mm_s2),
                             junction_deviation_mm=cfg.junction_deviation_mm,
                             workspace_mm=self._limits.workspace_mm)
        px, py = sx, sy
        for t_a, t_b, xe, ye, feed in segs:
            self._segments.append((xe, ye, feed, t0 + t_a, t0 + t_b))
            px, py = xe, ye
        if cfg.keep_pace and segs:  # as the rig driver: GRBL kept on the plan's clock
            self._pace = PaceKeeper(segs, sx, sy, time_constant_s=cfg.pace_time_constant_s,
                                    max_factor=cfg.pace_max_factor)
            self._pace_t0 = t0
        self._target = (px, py)
        self._plan_end_s = t0 + float(t[-1])

    def move_to(self, x_mm: float, y_mm: float, feed_mm_min: float) -> None:
        self._check_open()
        if not (math.isfinite(feed_mm_min) and feed_mm_min > 0):
            raise SimDeviceError(f"move_to: feed_mm_min must be positive, got {feed_mm_min!r}")
        self._check_workspace(np.array([x_mm], dtype=float), np.array([y_mm], dtype=float))
        sx, sy = self._target
        dist = math.hypot(x_mm - sx, y_mm - sy)
        now = self._rig.time_s
        t0 = max(now, self._plan_end_s) if self.busy() else now
        duration = dist / (feed_mm_min / 60.0)
        if dist > 1e-6:
            self._segments.append((float(x_mm), float(y_mm), float(feed_mm_min), t0, t0 + duration))
            self._target = (float(x_mm), float(y_mm))
        self._plan_end_s = t0 + duration

    def busy(self) -> bool:
        """True while segments wait or run, and until a report shows the machine at rest (as the
        rig driver: the reported position is then final)."""
        return bool(self._segments or self._in_flight or self._planner.state != "Idle"
                    or self._reported_state != "Idle")

    def stop(self) -> None:
        self._segments.clear()
        self._in_flight.clear()
        self._pace = None
        self._planner.cancel()
        self._plan_end_s = self._rig.time_s

    def position_mm(self) -> tuple[float, float]:
        return self._reported

    def drain_commands(self) -> list[GantryCommandRecord]:
        out, self._commands = self._commands, []
        return out

    def drain_status(self) -> list[GantryStatusRecord]:
        out, self._status = self._status, []
        return out

    def close(self) -> None:
        if not self._closed:
            self.stop()
            self._closed = True

    # -- lockstep -------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise SimDeviceError("the gantry is closed")

    def _check_workspace(self, x: np.ndarray, y: np.ndarray) -> None:
        x0, y0, x1, y1 = self._limits.workspace_mm
        eps = 1e-6
        bad = (x < x0 - eps) | (x > x1 + eps) | (y < y0 - eps) | (y > y1 + eps)
        if bad.any():
            i = int(np.argmax(bad))
            raise SimDeviceError(f"point {i} ({x[i]:.2f}, {y[i]:.2f}) mm lies outside the workspace x {x0:g}..{x1:g}, y {y0:g}..{y1:g} mm")

    def _tick(self, now: float) -> None:
        """Host and link logic before a physics step at time `now`."""
        p = self._planner
        cfg = self.config
        while self._in_flight and self._in_flight[0][0] <= now + 1e-12:
            _, x, y, feed = self._in_flight.popleft()
            p.queue_line(x, y, feed, kind="jog")  # the host never has more in flight than fits
        limit = min(cfg.max_queued_blocks, p.limits.planner_blocks)
        while self._segments and p.queued + len(self._in_flight) < limit:
            x, y, feed, t_start, t_due = self._segments[0]
            if t_start - cfg.lead_s > now + 1e-12:
                break
            self._segments.popleft()
            if self._pace is not None:  # the rig driver's rule: never above $110/$111
                feed = min(feed * self._pace.factor, max(feed, min(cfg.vmax_mm_s) * 60.0))
            self._commands.append(GantryCommandRecord(now, t_due, x, y, feed))
            if cfg.command_latency_s > 0:
                self._in_flight.append((now + cfg.command_latency_s, x, y, feed))
            else:
                p.queue_line(x, y, feed, kind="jog")

    def _after_step(self, now: float) -> None:
        """Status sampling and delivery after a physics step ending at `now`."""
        cfg = self.config
        p = self._planner
        while self._next_status_s <= now + 1e-12:
            x, y = p.position_mm
            state = "Idle" if p.state == "Idle" else ("Jog" if p.state == "Run" or p.cancelling else "Hold")
            rec = GantryStatusRecord(self._next_status_s + cfg.report_lag_s, state, x, y, 0.0, p.speed_mm_s * 60.0, self._next_status_s)
            self._status_wait.append(rec)
            self._next_status_s += 1.0 / cfg.status_hz
        while self._status_wait and self._status_wait[0].t_host_s <= now + 1e-12:
            rec = self._status_wait.popleft()
            self._status.append(rec)
            self._reported = (rec.x_mm, rec.y_mm)
            self._reported_state = rec.state
            if self._pace is not None:
                self._pace.report(rec.t_host_s - self._pace_t0, rec.x_mm, rec.y_mm)
        if p.state == "Idle" and not self._segments and not self._in_flight:
            self._target = p.position_mm
            self._pace = None


# ---------------------------------------------------------------------------------------------
# tactile, poses, frames


class SimTactile:
    """The tactile stream of a SimRig (TactileSensor protocol)."""

    def __init__(self, config: TactileConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._wait: deque[TactileFrameRecord] = deque()
        self._ready: list[TactileFrameRecord] = []
        self._last_host = -math.inf

    def _ingest(self, samples: list) -> None:
        cfg = self.config
        for s in samples:
            delay = cfg.latency_s + (float(self._rng.uniform(0.0, cfg.jitter_s)) if cfg.jitter_s > 0 else 0.0)
            t_host = max(s.t_true_s + delay, self._last_host)
            self._last_host = t_host
            self._wait.append(
                TactileFrameRecord(int(s.seq), float(s.t_device_s), t_host, np.asarray(s.counts, dtype=np.int64).copy(),
                                   float(s.t_true_s), float(s.x_mm), float(s.y_mm), float(s.force_n), str(s.material))
            )

    def _deliver(self, now: float) -> None:
        while self._wait and self._wait[0].t_host_s <= now + 1e-12:
            self._ready.append(self._wait.popleft())

    def drain(self) -> list[TactileFrameRecord]:
        out, self._ready = self._ready, []
        return out

    def close(self) -> None:
        self._wait.clear()


class SimPoseSource:
    """Tag observations from ground truth with the camera's noise, latency and drops."""

    def __init__(self, world: World, config: PoseConfig, rng: np.random.Generator):
        wc = world.config
        self.config = config
        self._rng = rng
        self._hz = wc.camera_hz
        self._exposure = wc.camera_params.exposure_s
        self._latency = wc.camera_latency_s
        self._jitter = wc.camera_latency_jitter_s
        self._drop = wc.camera_drop_prob
        self._clock = world.camera_clock
        layout = world.tag_layout
        self._tag_id = int(layout.carriage_id)
        self._offset = tuple(float(v) for v in layout.carriage_offset_mm)
        self._t0 = world.time_s
        self._index = 0
        self._wait: list[TagObservationRecord] = []
        self._ready: list[TagObservationRecord] = []
        self._next_due = math.inf
        self._next_exposure_end = self._mid(0) + self._exposure / 2.0

    def _mid(self, index: int) -> float:
        return self._t0 + self._exposure / 2.0 + index / self._hz

    def _after_step(self, now: float, history: _History) -> None:
        if now + 1e-12 < self._next_exposure_end and now + 1e-12 < self._next_due:
            return
        half = self._exposure / 2.0
        while self._mid(self._index) + half <= now + 1e-12:
            idx = self._index
            self._index += 1
            t_mid = self._mid(idx)
            if self._rng.random() < self._drop:
                continue
            tx, ty = history.at(t_mid)
            nx, ny = (self._rng.normal(0.0, self.config.noise_mm, 2) if self.config.noise_mm > 0 else (0.0, 0.0))
            jitter = float(self._rng.normal(0.0, self._jitter)) if self._jitter > 0 else 0.0
            t_host = max(t_mid + self._latency + jitter, t_mid + half)
            self._wait.append(
                TagObservationRecord(t_host, self._clock.read(t_mid), idx, tx + self._offset[0] + float(nx),
                                     ty + self._offset[1] + float(ny), self._tag_id, t_mid, tx, ty)
            )
        self._next_exposure_end = self._mid(self._index) + half
        self._deliver(now)

    def _deliver(self, now: float) -> None:
        if not self._wait:
            self._next_due = math.inf
            return
        due = [o for o in self._wait if o.t_host_s <= now + 1e-12]
        if due:
            self._wait = [o for o in self._wait if o.t_host_s > now + 1e-12]
            self._ready.extend(sorted(due, key=lambda o: o.t_host_s))
        self._next_due = min((o.t_host_s for o in self._wait), default=math.inf)

    def drain(self) -> list[TagObservationRecord]:
        out, self._ready = self._ready, []
        return out

    def close(self) -> None:
        self._wait = []


class SimFrameSource:
    """Rendered camera frames of the World, delivered at their delivery time."""

    def __init__(self) -> None:
        self._wait: list[FrameRecord] = []
        self._ready: list[FrameRecord] = []

    def _ingest(self, frames: list) -> None:
        for f in frames:
            self._wait.append(FrameRecord(int(f.index), float(f.t_device_s), float(f.t_deliver_s), f.image,
                                          float(f.t_exposure_true_s), float(f.true_x_mm), float(f.true_y_mm)))

    def _deliver(self, now: float) -> None:
        due = [f for f in self._wait if f.t_host_s <= now + 1e-12]
        if due:
            self._wait = [f for f in self._wait if f.t_host_s > now + 1e-12]
            self._ready.extend(sorted(due, key=lambda f: f.t_host_s))

    def drain(self) -> list[FrameRecord]:
        out, self._ready = self._ready, []
        return out

    def close(self) -> None:
        self._wait = []


@dataclass
class _History:
    """The carriage's recent true path (ring buffer), for positions at past instants."""

    size: int = 2048
    t: np.ndarray = field(init=False)
    x: np.ndarray = field(init=False)
    y: np.ndarray = field(init=False)
    n: int = 0

    def __post_init__(self) -> None:
        self.t = np.zeros(self.size)
        self.x = np.zeros(self.size)
        self.y = np.zeros(self.size)

    def add(self, t: float, x: float, y: float) -> None:
        i = self.n % self.size
        self.t[i], self.x[i], self.y[i] = t, x, y
        self.n += 1

    def at(self, t_s: float) -> tuple[float, float]:
        m = min(self.n, self.size)
        order = (np.arange(m) + (self.n - m)) % self.size
        ts = self.t[order]
        return float(np.interp(t_s, ts, self.x[order])), float(np.interp(t_s, ts, self.y[order]))


# ---------------------------------------------------------------------------------------------
# the rig


class SimRig:
    """The lockstep driver: a World, the GRBL-like planner and the devices (module docstring)."""

    def __init__(
        self,
        world: World,
        *,
        gantry: GantryConfig | None = None,
        tactile: TactileConfig | None = None,
        poses: PoseConfig | None = None,
        seed: int = 0,
        record_truth: bool = True,
    ):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SimDeviceError(f"seed: expected a non-negative integer, got {seed!r}")
        self.world = world
        gcfg = gantry or GantryConfig()
        r_tac, r_pose = (np.random.default_rng(s) for s in np.random.SeedSequence([seed, 4711]).spawn(2))
        self.planner = LookAhead(gcfg.motion_limits(), world.carriage_mm())
        self._t_target = world.time_s
        self._history = _History()
        self._history.add(world.time_s, *world.carriage_mm())
        self._record = record_truth
        self._truth_t: list[float] = [world.time_s]
        self._truth_x: list[float] = [world.carriage_mm()[0]]
        self._truth_y: list[float] = [world.carriage_mm()[1]]
        self.gantry = SimGantry(self, gcfg, world.workspace_mm)
        self.tactile = SimTactile(tactile or TactileConfig(), r_tac)
        self.camera_on = bool(world.config.camera)
        self.poses: SimPoseSource | None = None if self.camera_on else SimPoseSource(world, poses or PoseConfig(), r_pose)
        self.frames: SimFrameSource | None = SimFrameSource() if self.camera_on else None
        self.steps = 0

    @property
    def time_s(self) -> float:
        """Simulated time: the host clock of the lockstep devices."""
        return self.world.time_s

    def step(self) -> None:
        """One physics step: host logic, motion, contact."""
        w = self.world
        now = w.time_s
        self.gantry._tick(now)
        self.planner.step(w.dt_s)
        x, y = self.planner.position_mm
        w.step(x, y)
        t = w.time_s
        self.steps += 1
        self._history.add(t, x, y)
        if self._record:
            self._truth_t.append(t)
            self._truth_x.append(x)
            self._truth_y.append(y)
        self.gantry._after_step(t)
        if self.poses is not None:
            self.poses._after_step(t, self._history)

    def advance(self, dt_s: float) -> None:
        """Run whole physics steps until simulated time reaches (previous target + dt_s)."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise SimDeviceError(f"advance: dt_s must be >= 0 and finite, got {dt_s!r}")
        self._t_target += dt_s
        dt = self.world.dt_s
        n = math.floor((self._t_target - self.world.time_s) / dt + 1e-6)
        poll_every = max(1, round(0.01 / dt))
        for i in range(n):
            self.step()
            if (i + 1) % poll_every == 0 or i == n - 1:
                self._poll()

    def _poll(self) -> None:
        now = self.world.time_s
        self.tactile._ingest(self.world.poll_tactile())
        self.tactile._deliver(now)
        if self.frames is not None:
            self.frames._ingest(self.world.poll_frames())
            self.frames._deliver(now)

    def run_until_idle(self, timeout_s: float = 60.0, chunk_s: float = 0.05) -> float:
        """Advance until the gantry is idle; returns the simulated time spent."""
        t0 = self.time_s
        while self.gantry.busy():
            if self.time_s - t0 > timeout_s:
                raise SimDeviceError(f"run_until_idle: the gantry is still busy after {timeout_s} s")
            self.advance(chunk_s)
        return self.time_s - t0

    def truth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The carriage's true path: time, x, y at every physics step (if recorded)."""
        return np.array(self._truth_t), np.array(self._truth_x), np.array(self._truth_y)

    def close(self) -> None:
        self.gantry.close()
        self.tactile.close()
        if self.poses is not None:
            self.poses.close()
        if self.frames is not None:
            self.frames.close()
        self.world.close()
