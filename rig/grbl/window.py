"""The driver's bookkeeping of what is in flight, pure (no threads, no I/O).

- `SendWindow`: GRBL's character-counting protocol (interface.md, "Streaming Protocol:
  Character-Counting"): the bytes of the lines sent and not yet answered never exceed the
  receive buffer minus one.
- `planner_has_room`: the driver's own bound on the jog blocks in GRBL's planner, counted from
  the last `Bf:` report plus the `ok`s since.
- `RateWindow`: events counted within a sliding window (unparseable status reports).
- `interruption`: whether a status report means the path was interrupted (pause button, door,
  limit pin, a jog cancel from elsewhere).
- `drained`: a report showing GRBL's receive buffer empty and a planner block free.
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass, field

from rig.grbl import protocol as P
from rig.grbl.records import GrblCommand

IDLE_FLUSH_MARGIN_S = 0.1  # Idle this long before the last accepted jog was due: flushed
PIN_NAMES = {"X": "X limit", "Y": "Y limit", "Z": "Z limit", "H": "feed hold", "D": "door"}


@dataclass
class Pending:
    """A line sent and not yet answered."""

    line: str
    nbytes: int
    t_sent: float
    kind: str  # "motion", "command", "setting"
    record: GrblCommand | None = None
    done: threading.Event = field(default_factory=threading.Event)
    reply: P.Reply | None = None
    captured: list[P.Reply] = field(default_factory=list)
    timeout_s: float = 2.0


class SendWindow(collections.deque[Pending]):
    """The lines in GRBL's receive buffer, oldest first (each `ok`/`error` answers the oldest)."""

    def __init__(self, rx_buffer_bytes: int) -> None:
        super().__init__()
        self.capacity = rx_buffer_bytes - 1

    def room(self) -> int:
        """Bytes that may still be sent."""
        return self.capacity - sum(p.nbytes for p in self)

    def motion_lines(self) -> int:
        return sum(1 for p in self if p.kind == "motion")

    def unresolved(self) -> bool:
        return any(p.reply is None for p in self)


def planner_has_room(max_queued_blocks: int, planner_blocks: int, unacked_motion: int,
                     planner_free: int | None, acks_since_status: int) -> bool:
    """May one more jog be sent? Blocks in the planner: from the last report's `Bf:` (None
    without it), plus the jogs answered since; plus the jogs not answered yet. At GRBL's own
    planner size no bound of the driver's: the planner fills and lines wait in the receive
    buffer."""
    if max_queued_blocks >= planner_blocks:
        return True
    if planner_free is None:
        return unacked_motion < max_queued_blocks
    in_planner = planner_blocks - planner_free + acks_since_status
    return in_planner + unacked_motion < max_queued_blocks


class RateWindow:
    """Times of events; `add` returns how many fall within the last `window_s`."""

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self.times: collections.deque[float] = collections.deque()

    def add(self, t: float) -> int:
        q = self.times
        q.append(t)
        while q and q[0] < t - self.window_s:
            q.popleft()
        return len(q)


def interruption(st: P.Status, *, moving: bool, mid_path: bool, acked_due_in_s: float) -> str | None:
    """Why this report interrupts the motion (a message), or None.

    moving: a path or move is executing; mid_path: a path has had a jog accepted and is not all
    sent; acked_due_in_s: how long until the latest accepted jog was due to end. A limit, hold
    or door pin (`Pn:` X, Y, Z, H, D) while moving; mid-path Hold or Door; mid-path Idle with
    accepted jogs due later (GRBL flushed them: a jog cancel or hold from elsewhere). Idle after
    the jogs ran out is a late stream, which the stream watchdog judges."""
    pins = set(st.pins or "") & set(PIN_NAMES)
    if moving and pins:
        return ("input pin triggered while moving: " + ", ".join(PIN_NAMES[c] for c in sorted(pins))
                + f" (Pn:{st.pins})")
    if mid_path:
        flushed = st.state == "Idle" and acked_due_in_s > IDLE_FLUSH_MARGIN_S
        if flushed or st.state in ("Hold", "Door"):
            what = st.state + (f":{st.substate}" if st.substate is not None else "")
            return (f"the machine reported {what} in the middle of the path with motion still "
                    "queued (a jog cancel or feed hold from elsewhere, the pause button, a door)")
    return None


def drained(st: P.Status, rx_buffer_bytes: int) -> bool:
    """GRBL's receive buffer is empty and a planner block is free: nothing waits to be parsed
    (False without `Bf:`)."""
    if st.rx_free is None or st.planner_free is None:
        return False
    return (st.rx_free >= rx_buffer_bytes and st.planner_free >= 1
            and st.state not in ("Hold", "Door", "Home", "Alarm", "Sleep"))
