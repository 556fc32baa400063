"""Settings of the GRBL driver (`GrblConfig`): not of the machine, which come from `$$`."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.grbl import protocol as P
from rig.grbl.errors import GrblConfigError


@dataclass(frozen=True)
class GrblConfig:
    """Settings of the driver (not of the machine: those come from `$$`)."""

    workspace_mm: tuple[float, float, float, float] | None = None
    """Reachable rectangle x0, y0, x1, y1 in the scene (work) frame, mm. None: the 145 mm token
    intersected with the machine's travel."""
    poll_hz: float = 10.0
    """Status report rate (`?`), Hz (GRBL's interface.md: at most 5-10 Hz on an AVR)."""
    follow_poll_hz: float = 10.0
    """Status report rate while a path is streamed, Hz (10: GRBL's interface.md advises at most
    5-10 Hz on an AVR). A driver bound on the queue (`max_queued_blocks` below 15) counts GRBL's
    planner blocks from the last `Bf:`, stale by up to one poll period: raise this with such a
    bound. With the default (GRBL's own 15 blocks) the count is not used."""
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
    status_reply_timeout_s: float = 0.25
    """The driver keeps one `?` outstanding at a time, so that each report is paired with the
    query that asked for it (`GrblStatus.t_query_s`: GRBL samples a report within milliseconds of
    the `?` reaching it, grbl/serial.c and grbl/protocol.c, and two queries before its check
    would give one report). A query unanswered this long is given up on and the next one sent;
    the reports of the `status_timeout_s` after that are not paired (a late reply may answer
    either query), s."""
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
                     "homing_timeout_s", "status_timeout_s", "status_reply_timeout_s",
                     "stream_watchdog_s", "safe_feed_mm_min",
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
        need(self.status_reply_timeout_s < self.status_timeout_s, "status_reply_timeout_s",
             f"must be shorter than status_timeout_s ({self.status_timeout_s})")
        for name in ("workspace_mm", "envelope_mm"):
            box = getattr(self, name)
            if box is not None:
                need(len(box) == 4 and all(math.isfinite(v) for v in box), name,
                     "must be four finite numbers x0, y0, x1, y1")
                need(box[2] > box[0] and box[3] > box[1], name, f"is empty: {box!r}")

