"""Motion on top of the wire (`rig.grbl.link`): the jog streamer of a followed path (paced by
the plan's clock with `lookahead_s` queued), the fault stop that leaves the machine at rest and
responsive, and the status poller with the watchdogs."""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from opt.segments import plan_segments
from rig.grbl import protocol as P
from rig.grbl.errors import GrblAlarm, GrblDisconnected, GrblFault, GrblTimeout, GrblWatchdog
from rig.grbl.link import Link
from rig.grbl.records import GrblCommand, TrackingStats, tracking_stats
from rig.grbl.window import planner_has_room

log = logging.getLogger("rig.grbl")


class Motion(Link):
    """Streaming, stopping and polling; not used alone (see `rig.grbl.device.Grbl`)."""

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

    def _segments(self, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> list[tuple[float, float, float, float, float]]:
        cfg = self.config
        # segments under one step would be dropped by GRBL as empty blocks, with their time
        step = self.settings.step_mm if self.settings is not None else None
        if cfg.smooth_paths and self.settings is not None:
            segs = plan_segments(
                t, x, y, cfg.segment_s, smooth=True, min_segment_s=cfg.min_segment_s,
                junction_accel_mm_s2=min(self.limits.amax_mm_s2),
                junction_deviation_mm=self.settings.junction_deviation_mm,
                workspace_mm=self.limits.workspace_mm, step_mm=step,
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
        return plan_segments(t, x, y, cfg.segment_s, step_mm=step)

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
            return planner_has_room(self.config.max_queued_blocks, self._planner_blocks,
                                    self._pending.motion_lines(), self._last_status_planner_free,
                                    self._acks_since_status)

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
                if self._silenced:
                    return "unknown"  # a reset's banner came meanwhile: nothing more is sent, polls neither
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

    def wait_stopped(self, timeout_s: float = 3.0) -> bool:
        """After a fault: wait until the stop sequence has been sent."""
        return self._stop_done.wait(timeout_s)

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
            # One `?` outstanding at a time, so that every report is paired with its query
            # (`status_reply_timeout_s`). A query given up on may still be answered, late, and
            # then every reply in flight may answer either of two queries: for status_timeout_s
            # (longer without any report is a fault) the reports are not paired.
            with self._lock:
                waiting = now - self._query_t < cfg.status_reply_timeout_s  # False when nan
                if not waiting:
                    if math.isfinite(self._query_t):
                        self._unpaired_until = now + cfg.status_timeout_s
                    self._query_t = self._clock()
            if waiting:
                next_t = now + min(period, 0.005)  # ask as soon as the reply is in
                self._check_watchdogs(now)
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
