"""The wire side of the GRBL driver: the state shared by its threads, sending under the
character-counting window, the reader thread (every line parsed and stamped with host time) and
the latching of faults. `rig.grbl.motion` adds streaming, stopping and polling on top, and
`rig.grbl.device.Grbl` the public interface."""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from opt.segments import PaceKeeper
from rig.grbl import protocol as P
from rig.grbl.config import GrblConfig
from rig.grbl.errors import (
    GrblAlarm,
    GrblConfigError,
    GrblDisconnected,
    GrblError,
    GrblFault,
    GrblInterrupted,
    GrblProtocolError,
    GrblTimeout,
)
from rig.grbl.records import GrblCommand, GrblLimits, GrblStatus, TrackingStats, status_record
from rig.grbl.window import Pending, RateWindow, SendWindow, drained, interruption
from rig.transport import TransportClosed

log = logging.getLogger("rig.grbl")


class ResetWhileWaiting(GrblProtocolError):
    """The controller reset while a line waited for its reply (the line may never have run)."""


class Link:
    """Shared state and the wire protocol; not used alone (see `rig.grbl.device.Grbl`)."""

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
        self._pending = SendWindow(self.config.rx_buffer_bytes)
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
        self._query_t = math.nan  # host time of the outstanding `?`; nan: none outstanding
        self._unpaired_until = -math.inf  # after a query given up on: reports not paired (_poll_loop)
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
        self._bad_status_times = RateWindow(self.config.bad_status_window_s)
        self.n_lost_ok = 0
        self._drained_reports = 0
        self._restore_status_mask: int | None = None
        self._path_first_ok_line_no: int | None = None  # during follow(): the first motion ok
        self._path_all_sent = False
        self._last_acked_due = -math.inf  # host time the latest accepted jog was due to end
        self._pace: PaceKeeper | None = None

    @property
    def limits(self) -> GrblLimits:
        if self._limits is None:
            raise GrblConfigError("not connected: limits come from the machine's $$ settings")
        return self._limits

    def _stop_motion(self, timeout_s: float = 5.0) -> str:
        raise NotImplementedError  # rig.grbl.motion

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
        return self._pending.room()

    def _send_line(
        self,
        line: str,
        kind: str,
        record: GrblCommand | None = None,
        timeout_s: float | None = None,
        due_after_s: float | None = None,
    ) -> Pending:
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
            p = Pending(line, len(data), self._clock(), kind, record,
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

    def _await(self, p: Pending) -> list[P.Reply]:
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
            raise ResetWhileWaiting(f"the controller reset while {p.line!r} waited for its reply")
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

    def _write_quiet(self, data: bytes) -> None:
        with self._wlock:
            try:
                self.transport.write(data)
            except Exception:
                pass

    def _pending_unresolved(self) -> bool:
        return self._pending.unresolved()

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

    # ------------------------------------------------------------------ faults

    def _host_call(self) -> None:
        self._t_last_host_call = self._clock()

    def _raise_fault(self) -> None:
        f = self._fault
        if f is not None:
            self._fault_raised = True
            raise f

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
        self._take_query(t)  # it answered the outstanding query
        if not self._connected:
            return
        n = self._bad_status_times.add(t)
        log.warning("skipped an unparseable status report (%s): %r", why, raw[:60])
        if n > self.config.max_bad_status:
            self._set_fault(GrblProtocolError(
                f"{n} unparseable status reports within {self.config.bad_status_window_s:g} s "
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

    def _take_query(self, t: float) -> float:
        """The time of the query a report received at `t` answered, nan when it cannot be told
        (none outstanding, or soon after a query given up on, whose reply may still come)."""
        with self._lock:
            paired = t >= self._unpaired_until and self._query_t <= t  # False when nan
            t_query = self._query_t if paired else math.nan
            self._query_t = math.nan
        return t_query

    def _on_status(self, st: P.Status, raw: bytes, t: float, n: int) -> None:
        inches = self.settings is not None and self.settings.report_inches
        rec, self._wco = status_record(st, raw, t, self._wco, inches, self._take_query(t))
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
        """Mid-path Idle/Hold/Door, or a limit, hold or door pin while moving: a fault
        (`rig.grbl.window.interruption`)."""
        following = self._streamer is not None and self._streamer.is_alive()
        first = self._path_first_ok_line_no
        why = interruption(st, moving=following or self._motion_active,
                           mid_path=following and first is not None and n > first and not self._path_all_sent,
                           acked_due_in_s=self._last_acked_due - t)
        if why is not None:
            self._set_fault(GrblInterrupted(why))

    def _check_lost_ok(self, st: P.Status, t: float, n: int) -> None:
        """A line answered while its `ok` was lost on the link: GRBL's receive buffer is empty
        and a planner block is free (nothing waits to be parsed) in three reports in a row."""
        if self._homing or not self._pending or not drained(st, self.config.rx_buffer_bytes):
            self._drained_reports = 0
            return
        self._drained_reports += 1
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
