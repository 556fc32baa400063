"""The `Grbl` device: a GRBL 1.1 gantry driven over a byte transport, safe by default.

Threads: a reader (parses every line, stamps it with host time), a poller (`?` at `poll_hz`,
and the watchdogs), and one streamer per `follow()` / `move_to()`. All writes go through one
lock. The scene frame is GRBL's work coordinate frame (WPos = MPos - WCO): set the G54 zero at
the token's lower-left corner.

Safety:
- every target is checked against the workspace before anything is sent (WorkspaceError);
- jog segments are paced by the plan's clock with `lookahead_s` of motion queued, so that a
  cancel takes effect within the deceleration distance and a dead host stops the machine within
  that much motion (GRBL always plans to a stop at the end of its queue);
- any `error:N` on a motion line or any `ALARM:N` latches a fault: jog cancel, wait for the
  lines still in flight, jog cancel again, then feed hold; the typed exception is raised from
  the next call (busy(), wait(), follow(), ...); records received before it stay drainable;
- watchdogs: no status report for `status_timeout_s`, a stream that stops being fed for
  `stream_watchdog_s`, a missing `ok` for `reply_timeout_s`, and (optional) a host loop that
  has not called into the driver for `host_watchdog_s` while the machine moves;
- a disconnect is a fault (GrblDisconnected), never a hang; the context manager stops and
  closes on exit and on exception.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from opt.segments import PaceKeeper, plan_segments
from rig.grbl import protocol as P
from rig.grbl.errors import (
    GrblAlarm,
    GrblConfigError,
    GrblDisconnected,
    GrblError,
    GrblFault,
    GrblFirmwareError,
    GrblInterrupted,
    GrblPositionUnknown,
    GrblProtocolError,
    GrblTimeout,
    GrblWatchdog,
    PathError,
    WorkspaceError,
)
from rig.transport import TransportClosed

log = logging.getLogger(__name__)

TOKEN_MM = (0.0, 0.0, 145.0, 145.0)
IDLE_FLUSH_MARGIN_S = 0.1  # Idle this long before the last accepted jog was due: flushed
INCH_MM = 25.4


@dataclass(frozen=True)
class GrblConfig:
    """Settings of the driver (not of the machine: those come from `$$`)."""

    workspace_mm: tuple[float, float, float, float] | None = None
    """Reachable rectangle x0, y0, x1, y1 in the scene (work) frame, mm. None: the 145 mm token
    intersected with the machine's travel."""
    poll_hz: float = 10.0
    """Status report rate (`?`), Hz (GRBL's interface.md: at most 5-10 Hz on an AVR)."""
    follow_poll_hz: float = 20.0
    """Status report rate while a path is streamed, Hz: the queue bound counts GRBL's planner
    blocks from the last `Bf:`, and at 10 Hz the count is stale by up to 7 short segments (the
    loop's plans stalled on the virtual rig at 10 Hz; docs/rig.md)."""
    segment_s: float = 0.05
    """Duration of one jog segment of a followed path, s."""
    lookahead_s: float = 0.25
    """Motion sent ahead of the plan's clock, s (keeps GRBL's planner shallow)."""
    max_queued_blocks: int = P.PLANNER_BLOCKS
    """Never more than this many jog blocks in GRBL's planner (counted from `Bf:`, which is up
    to one poll period stale, plus the jogs answered since); at GRBL's own 15 no bound of the
    driver's: GRBL's planner fills and the next lines wait in its receive buffer (character
    counting). The motion queued is bounded by `lookahead_s` of the plan in any case. A bound
    binds where segments are short (curves), where GRBL needs queued path to plan through them:
    8 blocks of 15 ms slowed it on tight curves (4.6 mm rms against 1.2 mm with 14 on the
    emulator), and the stale count of 20 Hz reports costs up to 5 blocks of 10 ms."""
    rx_buffer_bytes: int = P.RX_BUFFER_BYTES
    """GRBL's serial receive buffer; lines in flight never exceed rx_buffer_bytes - 1."""
    banner_timeout_s: float = 2.5
    """Wait for the banner after opening (DTR reset) or a soft reset, s."""
    reset_on_connect: str = "auto"
    """'auto' (soft reset at once on pseudo-terminals and sockets, else wait for the DTR-reset
    banner and soft-reset if none), 'wait', 'soft' or 'none' (assume a running controller)."""
    reply_timeout_s: float = 2.0
    """A line without `ok`/`error` after this long is a fault, s."""
    homing_timeout_s: float = 120.0
    """`$H` may take this long, s."""
    status_timeout_s: float = 0.6
    """No status report for this long (outside homing) is a fault, s."""
    stream_watchdog_s: float = 0.5
    """A path whose next segment is this overdue is cancelled, s."""
    host_watchdog_s: float | None = None
    """If set: cancel motion when the host has not called the driver for this long, s."""
    safe_feed_mm_min: float = 1500.0
    """Feed of `move_to` when none is given, mm/min."""
    start_tolerance_mm: float = 1.0
    """A followed path must start within this distance of the current position, mm."""
    speed_tolerance: float = 0.05
    """A path may exceed the machine's max rate by this fraction (resampling), else refused."""
    envelope_mm: tuple[float, float, float, float] | None = None
    """Override of the soft-limit box in machine coordinates (else from $130/$131 and $I)."""
    max_garbage_lines: int = 0
    """Unparseable lines (other than status reports) tolerated after connecting before it is a
    fault."""
    max_bad_status: int = 3
    """Unparseable status reports (`<...` lines) are skipped and counted; more than this many
    within `bad_status_window_s` is a fault (a noisy link)."""
    bad_status_window_s: float = 1.0
    """The window of `max_bad_status`, s."""
    lost_ok_s: float = 0.3
    """A line still unanswered this long after it was sent, while three status reports in a
    row show GRBL's receive buffer empty and a planner block free, lost its `ok` on the link:
    it counts as answered (`n_lost_ok`) instead of a reply timeout, s."""
    report_buffer_state: bool = True
    """Set `$10` bit 1 at connect when it is clear (stock X-Carve: `$10=1`), so that status
    reports carry `Bf:` and the planner queue can be bounded; restored on close."""
    edge_margin_mm: float = 0.05
    """The workspace stays this far inside the soft-limit box, so that GRBL's float32 check
    never refuses a target on the edge (error:15), mm."""
    idle_settle_s: float = 0.0
    """`wait_idle` also waits this long after Idle, s."""
    smooth_paths: bool = True
    """Join a path's knots by a cubic spline and shorten segments where the path turns, so that
    GRBL's junction deviation ($11) does not slow the machine at every knot."""
    min_segment_s: float = 0.010
    """Shortest jog segment of a smoothed path, s. With $11 = delta, GRBL corners without slowing
    at up to sqrt(8 a delta) / min_segment_s of normal acceleration: 630 mm/s^2 at 10 ms,
    $11=0.010 and 500 mm/s^2 (420 at 15 ms, below the plans' 500)."""
    keep_pace: bool = True
    """Keep GRBL on the plan's clock: scale the feeds of the segments still to be sent by the
    executed path's delay behind the plan, measured from the status reports
    (`opt.segments.PaceKeeper`), so that the delay stays constant."""
    pace_time_constant_s: float = 1.0
    """How fast the pace keeper removes a change of the delay, s."""
    pace_max_factor: float = 1.15
    """The pace keeper never asks more than this multiple of a segment's planned feed (nor
    more than $110/$111)."""

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, msg: str) -> None:
            if not ok:
                raise GrblConfigError(f"GrblConfig.{name}: {msg}")

        for name in ("poll_hz", "follow_poll_hz", "segment_s", "lookahead_s", "banner_timeout_s", "reply_timeout_s",
                     "homing_timeout_s", "status_timeout_s", "stream_watchdog_s", "safe_feed_mm_min",
                     "start_tolerance_mm"):
            v = getattr(self, name)
            need(isinstance(v, int | float) and math.isfinite(v) and v > 0, name,
                 f"must be a positive number, got {v!r}")
        need(self.poll_hz <= 100, "poll_hz", "more than 100 Hz starves the controller")
        need(self.follow_poll_hz <= 100, "follow_poll_hz", "more than 100 Hz starves the controller")
        need(self.segment_s >= 0.01, "segment_s", "GRBL needs >= 10 ms per jog block")
        need(self.lookahead_s >= self.segment_s, "lookahead_s", "must be >= segment_s")
        need(1 <= self.max_queued_blocks <= P.PLANNER_BLOCKS, "max_queued_blocks",
             f"must be 1..{P.PLANNER_BLOCKS}")
        need(32 <= self.rx_buffer_bytes <= 4096, "rx_buffer_bytes", "must be 32..4096")
        need(self.reset_on_connect in ("auto", "wait", "soft", "none"), "reset_on_connect",
             "must be 'auto', 'wait', 'soft' or 'none'")
        need(self.host_watchdog_s is None or self.host_watchdog_s > 0, "host_watchdog_s",
             "must be positive or None")
        need(self.speed_tolerance >= 0, "speed_tolerance", "must be >= 0")
        need(self.max_garbage_lines >= 0, "max_garbage_lines", "must be >= 0")
        need(self.max_bad_status >= 0, "max_bad_status", "must be >= 0")
        need(math.isfinite(self.pace_time_constant_s) and self.pace_time_constant_s > 0,
             "pace_time_constant_s", f"must be a positive number, got {self.pace_time_constant_s!r}")
        need(math.isfinite(self.pace_max_factor) and 1.0 <= self.pace_max_factor <= 2.0,
             "pace_max_factor", f"must be 1..2, got {self.pace_max_factor!r}")
        for name in ("bad_status_window_s", "lost_ok_s"):
            v = getattr(self, name)
            need(math.isfinite(v) and v > 0, name, f"must be a positive number, got {v!r}")
        need(math.isfinite(self.edge_margin_mm) and 0 <= self.edge_margin_mm < 5, "edge_margin_mm",
             f"must be 0..5 mm, got {self.edge_margin_mm!r}")
        need(self.status_timeout_s > 1.0 / self.poll_hz, "status_timeout_s",
             "must be longer than one poll period")
        for name in ("workspace_mm", "envelope_mm"):
            box = getattr(self, name)
            if box is not None:
                need(len(box) == 4 and all(math.isfinite(v) for v in box), name,
                     "must be four finite numbers x0, y0, x1, y1")
                need(box[2] > box[0] and box[3] > box[1], name, f"is empty: {box!r}")


@dataclass(frozen=True)
class GrblLimits:
    """What the planner may ask of this machine (satisfies hapctl.devices.GantryLimits)."""

    vmax_mm_s: tuple[float, float]
    amax_mm_s2: tuple[float, float]
    workspace_mm: tuple[float, float, float, float]


@dataclass(slots=True)
class GrblCommand:
    """One motion line as sent (satisfies hapctl.devices.GantryCommand)."""

    t_host_s: float  # host time the line was written
    t_due_s: float  # host time the plan meant the machine to reach (x_mm, y_mm)
    x_mm: float
    y_mm: float
    feed_mm_min: float
    line: str
    t_ack_s: float = math.nan  # host time of its `ok`


@dataclass(frozen=True, slots=True)
class GrblStatus:
    """One status report (satisfies hapctl.devices.GantryStatus). Positions in the scene (work)
    frame, mm."""

    t_host_s: float  # host receive time
    state: str
    x_mm: float
    y_mm: float
    z_mm: float
    feed_mm_min: float
    substate: int | None = None
    planner_free: int | None = None
    rx_free: int | None = None
    raw: str = ""


@dataclass(frozen=True)
class TrackingStats:
    """Commanded versus reported position over a followed path."""

    n_reports: int
    rms_mm: float
    max_mm: float
    p95_mm: float
    lag_s: float  # the delay of reported behind plan that minimises the RMS error
    rms_at_lag_mm: float
    duration_s: float  # from the first segment sent to Idle

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class _Pending:
    line: str
    nbytes: int
    t_sent: float
    kind: str  # "motion", "command", "setting"
    record: GrblCommand | None = None
    done: threading.Event = field(default_factory=threading.Event)
    reply: P.Reply | None = None
    captured: list[P.Reply] = field(default_factory=list)
    timeout_s: float = 2.0


class _ResetWhileWaiting(GrblProtocolError):
    pass


def _is_pty(port: str) -> bool:
    return port.startswith("/dev/pts/") or "://" in port


def tracking_stats(
    t_plan: np.ndarray,
    x_plan: np.ndarray,
    y_plan: np.ndarray,
    t0_host_s: float,
    status: Sequence[Any],
    *,
    t_end_host_s: float | None = None,
    max_lag_s: float = 0.5,
) -> TrackingStats:
    """Error between the plan (times from 0, started at host time t0) and status reports."""
    t_rep = np.array([s.t_host_s for s in status], dtype=float)
    if t_end_host_s is None:
        t_end_host_s = t0_host_s + float(t_plan[-1])
    keep = (t_rep >= t0_host_s) & (t_rep <= t_end_host_s)
    t_rep = t_rep[keep]
    xr = np.array([s.x_mm for s in status], dtype=float)[keep]
    yr = np.array([s.y_mm for s in status], dtype=float)[keep]
    duration = t_end_host_s - t0_host_s
    if t_rep.size == 0:
        nan = math.nan
        return TrackingStats(0, nan, nan, nan, nan, nan, duration)

    def err(lag: float) -> np.ndarray:
        tt = t_rep - t0_host_s - lag
        return np.hypot(xr - np.interp(tt, t_plan, x_plan), yr - np.interp(tt, t_plan, y_plan))

    e0 = err(0.0)
    lags = np.arange(0.0, max_lag_s + 1e-9, 0.005)
    rms = np.array([np.sqrt(np.mean(err(lag) ** 2)) for lag in lags])
    best = int(np.argmin(rms))
    return TrackingStats(
        n_reports=int(t_rep.size),
        rms_mm=float(np.sqrt(np.mean(e0**2))),
        max_mm=float(e0.max()),
        p95_mm=float(np.percentile(e0, 95)),
        lag_s=float(lags[best]),
        rms_at_lag_mm=float(rms[best]),
        duration_s=float(duration),
    )


class Grbl:
    """A GRBL 1.1 gantry. Satisfies hapctl.devices.Gantry structurally.

    `Grbl(transport, config)` then `connect()` (or use `Grbl.open(port)` / a `with` block).
    """

    def __init__(
        self,
        transport: Any,
        config: GrblConfig | None = None,
        *,
        port_name: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.transport = transport
        self.config = config or GrblConfig()
        self.port_name = port_name
        self._clock = clock
        self._wlock = threading.Lock()
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._pending: collections.deque[_Pending] = collections.deque()
        self._status_buf: list[GrblStatus] = []
        self._command_buf: list[GrblCommand] = []
        self._follow_status: list[GrblStatus] = []
        self._messages: collections.deque[tuple[float, str]] = collections.deque(maxlen=200)
        self._fault: GrblFault | None = None
        self._fault_raised = False
        self._stop_done = threading.Event()
        self._closing = False
        self._connected = False
        self._banner: P.Banner | None = None
        self._banner_event = threading.Event()
        self._expect_banner = False
        self._reader: threading.Thread | None = None
        self._poller: threading.Thread | None = None
        self._streamer: threading.Thread | None = None
        self._stream_cancel = threading.Event()
        self._homing = False
        self._line_no = 0  # received-line counter (wire order)
        self._last_ok_line_no = -1
        self._last_status: GrblStatus | None = None
        self._last_status_line_no = -1
        self._last_status_planner_free: int | None = None
        self._acks_since_status = 0
        self._t_last_status = math.nan
        self._t_last_host_call = clock()
        self._wco: tuple[float, float, float] | None = None
        self._garbage = 0
        self.n_garbage_lines = 0
        self.settings: P.MachineSettings | None = None
        self.build_options: P.BuildOptions | None = None
        self.build_version: P.Version | None = None
        self.alarm_on_connect = False
        self._alarm_expected = False  # in Alarm by reset/power-up: refuse motion, do not latch
        self._first_status_pending = True
        self._planner_blocks = P.PLANNER_BLOCKS
        self.envelope_source = ""
        self._limits: GrblLimits | None = None
        self._envelope_machine: tuple[float, float, float, float] | None = None
        self._follow_plan: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._follow_t0 = math.nan
        self._follow_t_end = math.nan
        self._motion_active = False
        self.last_tracking: TrackingStats | None = None
        self.tracking_history: list[TrackingStats] = []  # every path followed to its end
        self._position_known = False  # after a power-up or reset: not until $H or confirmation
        self._keep_position_on_banner = False  # a reset the driver made from rest
        self._silenced = False  # after an unexpected reset: send nothing more
        self.n_bad_status = 0
        self._bad_status_times: collections.deque[float] = collections.deque()
        self.n_lost_ok = 0
        self._drained_reports = 0
        self._restore_status_mask: int | None = None
        self._path_first_ok_line_no: int | None = None  # during follow(): the first motion ok
        self._path_all_sent = False
        self._last_acked_due = -math.inf  # host time the latest accepted jog was due to end
        self._pace: PaceKeeper | None = None

    # ------------------------------------------------------------------ opening / closing

    @classmethod
    def open(cls, port: str, config: GrblConfig | None = None, baudrate: int = 115200) -> Grbl:
        """Open a serial port (path or pyserial URL) and connect."""
        from rig.transport import SerialTransport

        transport = SerialTransport(port, baudrate)
        dev = cls(transport, config, port_name=port)
        dev.connect()
        return dev

    def __enter__(self) -> Grbl:
        if not self._connected:
            self.connect()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            if self._connected and self._fault is None:
                self.stop()
        finally:
            self.close()

    def connect(self) -> None:
        """Reset handling, firmware check, `$$` -> limits, first status, start polling.
        On failure the threads are stopped and the transport closed before the error is raised."""
        try:
            self._connect()
        except BaseException:
            self.close()
            raise

    def _connect(self) -> None:
        cfg = self.config
        self._reader = threading.Thread(target=self._read_loop, name="grbl-reader", daemon=True)
        self._reader.start()
        mode = cfg.reset_on_connect
        if mode == "auto":
            mode = "soft" if _is_pty(self.port_name) else "wait"
        if mode == "wait":
            if not self._banner_event.wait(cfg.banner_timeout_s):
                mode = "soft"
        if mode == "soft":
            self._soft_reset_and_wait()
        self._raise_fault()
        self._sync()
        if mode != "none":
            assert self._banner is not None
            if not P.supported_version(self._banner.version):
                raise GrblFirmwareError(
                    f"{self.port_name or 'controller'} runs Grbl {self._banner.version}; "
                    "this driver speaks GRBL 1.1 only"
                )
        settings = [r for r in self.query("$$") if isinstance(r, P.Setting)]
        ms = P.MachineSettings.from_replies(settings)
        try:
            ms.check_complete()
        except KeyError as exc:
            raise GrblFirmwareError(f"incomplete $$ settings: {exc.args[0]}") from None
        self.settings = ms
        mask = int(ms.values.get(10, 1))
        if self.config.report_buffer_state and not mask & 2:
            # no Bf: in status reports (stock $10=1): ask for it, restore the mask on close
            self.query(P.setting_line(10, mask | 2))
            self._restore_status_mask = mask
            self.settings = P.MachineSettings({**ms.values, 10: float(mask | 2)})
            log.info("$10=%d has no buffer state: set $10=%d until close", mask, mask | 2)
        try:
            info = self.query("$I")
        except GrblError:
            info = []  # a controller without $I: assume no build options
        for r in info:
            if isinstance(r, P.BuildOptions):
                self.build_options = r
            elif isinstance(r, P.Version):
                self.build_version = r
        if self.build_options is not None and self.build_options.planner_blocks:
            self._planner_blocks = self.build_options.planner_blocks
        self._connected = True
        self._poller = threading.Thread(target=self._poll_loop, name="grbl-poller", daemon=True)
        self._poller.start()
        self._wait_first_status()
        self._limits = self._derive_limits()

    def _soft_reset_and_wait(self) -> None:
        self._banner_event.clear()
        self._banner = None
        with self._lock:
            self._expect_banner = True
        self._write(P.SOFT_RESET)
        if not self._banner_event.wait(self.config.banner_timeout_s):
            self._raise_fault()
            raise GrblTimeout(
                f"no GRBL banner from {self.port_name or 'the controller'} within "
                f"{self.config.banner_timeout_s:.1f} s of a soft reset (wrong port or baud rate?)"
            )

    def _sync(self, attempts: int = 3) -> None:
        """An empty line answered by `ok`: the controller is past any reset still in flight (a
        banner from before the soft reset can arrive after it)."""
        for _ in range(attempts):
            p = self._send_line("", "command", timeout_s=1.0)
            try:
                self._await(p)
                return
            except _ResetWhileWaiting:
                # the line may have reached the controller after its reset: its `ok` can still
                # come. Let it arrive while nothing is pending (it is dropped), then sync again.
                time.sleep(0.2)
                continue
        raise GrblProtocolError("the controller keeps resetting while connecting")

    def _wait_first_status(self) -> None:
        deadline = self._clock() + max(1.0, 4.0 / self.config.poll_hz)
        with self._cond:
            while self._last_status is None or self._wco is None:
                self._raise_fault()
                left = deadline - self._clock()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.05))
        if self._last_status is None:
            raise GrblTimeout("no status report after connecting")
        if self._wco is None:
            log.warning("no WCO in the first status reports: assuming work offset 0")
            self._wco = (0.0, 0.0, 0.0)
        if self._last_status.state == "Alarm":
            self.alarm_on_connect = True
            self._alarm_expected = True

    def _derive_limits(self) -> GrblLimits:
        ms = self.settings
        assert ms is not None
        force_origin = bool(self.build_options and "Z" in self.build_options.codes)
        wco = self._wco or (0.0, 0.0, 0.0)
        env_m = self.config.envelope_mm or P.machine_envelope_mm(ms, force_origin)
        self.envelope_source = "config" if self.config.envelope_mm else "$130/$131, $I, $23"
        st = self._last_status
        if self.config.envelope_mm is None and st is not None:
            # Soft limits keep a homed machine inside its box. A position outside the box the
            # build options imply, but inside the mirrored one, means the firmware was built the
            # other way (HOMING_FORCE_SET_ORIGIN not reported): believe the machine.
            m = (st.x_mm + wco[0], st.y_mm + wco[1])
            box = [(env_m[0], env_m[2]), (env_m[1], env_m[3])]
            for axis, t in ((0, ms.travel_mm[0]), (1, ms.travel_mm[1])):
                lo, hi = box[axis]
                if not (lo - 0.5 <= m[axis] <= hi + 0.5):
                    alt = (0.0, t) if lo < 0 else (-t, 0.0)
                    if alt[0] - 0.5 <= m[axis] <= alt[1] + 0.5:
                        box[axis] = alt
                        self.envelope_source = "inferred from the machine position"
            env_m = (box[0][0], box[1][0], box[0][1], box[1][1])
        self._envelope_machine = env_m
        env = (env_m[0] - wco[0], env_m[1] - wco[1], env_m[2] - wco[0], env_m[3] - wco[1])
        eps = 1e-6
        mg = self.config.edge_margin_mm  # GRBL compares float32 targets: stay off the edge
        inner = (env[0] + mg, env[1] + mg, env[2] - mg, env[3] - mg)
        if self.config.workspace_mm is not None:
            ws = self.config.workspace_mm
            if ws[0] < env[0] - eps or ws[1] < env[1] - eps or ws[2] > env[2] + eps or ws[3] > env[3] + eps:
                raise GrblConfigError(
                    f"workspace {ws} (scene/work frame) is outside the machine's travel {env} "
                    f"($130/$131 with work offset {wco[:2]})"
                )
            ws = (max(ws[0], inner[0]), max(ws[1], inner[1]), min(ws[2], inner[2]), min(ws[3], inner[3]))
        else:
            ws = (max(TOKEN_MM[0], inner[0]), max(TOKEN_MM[1], inner[1]),
                  min(TOKEN_MM[2], inner[2]), min(TOKEN_MM[3], inner[3]))
            if not (ws[2] > ws[0] and ws[3] > ws[1]):
                raise GrblConfigError(
                    f"the 145 mm token does not overlap the machine's travel {env} in the work "
                    "frame: set the G54 zero at the token's lower-left corner, or give workspace_mm"
                )
        vmax = ms.vmax_mm_s
        amax = ms.amax_mm_s2
        if not all(v > 0 for v in (*vmax, *amax)):
            raise GrblConfigError(f"$110/$111 and $120/$121 must be positive, got {vmax}, {amax}")
        return GrblLimits(vmax_mm_s=vmax, amax_mm_s2=amax, workspace_mm=tuple(float(v) for v in ws))  # type: ignore[arg-type]

    def close(self) -> None:
        """Stop the threads and close the transport (does not move the machine); restores `$10`
        if connect() changed it and the machine is at rest."""
        if self._fault is not None and self._connected:
            self._stop_done.wait(2.0)  # let the stop sequence reach the machine first
        if self._restore_status_mask is not None and self._connected and not self._closing:
            self._restore_mask()
        self._closing = True
        self._stream_cancel.set()
        # join every thread before closing the port: a reader still inside read() on a closed
        # (and reused) file descriptor would steal another port's bytes
        for th in (self._streamer, self._poller, self._reader):
            if th is not None and th is not threading.current_thread():
                th.join(timeout=2.0)
        try:
            self.transport.close()
        except Exception:
            pass
        self._connected = False
        with self._cond:
            self._cond.notify_all()

    def _restore_mask(self) -> None:
        mask, self._restore_status_mask = self._restore_status_mask, None
        st = self._last_status
        if (mask is None or self._silenced or isinstance(self._fault, GrblDisconnected)
                or st is None or st.state not in ("Idle", "Alarm")):
            log.warning("$10 left at its connect-time change (machine not at rest or link lost)")
            return
        fault, self._fault = self._fault, None  # a latched fault must not block the restore
        try:
            self._wait_pending_resolved(1.0)
            self._await(self._send_line(P.setting_line(10, mask), "setting", timeout_s=1.0))
        except Exception as exc:
            log.warning("could not restore $10=%d: %s", mask, exc)
        finally:
            if self._fault is None:
                self._fault = fault

    # ------------------------------------------------------------------ Gantry protocol

    @property
    def limits(self) -> GrblLimits:
        if self._limits is None:
            raise GrblConfigError("not connected: limits come from the machine's $$ settings")
        return self._limits

    @property
    def envelope_mm(self) -> tuple[float, float, float, float]:
        """The machine's travel in the scene (work) frame."""
        env = self._envelope_machine
        wco = self._wco or (0.0, 0.0, 0.0)
        if env is None:
            raise GrblConfigError("not connected")
        return (env[0] - wco[0], env[1] - wco[1], env[2] - wco[0], env[3] - wco[1])

    def position_mm(self) -> tuple[float, float]:
        self._host_call()
        st = self._last_status
        if st is None:
            raise GrblConfigError("no status report received yet")
        return st.x_mm, st.y_mm

    @property
    def firmware(self) -> str:
        """The version in the banner ("1.1h"), or "" before one was seen."""
        return self._banner.version if self._banner is not None else ""

    @property
    def state(self) -> str:
        st = self._last_status
        return st.state if st is not None else "Unknown"

    @property
    def last_status(self) -> GrblStatus | None:
        return self._last_status

    @property
    def fault(self) -> GrblFault | None:
        return self._fault

    @property
    def position_known(self) -> bool:
        """False after connecting (the port open's DTR reset clears GRBL's position) and after
        any reset the driver did not make from rest, until home() or confirm_position()."""
        return self._position_known

    def confirm_position(self) -> tuple[float, float]:
        """On a machine without homing ($22=0): accept GRBL's reported position as true (the
        user has checked the carriage against the work zero). Returns the position assumed, in
        the work frame. With homing enabled, home() instead (GrblConfigError)."""
        if self.settings is not None and self.settings.homing:
            raise GrblConfigError("homing is enabled ($22=1): home the machine ($H) instead of "
                                  "confirming its position")
        st = self._last_status
        if st is None:
            raise GrblConfigError("no status report received yet")
        if st.state == "Alarm":
            raise GrblAlarm(None, "the machine is in the Alarm state: unlock ($X) first")
        self._position_known = True
        log.warning("position confirmed by the user: work (%.3f, %.3f) mm", st.x_mm, st.y_mm)
        return st.x_mm, st.y_mm

    def drain_status(self) -> list[GrblStatus]:
        self._host_call()
        with self._lock:
            out, self._status_buf = self._status_buf, []
        return out

    def drain_commands(self) -> list[GrblCommand]:
        self._host_call()
        with self._lock:
            out, self._command_buf = self._command_buf, []
        return out

    def messages(self) -> list[tuple[float, str]]:
        """Feedback messages ([MSG:...] and the like) received, with host times."""
        with self._lock:
            return list(self._messages)

    def busy(self) -> bool:
        """True while a path or move is executing. Raises the latched fault, if any."""
        self._host_call()
        self._raise_fault()
        with self._lock:
            return self._busy_locked()

    def _busy_locked(self) -> bool:
        if self._streamer is not None and self._streamer.is_alive():
            return True
        if any(p.kind == "motion" for p in self._pending):
            return True
        st = self._last_status
        if st is None:
            return True
        if self._last_status_line_no < self._last_ok_line_no:
            return True  # no report generated after the last motion's ok yet
        return st.state in P.MOVING_STATES or (st.state == "Hold" and st.substate == 1)

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until not busy; raises the latched fault, or GrblTimeout."""
        deadline = None if timeout_s is None else self._clock() + timeout_s
        with self._cond:
            while True:
                self._host_call()
                self._raise_fault()
                if not self._busy_locked():
                    break
                if deadline is not None and self._clock() > deadline:
                    raise GrblTimeout(f"machine still busy after {timeout_s:.1f} s")
                self._cond.wait(0.05)
        if self.config.idle_settle_s > 0:
            time.sleep(self.config.idle_settle_s)

    wait_idle = wait

    def move_to(self, x_mm: float, y_mm: float, feed_mm_min: float | None = None) -> None:
        """Start a straight jog to (x, y) in the scene frame; returns once the line is written."""
        self._host_call()
        self._raise_fault()
        feed = self.config.safe_feed_mm_min if feed_mm_min is None else float(feed_mm_min)
        if not (math.isfinite(feed) and feed > 0):
            raise PathError(f"feed must be a positive number of mm/min, got {feed_mm_min!r}")
        vmax = min(self.limits.vmax_mm_s) * 60.0
        feed = min(feed, vmax)
        self._check_target(x_mm, y_mm)
        self._require_no_stream()
        self._require_motion_allowed()
        x0, y0 = self.position_mm()
        dist = math.hypot(x_mm - x0, y_mm - y0)
        line = P.jog_line(x_mm, y_mm, feed)
        t = self._clock()
        duration = _move_time(dist, feed / 60.0, min(self.limits.amax_mm_s2))
        rec = GrblCommand(t, t + duration, float(x_mm), float(y_mm), feed, line)
        with self._lock:
            self._motion_active = True
        self._send_line(line, "motion", rec, due_after_s=duration)

    def follow(self, t_s: Any, x_mm: Any, y_mm: Any) -> None:
        """Start following a planned path (times from 0) as short `$J=` segments; returns at once."""
        self._host_call()
        self._raise_fault()
        self._require_no_stream()
        self._require_motion_allowed()
        with self._lock:
            if self._busy_locked():
                raise PathError("the machine is still moving: wait() before following a path")
        t, x, y = self._check_path(t_s, x_mm, y_mm)
        segs = self._segments(t, x, y)
        pace = None
        if self.config.keep_pace and segs:
            pace = PaceKeeper(segs, float(x[0]), float(y[0]),
                              time_constant_s=self.config.pace_time_constant_s,
                              max_factor=self.config.pace_max_factor)
        self._stream_cancel.clear()
        with self._lock:
            self._follow_plan = (t - t[0], x, y)
            self._follow_status = []
            self._follow_t0 = math.nan
            self._follow_t_end = math.nan
            self._motion_active = True
            self.last_tracking = None
            self._pace = pace
        self._streamer = threading.Thread(
            target=self._stream_loop, args=(segs,), name="grbl-streamer", daemon=True
        )
        self._streamer.start()

    def _segments(self, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> list[tuple[float, float, float, float, float]]:
        cfg = self.config
        if cfg.smooth_paths and self.settings is not None:
            segs = plan_segments(
                t, x, y, cfg.segment_s, smooth=True, min_segment_s=cfg.min_segment_s,
                junction_accel_mm_s2=min(self.limits.amax_mm_s2),
                junction_deviation_mm=self.settings.junction_deviation_mm,
                workspace_mm=self.limits.workspace_mm,
            )
            # GRBL's max rate is per axis ($110/$111): a diagonal may run faster along the path
            tol = 1.0 + cfg.speed_tolerance
            vx_max, vy_max = (v * tol for v in self.limits.vmax_mm_s)
            px, py, ok = float(x[0]), float(y[0]), bool(segs)
            for ts, te, sx, sy, _feed in segs:
                if abs(sx - px) > vx_max * (te - ts) or abs(sy - py) > vy_max * (te - ts):
                    ok = False
                    break
                px, py = sx, sy
            if ok:
                return segs
            log.info("smoothed path would exceed $110/$111: streaming the plain path")
        return plan_segments(t, x, y, cfg.segment_s)

    def stop(self) -> None:
        """Cancel motion: jog cancel (decelerates within the limits, flushes GRBL's queue)."""
        self._host_call()
        self._stream_cancel.set()
        if self._streamer is not None and self._streamer is not threading.current_thread():
            self._streamer.join(timeout=2.0)
        if self._closing or self._silenced or isinstance(self._fault, GrblDisconnected):
            return
        try:
            self._stop_motion()
        finally:
            with self._lock:
                self._motion_active = False

    def tracking(self) -> TrackingStats | None:
        """Tracking statistics of the last followed path (None before one finished)."""
        with self._lock:
            plan = self._follow_plan
            if plan is None or math.isnan(self._follow_t0):
                return None
            t_end = self._follow_t_end
            if math.isnan(t_end):
                t_end = self._clock()
            status = list(self._follow_status)
        return tracking_stats(plan[0], plan[1], plan[2], self._follow_t0, status,
                              t_end_host_s=t_end)

    # ------------------------------------------------------------------ machine commands

    def command(self, line: str, timeout_s: float | None = None) -> list[P.Reply]:
        """Send one line, wait for its reply; returns the push messages it produced.
        An `error:N` raises GrblError (not latched: the machine was not moving)."""
        return self.query(line, timeout_s)

    def query(self, line: str, timeout_s: float | None = None) -> list[P.Reply]:
        self._host_call()
        self._raise_fault()
        self._wait_pending_resolved(self.config.reply_timeout_s)
        p = self._send_line(line, "command", timeout_s=timeout_s)
        return self._await(p)

    def set_setting(self, number: int, value: float) -> None:
        """`$x=val`, sent alone and awaited (EEPROM writes drop serial bytes)."""
        line = P.setting_line(number, value)
        self._require_no_stream()
        if self.state not in ("Idle", "Alarm"):
            raise GrblConfigError(f"settings can only be written when Idle, not {self.state}")
        self.query(line)
        settings = [r for r in self.query("$$") if isinstance(r, P.Setting)]
        self.settings = P.MachineSettings.from_replies(settings)
        self._limits = self._derive_limits()

    def feed_hold(self) -> None:
        self._write(P.FEED_HOLD)

    def resume(self) -> None:
        """Cycle start `~` (after a feed hold). Refused while lines are still unanswered: GRBL
        would run them (jogs buffered behind a hold start moving on resume); reset() instead."""
        with self._lock:
            n = len(self._pending)
        if n:
            raise PathError(f"{n} line(s) still buffered in GRBL: resuming would run them; "
                            "reset() to flush them")
        self._write(P.CYCLE_START)

    def jog_cancel(self) -> None:
        self._write(P.JOG_CANCEL)

    def unlock(self) -> None:
        """`$X`: leave the Alarm state (position may be lost; homing is better)."""
        self.query("$X")
        self._wait_fresh_status()

    def _wait_fresh_status(self, timeout_s: float = 1.0) -> None:
        """Wait for a status report generated after everything received so far."""
        with self._cond:
            mark = self._line_no
            deadline = self._clock() + timeout_s
            while self._last_status_line_no <= mark:
                self._raise_fault()
                if self._clock() > deadline:
                    raise GrblTimeout("no status report after the command")
                self._cond.wait(0.02)

    def home(self) -> None:
        """`$H`: run the homing cycle (blocks until done)."""
        with self._lock:
            self._homing = True
        try:
            self.query("$H", timeout_s=self.config.homing_timeout_s)
        finally:
            with self._lock:
                self._homing = False
                self._t_last_status = self._clock()
        self._wait_fresh_status()
        self._position_known = True

    def check_mode(self, enable: bool) -> None:
        """`$C` toggles check mode; leaving it soft-resets the controller."""
        in_check = self.state == "Check"
        if enable == in_check:
            return
        if not enable:
            self._banner_event.clear()
            with self._lock:
                self._expect_banner = True
        self.query("$C")
        if not enable and not self._banner_event.wait(self.config.banner_timeout_s):
            raise GrblTimeout("no banner after leaving check mode")
        self._wait_state(lambda s: (s == "Check") == enable, 2.0)

    def reset(self) -> None:
        """Soft reset (0x18): stops at once (ALARM:3 if moving), flushes everything, clears a
        latched fault. The position stays known only if a report showed the machine at rest."""
        st = self._last_status
        at_rest = st is not None and (st.state == "Idle" or (st.state == "Hold" and st.substate == 0))
        keep = self._position_known and at_rest and not self._silenced
        self._stream_cancel.set()
        if self._streamer is not None and self._streamer is not threading.current_thread():
            self._streamer.join(timeout=2.0)
        with self._lock:
            for p in self._pending:  # flushed by the reset: they get no reply
                p.done.set()
            self._pending.clear()
            self._alarm_expected = True  # until a report after the reset says otherwise
            self._first_status_pending = True
            self._t_last_status = self._clock()
            self._fault = None
            self._fault_raised = False
            self._motion_active = False
            self._wco = None
            self._cond.notify_all()
        self._silenced = False
        self._soft_reset_and_wait()
        self._position_known = keep
        with self._cond:
            self._last_status = None
            deadline = self._clock() + 1.0
            while self._last_status is None and self._clock() < deadline:
                self._cond.wait(0.05)
        if self._wco is None:
            self._wco = (0.0, 0.0, 0.0)

    def clear_fault(self) -> None:
        """Forget a latched fault (after the user has dealt with it); the machine stays held."""
        with self._lock:
            self._fault = None
            self._fault_raised = False

    def _wait_state(self, pred: Callable[[str], bool], timeout_s: float) -> None:
        deadline = self._clock() + timeout_s
        with self._cond:
            while not (self._last_status is not None and pred(self._last_status.state)):
                self._raise_fault()
                if self._clock() > deadline:
                    raise GrblTimeout(f"machine did not reach the expected state (is {self.state})")
                self._cond.wait(0.05)

    # ------------------------------------------------------------------ checks

    def _host_call(self) -> None:
        self._t_last_host_call = self._clock()

    def _raise_fault(self) -> None:
        f = self._fault
        if f is not None:
            self._fault_raised = True
            raise f

    def _require_motion_allowed(self) -> None:
        st = self._last_status
        if st is not None and st.state == "Alarm":
            raise GrblAlarm(None, "the machine is in the Alarm state: home ($H) or unlock ($X) first")
        if st is not None and st.state in ("Hold", "Door", "Sleep", "Home"):
            raise GrblFault(f"the machine is in the {st.state} state: resume() or reset() first")
        if not self._position_known:
            if self.settings is not None and self.settings.homing:
                how = "home it first ($H; hapctl: --home, [rig] on_alarm = \"home\")"
            else:
                how = ("check the carriage against the work zero and confirm the position "
                       "(confirm_position(); hapctl: --unlock)")
            raise GrblPositionUnknown(
                "the machine's position is unknown after a reset (GRBL counts from wherever it "
                f"was reset): {how}; nothing was sent")

    def _require_no_stream(self) -> None:
        if self._streamer is not None and self._streamer.is_alive():
            raise PathError("a path is still being followed: stop() it or wait() first")

    def _check_target(self, x: float, y: float, where: str = "target") -> None:
        if not (math.isfinite(x) and math.isfinite(y)):
            raise WorkspaceError(f"{where} ({x!r}, {y!r}) is not finite")
        x0, y0, x1, y1 = self.limits.workspace_mm
        eps = 1e-6
        if not (x0 - eps <= x <= x1 + eps and y0 - eps <= y <= y1 + eps):
            raise WorkspaceError(
                f"{where} ({x:.3f}, {y:.3f}) mm is outside the workspace "
                f"x {x0:g}..{x1:g}, y {y0:g}..{y1:g} mm; nothing was sent"
            )

    def _check_path(self, t_s: Any, x_mm: Any, y_mm: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            t = np.asarray(t_s, dtype=float)
            x = np.asarray(x_mm, dtype=float)
            y = np.asarray(y_mm, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PathError(f"path arrays must be numeric: {exc}") from None
        if t.ndim != 1 or x.shape != t.shape or y.shape != t.shape:
            raise PathError(f"t, x, y must be 1-d of one length, got {t.shape}, {x.shape}, {y.shape}")
        if t.size < 2:
            raise PathError("a path needs at least two points")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise PathError("path contains NaN or infinite values")
        if not np.all(np.diff(t) > 0):
            i = int(np.argmax(~(np.diff(t) > 0)))
            raise PathError(f"path times must increase strictly (t[{i}]={t[i]}, t[{i + 1}]={t[i + 1]})")
        x0, y0, x1, y1 = self.limits.workspace_mm
        out = (x < x0 - 1e-6) | (x > x1 + 1e-6) | (y < y0 - 1e-6) | (y > y1 + 1e-6)
        if out.any():
            i = int(np.argmax(out))
            self._check_target(float(x[i]), float(y[i]), where=f"path point {i}")
        vx = np.abs(np.diff(x) / np.diff(t))
        vy = np.abs(np.diff(y) / np.diff(t))
        vmax = self.limits.vmax_mm_s
        tol = 1.0 + self.config.speed_tolerance
        for axis, v, vm in (("x", vx, vmax[0]), ("y", vy, vmax[1])):
            if v.max() > vm * tol:
                i = int(np.argmax(v))
                raise PathError(
                    f"path needs {v[i]:.1f} mm/s on {axis} between points {i} and {i + 1}; "
                    f"the machine is set to {vm:.1f} mm/s (${110 if axis == 'x' else 111})"
                )
        px, py = self.position_mm()
        d = math.hypot(x[0] - px, y[0] - py)
        if d > self.config.start_tolerance_mm:
            raise PathError(
                f"path starts at ({x[0]:.2f}, {y[0]:.2f}) mm but the machine is at "
                f"({px:.2f}, {py:.2f}) mm ({d:.2f} mm away): move_to() the start first"
            )
        return t, x, y

    # ------------------------------------------------------------------ sending

    def _write(self, data: bytes) -> None:
        err: GrblDisconnected | None = None
        with self._wlock:
            try:
                self.transport.write(data)
            except (TransportClosed, OSError) as exc:
                err = GrblDisconnected(f"{self.port_name or 'GRBL'}: link lost while writing: {exc}")
                cause: BaseException = exc
        if err is not None:  # outside the write lock (lock order: state lock, then write lock)
            self._set_fault(err, stop=False)
            raise err from cause

    def _room(self) -> int:
        used = sum(p.nbytes for p in self._pending)
        return self.config.rx_buffer_bytes - 1 - used

    def _send_line(
        self,
        line: str,
        kind: str,
        record: GrblCommand | None = None,
        timeout_s: float | None = None,
        due_after_s: float | None = None,
    ) -> _Pending:
        data = (line + "\n").encode("ascii")
        if len(data) > self.config.rx_buffer_bytes - 1:
            raise ValueError(f"line longer than the receive buffer: {line!r}")
        deadline = self._clock() + self.config.reply_timeout_s
        with self._cond:
            while self._room() < len(data):
                self._raise_fault()
                if self._clock() > deadline:
                    oldest = self._pending[0].line if self._pending else "?"
                    tmo = GrblTimeout(f"no reply to {oldest!r} within {self.config.reply_timeout_s:.1f} s")
                    self._set_fault(tmo)
                    raise tmo
                self._cond.wait(0.01)
            self._raise_fault()
            p = _Pending(line, len(data), self._clock(), kind, record,
                         timeout_s=timeout_s or self.config.reply_timeout_s)
            self._pending.append(p)
            with self._wlock:
                t = self._clock()
                p.t_sent = t
                if record is not None:
                    record.t_host_s = t
                    if due_after_s is not None:
                        record.t_due_s = t + due_after_s
                    self._command_buf.append(record)
                try:
                    self.transport.write(data)
                except (TransportClosed, OSError) as exc:
                    self._pending.remove(p)
                    if record is not None:
                        self._command_buf.remove(record)
                    err = GrblDisconnected(f"{self.port_name or 'GRBL'}: link lost while writing: {exc}")
                    self._set_fault(err, stop=False)
                    raise err from exc
        return p

    def _await(self, p: _Pending) -> list[P.Reply]:
        while not p.done.wait(0.02):
            self._raise_fault()
            if self._closing:
                raise GrblDisconnected("driver closed while waiting for a reply")
            if self._clock() - p.t_sent > p.timeout_s:
                with self._lock:
                    if p in self._pending:
                        self._pending.remove(p)
                raise GrblTimeout(f"no reply to {p.line!r} within {p.timeout_s:.1f} s")
        self._raise_fault()
        if p.reply is None:
            raise _ResetWhileWaiting(f"the controller reset while {p.line!r} waited for its reply")
        if isinstance(p.reply, P.ErrorReply):
            raise GrblError(p.reply.code, p.reply.meaning, p.line)
        return p.captured

    def _wait_pending_resolved(self, timeout_s: float) -> bool:
        deadline = self._clock() + timeout_s
        with self._cond:
            while self._pending:
                if self._closing or self._clock() > deadline:
                    return False
                if isinstance(self._fault, GrblDisconnected):
                    return False
                self._cond.wait(0.01)
        return True

    def _stream_loop(self, segs: list[tuple[float, float, float, float, float]]) -> None:
        cfg = self.config
        feed_max = min(self.limits.vmax_mm_s) * 60.0
        try:
            t0 = self._clock()
            with self._lock:
                self._follow_t0 = t0
                self._path_first_ok_line_no = None
                self._path_all_sent = False
                self._last_acked_due = -math.inf
            for (ts, te, x, y, feed_plan) in segs:
                while True:
                    if self._stream_cancel.is_set() or self._fault is not None:
                        return
                    now = self._clock()
                    if now - t0 >= ts - cfg.lookahead_s and self._planner_has_room():
                        break
                    late = (now - t0) - (ts - cfg.lookahead_s)
                    if late > cfg.stream_watchdog_s + cfg.lookahead_s:
                        self._set_fault(GrblWatchdog(
                            f"jog stream stalled: segment due {late:.2f} s ago not sent "
                            "(planner full or host too slow)"))
                        return
                    time.sleep(min(0.005, max(0.0, ts - cfg.lookahead_s - (now - t0))) or 0.002)
                pace = self._pace
                feed = feed_plan if pace is None else min(feed_plan * pace.factor, max(feed_plan, feed_max))
                line = P.jog_line(x, y, feed)
                now = self._clock()
                if (now - t0) - ts > cfg.stream_watchdog_s:
                    self._set_fault(GrblWatchdog(
                        f"jog stream fell {(now - t0) - ts:.2f} s behind the plan "
                        f"(watchdog {cfg.stream_watchdog_s:.2f} s)"))
                    return
                rec = GrblCommand(now, t0 + te, x, y, feed, line)
                self._send_line(line, "motion", rec)
            with self._lock:
                self._path_all_sent = True
            # all sent: wait for the machine to come to rest
            while not self._stream_cancel.is_set() and self._fault is None:
                with self._lock:
                    pend = any(p.kind == "motion" for p in self._pending)
                    st = self._last_status
                    fresh = self._last_status_line_no > self._last_ok_line_no
                if not pend and st is not None and fresh and st.state not in P.MOVING_STATES:
                    break
                time.sleep(0.01)
        except GrblFault:
            return
        except Exception as exc:  # a bug here must still stop the machine
            self._set_fault(GrblFault(f"jog streamer failed: {exc!r}"))
        finally:
            with self._lock:
                self._follow_t_end = self._clock()
                self._motion_active = False
                self._cond.notify_all()
            if self._fault is None and self._follow_plan is not None and not math.isnan(self._follow_t0):
                self.last_tracking = self.tracking()
                if self.last_tracking is not None:
                    self.tracking_history.append(self.last_tracking)

    def _planner_has_room(self) -> bool:
        with self._lock:
            if self.config.max_queued_blocks >= self._planner_blocks:
                return True  # no bound of our own: GRBL's planner fills, lines wait in its buffer
            unacked = sum(1 for p in self._pending if p.kind == "motion")
            if self._last_status_planner_free is None:
                return unacked < self.config.max_queued_blocks
            in_planner = self._planner_blocks - self._last_status_planner_free + self._acks_since_status
            return in_planner + unacked < self.config.max_queued_blocks

    # ------------------------------------------------------------------ faults

    def _set_fault(self, err: GrblFault, stop: bool = True) -> None:
        with self._cond:
            if self._fault is not None:
                return
            self._fault = err
            self._stream_cancel.set()
            self._cond.notify_all()
            for p in self._pending:
                p.done.set()
        log.error("%s", err)
        if stop and not isinstance(err, GrblDisconnected):
            th = threading.Thread(target=self._safe_stop, name="grbl-safe-stop", daemon=True)
            th.start()
        else:
            self._stop_done.set()

    def _safe_stop(self) -> None:
        """The fault stop: see _stop_motion."""
        try:
            self._stop_motion()
        except Exception as exc:  # the stop must never raise into a thread and vanish
            log.error("stop sequence failed: %r", exc)
        finally:
            with self._lock:
                self._motion_active = False
            self._stop_done.set()

    def _stop_motion(self, timeout_s: float = 5.0) -> str:
        """Bring the machine to rest and leave it responsive; returns the final state.

        Jog cancel (0x85; GRBL acts on it in the Jog state only), then wait until every line in
        flight is answered: a jog parsed after the cancel has completed starts moving (GRBL's
        suspend loop holds it until then), so a jog acknowledged after a cancel gets another
        one. Done when a status report received after the last answer shows Idle (or Alarm).
        Held (Hold:0, e.g. the pause button) GRBL parses nothing, and `~` would run what is
        buffered: a soft reset flushes it (from rest, the position survives). Never a feed hold:
        it would leave GRBL suspended (jogging.md). Gives up after timeout_s (logged)."""
        deadline = self._clock() + timeout_s
        fault = self._fault
        if isinstance(fault, GrblAlarm) and fault.code in (1, 2):
            # a hard or soft limit: GRBL has halted and answers nothing but a reset
            self._write_quiet(P.JOG_CANCEL)
            return "Alarm"
        while self._clock() < deadline:
            if self._closing or self._silenced or isinstance(self._fault, GrblDisconnected):
                return "unknown"
            with self._lock:
                mark = self._line_no
            self._write_quiet(P.JOG_CANCEL)
            # every line still in GRBL's buffers is answered (or lost to a reset)
            while self._clock() < deadline:
                with self._lock:
                    if not self._pending_unresolved():
                        break
                    st = self._last_status
                if st is not None and st.state in ("Hold", "Door") and st.substate in (0, None):
                    break  # held: nothing more will be parsed
                time.sleep(0.005)
            with self._lock:
                acked_after = self._last_ok_line_no > mark
                after = self._line_no
            if acked_after:
                continue  # a jog was accepted after the cancel: cancel it too
            # a report generated after the last answer
            st = None
            while self._clock() < deadline:
                with self._lock:
                    if self._last_status_line_no > after:
                        st = self._last_status
                if st is not None and not (st.state in ("Jog", "Run", "Home")
                                           or (st.state == "Hold" and st.substate == 1)):
                    break
                st = None
                time.sleep(0.005)
            if st is None:
                break
            with self._lock:
                if self._last_ok_line_no > mark:
                    continue  # a late answer: go round again
            if st.state == "Hold":
                log.warning("GRBL held (Hold:0) while stopping: soft reset to flush its buffers")
                self._reset_from_rest()
                return "Idle"
            return st.state
        log.error("the machine did not report rest within %.1f s of the stop", timeout_s)
        return "unknown"

    def _reset_from_rest(self) -> None:
        """Soft reset while at rest: GRBL keeps its position (no ALARM:3), the driver too."""
        with self._lock:
            self._keep_position_on_banner = self._position_known
            self._expect_banner = True
            self._banner_event.clear()
        self._write_quiet(P.SOFT_RESET)
        if not self._banner_event.wait(self.config.banner_timeout_s):
            log.error("no banner after the soft reset")

    def _pending_unresolved(self) -> bool:
        return any(p.reply is None for p in self._pending)

    def _write_quiet(self, data: bytes) -> None:
        with self._wlock:
            try:
                self.transport.write(data)
            except Exception:
                pass

    def wait_stopped(self, timeout_s: float = 3.0) -> bool:
        """After a fault: wait until the stop sequence has been sent."""
        return self._stop_done.wait(timeout_s)

    # ------------------------------------------------------------------ reading

    def _read_loop(self) -> None:
        buf = bytearray()
        while not self._closing:
            try:
                data = self.transport.read(256)
            except (TransportClosed, OSError) as exc:
                if not self._closing:
                    self._set_fault(GrblDisconnected(
                        f"{self.port_name or 'GRBL'}: serial link lost: {exc}"), stop=False)
                return
            if not data:
                continue
            buf.extend(data)
            while True:
                i = buf.find(b"\n")
                if i < 0:
                    if len(buf) > 512:  # no newline in 512 bytes: not GRBL talking
                        self._garbage_line(bytes(buf[:64]), "no line ending")
                        buf.clear()
                    break
                raw = bytes(buf[:i]).rstrip(b"\r")
                del buf[: i + 1]
                if raw.strip() == b"":
                    continue
                self._handle(raw, self._clock())

    def _garbage_line(self, raw: bytes, why: str) -> None:
        self.n_garbage_lines += 1
        if not self._connected:
            return  # noise before and during the reset: the bootloader, line glitches
        self._garbage += 1
        if self._garbage > self.config.max_garbage_lines:
            self._set_fault(GrblProtocolError(f"garbage on the line ({why}): {raw[:60]!r}"))

    def _bad_status(self, raw: bytes, why: str, t: float) -> None:
        """A status report the link garbled: skipped and counted (as UGS and cncjs do); more than
        max_bad_status within bad_status_window_s is a fault."""
        self.n_bad_status += 1
        if not self._connected:
            return
        q = self._bad_status_times
        q.append(t)
        while q and q[0] < t - self.config.bad_status_window_s:
            q.popleft()
        log.warning("skipped an unparseable status report (%s): %r", why, raw[:60])
        if len(q) > self.config.max_bad_status:
            self._set_fault(GrblProtocolError(
                f"{len(q)} unparseable status reports within {self.config.bad_status_window_s:g} s "
                f"(a noisy link): last {raw[:60]!r}"))

    def _handle(self, raw: bytes, t: float) -> None:
        try:
            reply = P.parse_line(raw)
        except P.GrblParseError as exc:
            if raw.startswith(b"<"):
                self._bad_status(raw, str(exc), t)
            else:
                self._garbage_line(raw, str(exc))
            return
        with self._cond:
            self._line_no += 1
            n = self._line_no
            if isinstance(reply, P.Status):
                self._on_status(reply, raw, t, n)
            elif isinstance(reply, P.Ok | P.ErrorReply):
                self._on_response(reply, t, n)
            elif isinstance(reply, P.AlarmReply):
                self._messages.append((t, f"ALARM:{reply.code}"))
                if self._connected and not self._expect_banner:
                    self._set_fault(GrblAlarm(reply.code, reply.meaning))
                else:  # before connecting or during a reset: the state says what to do
                    self._alarm_expected = True
            elif isinstance(reply, P.Banner):
                self._on_banner(reply)
            else:
                if isinstance(reply, P.Message):
                    self._messages.append((t, reply.text))
                if self._pending and self._pending[0].kind == "command":
                    self._pending[0].captured.append(reply)
            self._cond.notify_all()

    def _on_banner(self, reply: P.Banner) -> None:
        self._banner = reply
        for p in self._pending:  # a reset flushes GRBL's receive buffer: these get no reply
            p.done.set()
        self._pending.clear()
        self._wco = None
        keep, self._keep_position_on_banner = self._keep_position_on_banner, False
        self._position_known = keep
        if self._expect_banner or not self._connected:
            self._expect_banner = False
            self._banner_event.set()
            return
        self._banner_event.set()
        self._silenced = True  # send nothing more: the controller lost its queue and position
        self._set_fault(GrblProtocolError(
            f"the controller reset unexpectedly ({reply.text!r}): motion and queued lines are lost, "
            "the position is unknown; nothing more was sent"
        ), stop=False)

    def _on_response(self, reply: P.Ok | P.ErrorReply, t: float, n: int) -> None:
        if not self._pending:
            if self._connected and self._fault is None:
                self._set_fault(GrblProtocolError(f"{'ok' if isinstance(reply, P.Ok) else reply} answers no line"))
            return
        p = self._pending.popleft()
        p.reply = reply
        p.done.set()
        if isinstance(reply, P.Ok):
            if p.kind == "motion":
                self._last_ok_line_no = n
                self._acks_since_status += 1
                if p.record is not None:
                    p.record.t_ack_s = t
                    self._last_acked_due = max(self._last_acked_due, p.record.t_due_s)
                if self._path_first_ok_line_no is None and self._streamer is not None and self._streamer.is_alive():
                    self._path_first_ok_line_no = n
            return
        if p.kind == "motion":
            self._last_ok_line_no = n
            self._set_fault(GrblError(reply.code, reply.meaning, p.line))

    def _on_status(self, st: P.Status, raw: bytes, t: float, n: int) -> None:
        scale = INCH_MM if (self.settings is not None and self.settings.report_inches) else 1.0
        if st.wco is not None:
            self._wco = tuple(v * scale for v in st.wco[:3])  # type: ignore[assignment]
        wco = self._wco or (0.0, 0.0, 0.0)
        if st.wpos is not None:
            pos = tuple(v * scale for v in st.wpos[:3])
        else:
            assert st.mpos is not None
            pos = tuple(v * scale - w for v, w in zip(st.mpos[:3], wco, strict=True))
        rec = GrblStatus(
            t_host_s=t,
            state=st.state,
            x_mm=pos[0],
            y_mm=pos[1],
            z_mm=pos[2],
            feed_mm_min=(st.feed or 0.0) * scale,
            substate=st.substate,
            planner_free=st.planner_free,
            rx_free=st.rx_free,
            raw=raw.decode("ascii", "replace"),
        )
        self._last_status = rec
        self._last_status_line_no = n
        self._t_last_status = t
        self._last_status_planner_free = st.planner_free
        self._acks_since_status = 0
        self._status_buf.append(rec)
        if self._motion_active or (self._streamer is not None and self._streamer.is_alive()):
            self._follow_status.append(rec)
            if self._pace is not None and not math.isnan(self._follow_t0):
                self._pace.report(t - self._follow_t0, rec.x_mm, rec.y_mm)
        if self._first_status_pending:
            self._first_status_pending = False
            self._alarm_expected = st.state == "Alarm"
        if st.state == "Alarm":
            if self._connected and self._fault is None and not self._alarm_expected:
                self._set_fault(GrblAlarm(None, "the controller reports the Alarm state"))
        elif self._alarm_expected and not self._expect_banner:
            self._alarm_expected = False
        if self._connected and self._fault is None:
            self._check_interrupted(st, n, t)
            self._check_lost_ok(st, t, n)

    def _check_interrupted(self, st: P.Status, n: int, t: float) -> None:
        """Mid-path Idle/Hold/Door, or a limit, hold or door pin while moving: a fault."""
        following = self._streamer is not None and self._streamer.is_alive()
        moving = following or self._motion_active
        pins = set(st.pins or "") & set("XYZHD")
        if moving and pins:
            names = {"X": "X limit", "Y": "Y limit", "Z": "Z limit", "H": "feed hold", "D": "door"}
            self._set_fault(GrblInterrupted(
                "input pin triggered while moving: " + ", ".join(names[c] for c in sorted(pins))
                + f" (Pn:{st.pins})"))
            return
        first = self._path_first_ok_line_no
        if following and first is not None and n > first and not self._path_all_sent:
            # Idle with accepted jogs still due later: GRBL flushed them (a jog cancel or a
            # hold by someone else). Idle after the jogs ran out is a late stream, which the
            # stream watchdog judges.
            flushed = st.state == "Idle" and self._last_acked_due - t > IDLE_FLUSH_MARGIN_S
            if flushed or st.state in ("Hold", "Door"):
                what = st.state + (f":{st.substate}" if st.substate is not None else "")
                self._set_fault(GrblInterrupted(
                    f"the machine reported {what} in the middle of the path with motion still "
                    "queued (a jog cancel or feed hold from elsewhere, the pause button, a door)"))

    def _check_lost_ok(self, st: P.Status, t: float, n: int) -> None:
        """A line answered while its `ok` was lost on the link: GRBL's receive buffer is empty
        and a planner block is free (nothing waits to be parsed) in three reports in a row."""
        if self._homing or not self._pending or st.rx_free is None or st.planner_free is None:
            self._drained_reports = 0
            return
        drained = (st.rx_free >= self.config.rx_buffer_bytes and st.planner_free >= 1
                   and st.state not in ("Hold", "Door", "Home", "Alarm", "Sleep"))
        self._drained_reports = self._drained_reports + 1 if drained else 0
        if self._drained_reports < 3:
            return
        p = self._pending[0]
        if p.reply is not None or t - p.t_sent <= self.config.lost_ok_s:
            return
        self._pending.popleft()
        p.reply = P.Ok()
        p.done.set()
        self.n_lost_ok += 1
        if p.kind == "motion":
            self._last_ok_line_no = n
            if p.record is not None:
                p.record.t_ack_s = t
        log.warning("the ok of %r was lost on the link (GRBL's buffer is empty): counted as answered", p.line)

    # ------------------------------------------------------------------ polling & watchdogs

    def _poll_loop(self) -> None:
        cfg = self.config
        period = 1.0 / cfg.poll_hz
        self._t_last_status = self._clock()
        next_t = self._clock()
        while not self._closing:
            now = self._clock()
            if now < next_t:
                time.sleep(min(period, next_t - now))
                continue
            following = self._streamer is not None and self._streamer.is_alive()
            period = 1.0 / (cfg.follow_poll_hz if following else cfg.poll_hz)
            next_t += period
            if next_t < now:
                next_t = now + period
            if isinstance(self._fault, GrblDisconnected):
                return
            if self._silenced:
                continue
            try:
                self._write(P.STATUS_QUERY)
            except GrblDisconnected:
                return
            self._check_watchdogs(now)

    def _check_watchdogs(self, now: float) -> None:
        cfg = self.config
        with self._lock:
            if self._fault is not None or self._homing or self._expect_banner:
                return
            age = now - self._t_last_status
            oldest = self._pending[0] if self._pending else None
            moving = self._motion_active or self._busy_locked()
        if age > cfg.status_timeout_s:
            self._set_fault(GrblTimeout(
                f"no status report for {age:.2f} s (limit {cfg.status_timeout_s:.2f} s): "
                "controller unresponsive"))
            return
        if oldest is not None and now - oldest.t_sent > oldest.timeout_s:
            self._set_fault(GrblTimeout(
                f"no reply to {oldest.line!r} within {oldest.timeout_s:.1f} s (a lost 'ok'?)"))
            return
        if cfg.host_watchdog_s is not None and moving and now - self._t_last_host_call > cfg.host_watchdog_s:
            self._set_fault(GrblWatchdog(
                f"host loop silent for {now - self._t_last_host_call:.2f} s while moving "
                f"(watchdog {cfg.host_watchdog_s:.2f} s)"))


def _move_time(dist_mm: float, v_mm_s: float, a_mm_s2: float) -> float:
    """Duration of a rest-to-rest trapezoidal move."""
    if dist_mm <= 0:
        return 0.0
    d_acc = v_mm_s**2 / a_mm_s2
    if dist_mm >= d_acc:
        return dist_mm / v_mm_s + v_mm_s / a_mm_s2
    return 2.0 * math.sqrt(dist_mm / a_mm_s2)
