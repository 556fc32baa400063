"""The `Grbl` device: a GRBL 1.1 gantry driven over a byte transport, safe by default.

Layers: pure parts (`config`: the driver's settings; `records`: status, commands, tracking
statistics; `limits`: the workspace from `$$` and the work offset, target and path checks;
`window`: the character-counting send window, the planner bound, interruption rules), the wire
(`link`: reader thread, sending, fault latching), motion (`motion`: the jog streamer, the fault
stop, the poller and watchdogs) and this thin public class.

Threads: a reader (parses every line, stamps it with host time), a poller (`?` at `poll_hz`,
and the watchdogs), and one streamer per `follow()` / `move_to()`. All writes go through one
lock. The scene frame is GRBL's work coordinate frame (WPos = MPos - WCO): set the G54 zero at
the token's lower-left corner.

Safety:
- every target is checked against the workspace before anything is sent (WorkspaceError);
- jog segments are paced by the plan's clock with `lookahead_s` of motion queued, so that a
  cancel takes effect within the deceleration distance and a dead host stops the machine within
  that much motion (GRBL always plans to a stop at the end of its queue);
- any `error:N` on a motion line or any `ALARM:N` latches a fault and stops the machine
  (`rig.grbl.motion.Motion._stop_motion`); the typed exception is raised from the next call
  (busy(), wait(), follow(), ...); records received before it stay drainable;
- watchdogs: no status report for `status_timeout_s`, a stream that stops being fed for
  `stream_watchdog_s`, a missing `ok` for `reply_timeout_s`, and (optional) a host loop that
  has not called into the driver for `host_watchdog_s` while the machine moves;
- a disconnect is a fault (GrblDisconnected), never a hang; the context manager stops and
  closes on exit and on exception.
"""

from __future__ import annotations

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
    GrblFirmwareError,
    GrblPositionUnknown,
    GrblProtocolError,
    GrblTimeout,
    PathError,
)
from rig.grbl.limits import check_path, check_target, derive_limits
from rig.grbl.link import ResetWhileWaiting
from rig.grbl.motion import Motion
from rig.grbl.records import (
    GrblCommand,
    GrblLimits,
    GrblStatus,
    move_time,
)

log = logging.getLogger(__name__)

def _is_pty(port: str) -> bool:
    return port.startswith("/dev/pts/") or "://" in port


class Grbl(Motion):
    """A GRBL 1.1 gantry. Satisfies hapctl.devices.Gantry structurally.

    `Grbl(transport, config)` then `connect()` (or use `Grbl.open(port)` / a `with` block).
    """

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
            except ResetWhileWaiting:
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
        if ms is None:
            raise GrblConfigError("not connected: limits come from the machine's $$ settings")
        st = self._last_status
        limits, self._envelope_machine, self.envelope_source = derive_limits(
            ms, self.config, force_origin=bool(self.build_options and "Z" in self.build_options.codes),
            wco=self._wco, work_xy_mm=None if st is None else (st.x_mm, st.y_mm))
        return limits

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
        """Put `$10` back (an EEPROM setting: it outlives resets and power cycles). After a hard
        or soft limit GRBL answers nothing but a reset (protocol.c, the critical-event loop):
        soft-reset it first (it is halted: nothing moves) and write `$10` in Alarm. Over a lost
        link or after an unexpected reset nothing can be sent: the log says what to restore."""
        mask, self._restore_status_mask = self._restore_status_mask, None
        if mask is None:
            return
        fault = self._fault
        if (not self._silenced and isinstance(fault, GrblAlarm) and fault.code in (1, 2)):
            log.warning("ALARM:%d halted GRBL until a reset: soft reset to restore $10=%d", fault.code, mask)
            self._position_known = False
            with self._lock:
                mark = self._line_no
            self._reset_from_rest()
            deadline = self._clock() + 1.0
            while self._last_status_line_no <= mark and self._clock() < deadline:
                time.sleep(0.02)
        st = self._last_status
        if self._silenced or isinstance(fault, GrblDisconnected) or st is None or st.state not in ("Idle", "Alarm"):
            log.warning("$10 left at its connect-time change (link lost, controller reset or machine "
                        "not at rest): send $10=%d to restore it", mask)
            return
        self._fault = None  # a latched fault must not block the restore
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
        duration = move_time(dist, feed / 60.0, min(self.limits.amax_mm_s2))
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
        check_target(self.limits, x, y, where)

    def _check_path(self, t_s: Any, x_mm: Any, y_mm: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return check_path(self.limits, self.config, self.position_mm(), t_s, x_mm, y_mm)
