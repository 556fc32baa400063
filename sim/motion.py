"""A GRBL-like motion planner for the simulated XY carriage.

What it reproduces of GRBL 1.1 (planner.c / stepper.c), because the host drivers and the
alignment code see these effects on the real machine:

- A queue of straight line blocks, at most `planner_blocks` (15: GRBL's 16-slot ring buffer
  keeps one slot free). The block being executed stays in the queue until it completes, so a
  machine running one jog reports 14 free blocks.
- Per block: the nominal speed is the programmed feed limited by the per-axis maximum rates
  along the block's direction (`min_i vmax_i / |u_i|`), and the acceleration is limited the same
  way (`min_i amax_i / |u_i|`).
- Junction speeds by GRBL's junction-deviation rule: with `cos_theta = -u_prev . u` and
  `sin(theta/2) = sqrt((1 - cos_theta) / 2)`, the largest entry speed is
  `v^2 = a_j * delta * sin(theta/2) / (1 - sin(theta/2))`, where `delta` is the junction
  deviation ($11) and `a_j` the acceleration limit along `u - u_prev`. A straight continuation
  is not limited, a full reversal forces a stop. The entry speed is also capped by the nominal
  speeds of both blocks.
- Always plan to stop: a backward pass from a full stop at the end of the queue, a forward pass
  from the current speed of the executing block (the plan is redone whenever a block is added,
  an override changes or a hold is resumed).
- Trapezoidal (accelerate / cruise / decelerate) profiles, integrated exactly in time, so the
  result does not depend on the step size `dt_s`.
- Feed hold: decelerate at the current block's acceleration to a stop somewhere along the path
  (carrying the speed across block ends if the stop lies beyond the current block), then wait;
  resume replans from rest. Jog cancel: the same hold, and when stopped the queue is flushed.
  Abort (soft reset): the motion stops at once and the queue is flushed.
- Feed and rapid overrides (percent) scale the nominal speed of feed and rapid blocks (not
  jogs), as GRBL's real-time overrides do.

Units: mm, s; feeds in mm/min as in G-code. Pure Python floats: stepping at 1 kHz costs a few
microseconds per call.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

BlockKind = Literal["feed", "rapid", "jog", "system"]

_EPS_MM = 1e-9


class MotionError(ValueError):
    """Invalid motion limits or an invalid motion request (non-finite target, bad feed)."""


class PlannerFull(RuntimeError):
    """A block was queued while all planner blocks are in use."""


@dataclass(frozen=True)
class MotionLimits:
    """Speed and acceleration limits of the XY carriage, as GRBL's $110/$111, $120/$121, $11."""

    vmax_mm_s: tuple[float, float] = (120.0, 120.0)  # per axis (x, y); $110/$111 = 7200 mm/min
    amax_mm_s2: tuple[float, float] = (500.0, 500.0)  # per axis (x, y); $120/$121
    junction_deviation_mm: float = 0.010  # $11
    planner_blocks: int = 15  # usable planner blocks (GRBL: BLOCK_BUFFER_SIZE 16 minus one)
    min_feed_mm_min: float = 1.0  # GRBL's MINIMUM_FEED_RATE

    def __post_init__(self) -> None:
        for name in ("vmax_mm_s", "amax_mm_s2"):
            pair = getattr(self, name)
            if len(pair) != 2 or not all(isinstance(v, int | float) for v in pair):
                raise MotionError(f"{name}: expected two numbers (x, y), got {pair!r}")
            if not all(math.isfinite(v) and v > 0 for v in pair):
                raise MotionError(f"{name}: both values must be positive and finite, got {pair!r}")
        if not (math.isfinite(self.junction_deviation_mm) and self.junction_deviation_mm >= 0):
            raise MotionError(
                f"junction_deviation_mm: must be >= 0 and finite, got {self.junction_deviation_mm!r}"
            )
        if not (isinstance(self.planner_blocks, int) and self.planner_blocks >= 1):
            raise MotionError(f"planner_blocks: must be a positive integer, got {self.planner_blocks!r}")
        if not (math.isfinite(self.min_feed_mm_min) and self.min_feed_mm_min > 0):
            raise MotionError(f"min_feed_mm_min: must be positive, got {self.min_feed_mm_min!r}")


@dataclass
class Block:
    """One planned straight line. `entry_sqr_mm2_s2` is the planned entry speed squared."""

    start: tuple[float, float]
    end: tuple[float, float]
    length_mm: float
    unit: tuple[float, float]
    feed_mm_s: float  # programmed feed, already limited by the axis rates (before overrides)
    accel_mm_s2: float
    junction_sqr: float  # junction-deviation limit on the entry speed squared
    kind: BlockKind
    tag: Any = None
    entry_sqr_mm2_s2: float = 0.0
    nominal_mm_s: float = 0.0  # with the overrides, set by the planner at each replan


def _limit_by_axes(limits: tuple[float, float], unit: tuple[float, float]) -> float:
    """GRBL's limit_value_by_axis_maximum: the largest value along `unit` within per-axis limits."""
    value = math.inf
    for lim, u in zip(limits, unit, strict=True):
        if abs(u) > 1e-12:
            value = min(value, lim / abs(u))
    return value


def junction_speed_sqr(
    prev_unit: tuple[float, float] | None,
    unit: tuple[float, float],
    amax_mm_s2: tuple[float, float],
    junction_deviation_mm: float,
) -> float:
    """The junction-deviation limit on the squared entry speed of a block (GRBL 1.1's rule)."""
    if prev_unit is None:
        return 0.0
    cos_theta = -(prev_unit[0] * unit[0] + prev_unit[1] * unit[1])
    if cos_theta > 0.999999:  # a full reversal: stop at the junction
        return 0.0
    if cos_theta < -0.999999:  # straight on: no junction limit
        return math.inf
    jx, jy = unit[0] - prev_unit[0], unit[1] - prev_unit[1]
    norm = math.hypot(jx, jy)
    a_j = _limit_by_axes(amax_mm_s2, (jx / norm, jy / norm))
    sin_half = math.sqrt(0.5 * (1.0 - cos_theta))
    return a_j * junction_deviation_mm * sin_half / (1.0 - sin_half)


class LookAhead:
    """The GRBL-like planner and step generator for an XY carriage (see the module docstring).

    `state` is "Idle" (no blocks, no hold), "Run" (executing) or "Hold" (a feed hold or jog
    cancel in progress or complete; `hold_complete` tells which).
    """

    def __init__(self, limits: MotionLimits | None = None, position_mm: tuple[float, float] = (0.0, 0.0)):
        self.limits = limits or MotionLimits()
        x, y = (float(v) for v in position_mm)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise MotionError(f"position_mm must be finite, got {position_mm!r}")
        self._pos = (x, y)  # position at the start of the current block, or the rest position
        self._queue: deque[Block] = deque()
        self._s = 0.0  # distance travelled along the current block
        self._v = 0.0  # current speed along the current block
        self._planned_end = (x, y)  # where the last queued block ends
        self._prev_unit: tuple[float, float] | None = None  # unit vector of the last queued block
        self._hold = False
        self._hold_complete = False
        self._cancel = False
        self.feed_override_pct = 100
        self.rapid_override_pct = 100
        self.time_s = 0.0
        self.distance_mm = 0.0  # total path length travelled

    # ------------------------------------------------------------------ queries
    @property
    def position_mm(self) -> tuple[float, float]:
        if not self._queue:
            return self._pos
        b = self._queue[0]
        return (b.start[0] + b.unit[0] * self._s, b.start[1] + b.unit[1] * self._s)

    @property
    def velocity_mm_s(self) -> tuple[float, float]:
        if not self._queue:
            return (0.0, 0.0)
        u = self._queue[0].unit
        return (u[0] * self._v, u[1] * self._v)

    @property
    def speed_mm_s(self) -> float:
        return self._v if self._queue else 0.0

    @property
    def planned_end_mm(self) -> tuple[float, float]:
        """Where the machine ends once every queued block has run (the position for G91 jogs)."""
        return self._planned_end

    @property
    def queued(self) -> int:
        return len(self._queue)

    @property
    def free_blocks(self) -> int:
        return self.limits.planner_blocks - len(self._queue)

    @property
    def state(self) -> str:
        if self._hold:
            return "Hold"
        return "Run" if self._queue else "Idle"

    @property
    def hold_complete(self) -> bool:
        return self._hold and self._hold_complete

    @property
    def cancelling(self) -> bool:
        return self._cancel

    @property
    def current_block(self) -> Block | None:
        return self._queue[0] if self._queue else None

    def blocks(self) -> list[Block]:
        return list(self._queue)

    def stopping_distance_mm(self) -> float:
        """Distance needed to stop from the current speed at the current block's acceleration."""
        if not self._queue or self._v <= 0:
            return 0.0
        return self._v * self._v / (2.0 * self._queue[0].accel_mm_s2)

    # ------------------------------------------------------------------ commands
    def queue_line(
        self,
        x_mm: float,
        y_mm: float,
        feed_mm_min: float,
        *,
        kind: BlockKind = "feed",
        tag: Any = None,
    ) -> bool:
        """Append a line from the planned end to (x, y) at `feed_mm_min`.

        Returns False for a zero-length line (GRBL plans nothing for it). Raises PlannerFull when
        no block is free and MotionError for a non-finite target or a non-positive feed.
        """
        if not (math.isfinite(x_mm) and math.isfinite(y_mm)):
            raise MotionError(f"line target must be finite, got ({x_mm!r}, {y_mm!r})")
        if not (math.isfinite(feed_mm_min) and feed_mm_min > 0):
            raise MotionError(f"feed_mm_min must be positive and finite, got {feed_mm_min!r}")
        if self.free_blocks <= 0:
            raise PlannerFull(f"all {self.limits.planner_blocks} planner blocks are in use")
        sx, sy = self._planned_end
        dx, dy = x_mm - sx, y_mm - sy
        length = math.hypot(dx, dy)
        if length < 1e-6:
            return False
        unit = (dx / length, dy / length)
        lim = self.limits
        feed = max(feed_mm_min, lim.min_feed_mm_min) / 60.0
        feed = min(feed, _limit_by_axes(lim.vmax_mm_s, unit))
        accel = _limit_by_axes(lim.amax_mm_s2, unit)
        jsq = junction_speed_sqr(self._prev_unit, unit, lim.amax_mm_s2, lim.junction_deviation_mm)
        if not self._queue:
            # Starting from rest, the rest position is the block start.
            self._pos = (sx, sy)
            self._s = 0.0
            self._v = 0.0
        self._queue.append(
            Block((sx, sy), (x_mm, y_mm), length, unit, feed, accel, jsq, kind, tag)
        )
        self._planned_end = (x_mm, y_mm)
        self._prev_unit = unit
        if self._hold and not self._v:
            # Queued while holding at rest: stays held until resume.
            self._hold_complete = True
        self._replan()
        return True

    def hold(self) -> None:
        """Feed hold: decelerate to a stop along the path and wait for `resume`."""
        self._hold = True
        self._hold_complete = not self._queue or self._v <= 0.0

    def resume(self) -> None:
        """Cycle start after a hold: continue from rest with a fresh plan."""
        if not self._hold or not self._hold_complete or self._cancel:
            return
        self._hold = False
        self._hold_complete = False
        self._replan()

    def cancel(self) -> None:
        """Jog cancel: decelerate to a stop within the limits, then flush the queue."""
        if not self._queue:
            return
        self._cancel = True
        self._hold = True
        self._hold_complete = False
        if self._v <= 0.0:
            self._finish_hold()

    def abort(self) -> None:
        """Stop at once and flush the queue (a soft reset; GRBL then raises ALARM:3 if moving)."""
        self._pos = self.position_mm
        self._queue.clear()
        self._s = 0.0
        self._v = 0.0
        self._hold = False
        self._hold_complete = False
        self._cancel = False
        self._planned_end = self._pos
        self._prev_unit = None

    def set_position(self, x_mm: float, y_mm: float) -> None:
        """Redefine the rest position (homing); only while idle."""
        if self._queue:
            raise MotionError("set_position: the planner is not idle")
        self._pos = (float(x_mm), float(y_mm))
        self._planned_end = self._pos
        self._prev_unit = None

    def set_limits(self, limits: MotionLimits) -> None:
        """New limits apply to blocks queued from now on (as changed GRBL settings do)."""
        if limits.planner_blocks < len(self._queue):
            raise MotionError("set_limits: fewer planner blocks than are queued")
        self.limits = limits

    def set_overrides(self, feed_pct: int | None = None, rapid_pct: int | None = None) -> None:
        if feed_pct is not None:
            self.feed_override_pct = int(min(200, max(10, feed_pct)))
        if rapid_pct is not None:
            self.rapid_override_pct = int(min(100, max(25, rapid_pct)))
        self._replan()

    # ------------------------------------------------------------------ planning
    def _nominal(self, b: Block) -> float:
        if b.kind == "feed":
            v = b.feed_mm_s * self.feed_override_pct / 100.0
        elif b.kind == "rapid":
            v = b.feed_mm_s * self.rapid_override_pct / 100.0
        else:
            v = b.feed_mm_s
        return min(v, _limit_by_axes(self.limits.vmax_mm_s, b.unit))

    def _replan(self) -> None:
        q = self._queue
        n = len(q)
        if n == 0:
            return
        nominal = [self._nominal(b) for b in q]
        for b, v in zip(q, nominal, strict=True):
            b.nominal_mm_s = v
        # Backward pass: from a stop at the end of the queue.
        next_entry = 0.0
        for i in range(n - 1, 0, -1):
            b = q[i]
            cap = min(b.junction_sqr, nominal[i] ** 2, nominal[i - 1] ** 2)
            b.entry_sqr_mm2_s2 = min(cap, next_entry + 2.0 * b.accel_mm_s2 * b.length_mm)
            next_entry = b.entry_sqr_mm2_s2
        # Forward pass: from the executing block's present state.
        b0 = q[0]
        b0.entry_sqr_mm2_s2 = self._v * self._v
        reach = self._v * self._v + 2.0 * b0.accel_mm_s2 * max(0.0, b0.length_mm - self._s)
        for i in range(1, n):
            b = q[i]
            if b.entry_sqr_mm2_s2 > reach:
                b.entry_sqr_mm2_s2 = reach
            reach = b.entry_sqr_mm2_s2 + 2.0 * b.accel_mm_s2 * b.length_mm

    # ------------------------------------------------------------------ stepping
    def step(self, dt_s: float) -> None:
        """Advance the motion by `dt_s` seconds."""
        if not (dt_s >= 0 and math.isfinite(dt_s)):
            raise MotionError(f"dt_s must be >= 0 and finite, got {dt_s!r}")
        self.time_s += dt_s
        remaining = dt_s
        guard = 0
        while remaining > 1e-12 and self._queue:
            guard += 1
            if guard > 10_000:  # pragma: no cover - a planning bug, never silent
                raise RuntimeError("motion step did not converge")
            if self._hold:
                if self._hold_complete:
                    return
                remaining = self._step_hold(remaining)
            else:
                remaining = self._step_run(remaining)

    def _advance(self, t: float, accel: float) -> None:
        """Move along the current block for time t with constant acceleration `accel`."""
        d = self._v * t + 0.5 * accel * t * t
        self._s += d
        self.distance_mm += d
        self._v = max(0.0, self._v + accel * t)

    def _pop_block(self) -> None:
        b = self._queue.popleft()
        self._pos = b.end
        self._s = 0.0
        if not self._queue:
            self._v = 0.0
            if self._cancel:
                self._finish_hold()
            elif self._hold:
                self._hold_complete = True
        else:
            self._queue[0].entry_sqr_mm2_s2 = self._v * self._v

    def _finish_hold(self) -> None:
        self._v = 0.0
        if self._cancel:
            self._pos = self.position_mm
            self._queue.clear()
            self._s = 0.0
            self._planned_end = self._pos
            self._prev_unit = None
            self._cancel = False
            self._hold = False
            self._hold_complete = False
        else:
            # Held at rest part-way along the current block; resume replans from here.
            self._hold_complete = True

    def _step_hold(self, dt: float) -> float:
        b = self._queue[0]
        a = b.accel_mm_s2
        rest = b.length_mm - self._s
        v = self._v
        if v <= 0.0:
            self._finish_hold()
            return 0.0
        t_stop = v / a
        d_stop = v * v / (2.0 * a)
        if d_stop <= rest + _EPS_MM:
            t = min(dt, t_stop)
            self._advance(t, -a)
            if t >= t_stop - 1e-12:
                self._v = 0.0
                self._finish_hold()
                return 0.0
            return dt - t
        # The stop lies beyond this block: decelerate to its end and carry on.
        t_end = (v - math.sqrt(max(0.0, v * v - 2.0 * a * rest))) / a
        if t_end > dt:
            self._advance(dt, -a)
            return 0.0
        self._advance(t_end, -a)
        self._s = b.length_mm
        self._pop_block()
        return dt - t_end

    def _step_run(self, dt: float) -> float:
        q = self._queue
        b = q[0]
        a = b.accel_mm_s2
        v = self._v
        rest = b.length_mm - self._s
        if rest <= _EPS_MM:
            self._pop_block()
            return dt
        v_exit_sqr = q[1].entry_sqr_mm2_s2 if len(q) > 1 else 0.0
        v_nom = b.nominal_mm_s
        lim_sqr = v_exit_sqr + 2.0 * a * rest  # the deceleration curve at this point
        tol = 1e-9 * max(1.0, v_nom * v_nom)
        if v * v >= lim_sqr - tol:
            # On (or above) the deceleration curve: decelerate to the block end.
            if v <= 0.0:  # a negligible remainder at rest
                self._s = b.length_mm
                self._pop_block()
                return dt
            disc = max(0.0, v * v - 2.0 * a * rest)
            t_end = (v - math.sqrt(disc)) / a
            if t_end > dt:
                self._advance(dt, -a)
                return 0.0
            self._advance(t_end, -a)
            self._s = b.length_mm
            self._pop_block()
            return dt - t_end
        if v > v_nom + 1e-9:
            # Above the nominal speed (an override lowered it): decelerate to it.
            t_phase = (v - v_nom) / a
            d_phase = (v * v - v_nom * v_nom) / (2.0 * a)
            if d_phase >= rest:
                t_phase = (v - math.sqrt(max(0.0, v * v - 2.0 * a * rest))) / a
            t = min(dt, t_phase)
            self._advance(t, -a)
            if t >= t_phase and d_phase < rest:
                self._v = v_nom
            return self._after_phase(b, dt - t)
        if v < v_nom - 1e-9:
            # Accelerate until the nominal speed or the deceleration curve.
            t_nom = (v_nom - v) / a
            x_meet = (v_exit_sqr - v * v + 2.0 * a * rest) / (4.0 * a)  # distance from here
            v_meet = math.sqrt(max(0.0, v * v + 2.0 * a * x_meet))
            t_meet = (v_meet - v) / a
            if t_meet <= t_nom:
                t_phase, v_end = t_meet, v_meet
            else:
                t_phase, v_end = t_nom, v_nom
            t = min(dt, t_phase)
            self._advance(t, a)
            if t >= t_phase:
                self._v = v_end
            return self._after_phase(b, dt - t)
        # Cruise at the nominal speed until the deceleration point.
        self._v = v = v_nom
        d_cruise = rest - (v * v - v_exit_sqr) / (2.0 * a)
        t_phase = max(0.0, d_cruise) / v
        t = min(dt, t_phase)
        self._advance(t, 0.0)
        if t >= t_phase:
            # Land exactly on the deceleration curve.
            self._s = max(self._s, b.length_mm - (v * v - v_exit_sqr) / (2.0 * a))
        return self._after_phase(b, dt - t)

    def _after_phase(self, b: Block, remaining: float) -> float:
        if self._s >= b.length_mm - _EPS_MM:
            self._s = b.length_mm
            self._pop_block()
        return remaining


def trapezoid_time_s(length_mm: float, v_mm_s: float, a_mm_s2: float) -> float:
    """Time of a rest-to-rest move of `length_mm` at cruise speed v and acceleration a."""
    if length_mm <= 0:
        return 0.0
    v = v_mm_s
    d_ramp = v * v / a_mm_s2  # accelerate + decelerate distance
    if d_ramp >= length_mm:
        return 2.0 * math.sqrt(length_mm / a_mm_s2)
    return 2.0 * v / a_mm_s2 + (length_mm - d_ramp) / v


def summary(planner: LookAhead) -> dict[str, Any]:
    """A small dict of the planner state, for logs and the virtual rig's control interface."""
    x, y = planner.position_mm
    return {
        "state": planner.state,
        "x_mm": x,
        "y_mm": y,
        "speed_mm_s": planner.speed_mm_s,
        "queued": planner.queued,
    }
