"""Cutting a planned path into GRBL jog segments that the controller can follow on time.

GRBL runs a queue of straight blocks and slows at every corner between two of them: a junction
of deflection phi (small) is limited to v^2 = 8 a delta / phi^2 by its junction deviation delta
(`$11`) and acceleration a (`$120/$121`). Plain segments of a fixed duration along a curved path
therefore fall behind the plan (an ergodic plan sampled every 0.1 s at full acceleration ends
seconds late). `plan_segments(..., smooth=True)` joins the plan's knots by a C1 cubic Hermite
curve (tangents from the knots, `np.gradient`), and keeps each segment short enough that its
corner does not force GRBL below the planned speed: a segment of duration d on a path with normal
acceleration a_n turns by phi = a_n d / v, so d <= safety * sqrt(8 a delta) / a_n, never below
`min_segment_s` (GRBL parses a block in a few ms).

Used by both the rig's GRBL driver and the simulator's lockstep gantry, so that the simulation
streams exactly what the rig streams.
"""

from __future__ import annotations

import math

import numpy as np

Segment = tuple[float, float, float, float, float]  # t_start, t_end, x_end, y_end, feed_mm_min


def _hermite(t: np.ndarray, p: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of samples p(t) at tq (scipy's CubicHermiteSpline), tangents
    by central differences."""
    from scipy.interpolate import CubicHermiteSpline

    return np.asarray(CubicHermiteSpline(t, p, np.gradient(p, t), extrapolate=True)(tq))


def plan_segments(
    t_s: np.ndarray,
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    segment_s: float,
    min_step_mm: float = 0.002,
    *,
    smooth: bool = False,
    min_segment_s: float = 0.015,
    junction_accel_mm_s2: float | None = None,
    junction_deviation_mm: float | None = None,
    workspace_mm: tuple[float, float, float, float] | None = None,
    safety: float = 0.5,
    step_mm: tuple[float, float] | None = None,
) -> list[Segment]:
    """Cut a path into jog segments: (t_start, t_end, x_end, y_end, feed_mm_min).

    Plain: segments of `segment_s` along the piecewise-linear path. With `smooth`, the knots are
    joined by a cubic Hermite curve (clipped to the workspace) and, given GRBL's junction
    acceleration and deviation, each segment is kept short enough that its corner does not slow
    GRBL below the planned speed (module docstring). Segments too short for GRBL's resolution are
    merged into the next: shorter than `min_step_mm`, or, given the machine's step size per axis
    (`step_mm`: 1/$100, 1/$101), moving less than one step along both axes, which GRBL would round
    to an empty block and drop together with its time (planner.c rounds every target to whole
    steps); a move of at least one step along an axis is at least one step after rounding. The
    feed of each is its length over its duration, at least GRBL's minimum of 1 mm/min."""
    t = np.asarray(t_s, dtype=float) - float(t_s[0])
    x = np.asarray(x_mm, dtype=float)
    y = np.asarray(y_mm, dtype=float)
    total = float(t[-1])
    if smooth and t.size >= 3:
        dt_f = min(0.005, segment_s / 4)
        tf = np.append(np.arange(0.0, total, dt_f), total)
        xf = _hermite(t, x, tf)
        yf = _hermite(t, y, tf)
        if workspace_mm is not None:
            xf = np.clip(xf, workspace_mm[0], workspace_mm[2])
            yf = np.clip(yf, workspace_mm[1], workspace_mm[3])
        dur = np.full(tf.size, float(segment_s))
        if junction_accel_mm_s2 and junction_deviation_mm and junction_deviation_mm > 0:
            vx, vy = np.gradient(xf, tf), np.gradient(yf, tf)
            ax, ay = np.gradient(vx, tf), np.gradient(vy, tf)
            speed = np.hypot(vx, vy)
            a_n = np.abs(vx * ay - vy * ax) / np.maximum(speed, 1e-9)
            a_n[speed < 1e-6] = 0.0
            limit = safety * math.sqrt(8.0 * junction_accel_mm_s2 * junction_deviation_mm)
            with np.errstate(divide="ignore"):
                dur = np.clip(np.where(a_n > 0, limit / a_n, np.inf), min_segment_s, segment_s)
        cuts = [0]
        i, last = 0, tf.size - 1
        while i < last:
            j = i + 1
            d_min = min(dur[i], dur[j])
            while j < last and tf[j + 1] - tf[i] <= min(d_min, dur[j + 1]) + 1e-12:
                j += 1
                d_min = min(d_min, dur[j])
            cuts.append(j)
            i = j
        tk, xk, yk = tf[cuts], xf[cuts], yf[cuts]
    else:
        n = max(1, math.ceil(total / segment_s - 1e-9))
        tk = np.linspace(0.0, total, n + 1)
        xk = np.interp(tk, t, x)
        yk = np.interp(tk, t, y)
    segs: list[Segment] = []
    t_start, x0, y0 = 0.0, float(xk[0]), float(yk[0])
    n = tk.size - 1
    sx, sy = step_mm if step_mm is not None else (0.0, 0.0)
    if not (sx >= 0 and sy >= 0 and math.isfinite(sx) and math.isfinite(sy)):
        raise ValueError(f"step_mm must be finite and >= 0, got {step_mm!r}")
    for i in range(1, n + 1):
        d = math.hypot(xk[i] - x0, yk[i] - y0)
        under_step = abs(xk[i] - x0) < sx and abs(yk[i] - y0) < sy
        if (d < min_step_mm or under_step) and i < n:
            continue
        if d < min_step_mm:  # a final stretch at rest: nothing to send
            break
        if under_step and segs:  # the end lies under a step from the last target: end there
            t_start, _, _, _, _ = segs.pop()
            x0, y0 = (segs[-1][2], segs[-1][3]) if segs else (float(xk[0]), float(yk[0]))
            d = math.hypot(xk[i] - x0, yk[i] - y0)
        dt = float(tk[i]) - t_start
        feed = max(1.0, d / dt * 60.0)
        segs.append((t_start, float(tk[i]), float(xk[i]), float(yk[i]), feed))
        t_start, x0, y0 = float(tk[i]), float(xk[i]), float(yk[i])
    return segs


class PaceKeeper:
    """Keeps GRBL on the plan's clock while a path is streamed.

    GRBL falls behind a path streamed as jogs: it slows at junctions and on its acceleration
    ramps, so the delay of the executed path behind the plan grows along the path (an ergodic
    plan at full limits, 30 s: from 0.04 s to 0.17 s, several mm of error at any one delay). The
    keeper measures the delay from status reports (the plan time whose point of the streamed
    segment path lies nearest the reported position, searched within `window_s` of the last
    estimate), takes the median delay over `reference_s` of the path as the reference, and from
    then on scales the feeds of the segments still to be sent by `1 + (delay - reference) /
    time_constant_s`, clipped to [min_factor, max_factor]: a proportional controller on the
    delay, which GRBL then follows within its own limits. Pure numerics; `factor` is read by the
    streamer, `report` is fed by the status reports."""

    def __init__(self, segments: list[Segment], x0_mm: float, y0_mm: float, *,
                 reference_s: tuple[float, float] = (0.3, 1.0), time_constant_s: float = 1.0,
                 min_factor: float = 0.9, max_factor: float = 1.15, window_s: float = 0.3) -> None:
        if not segments:
            raise ValueError("PaceKeeper needs at least one segment")
        if not (time_constant_s > 0 and 0 < min_factor <= 1.0 <= max_factor and window_s > 0):
            raise ValueError("PaceKeeper: time_constant_s > 0, min_factor <= 1 <= max_factor, window_s > 0")
        self.t = np.array([0.0, *[s[1] for s in segments]])
        self.x = np.array([x0_mm, *[s[2] for s in segments]])
        self.y = np.array([y0_mm, *[s[3] for s in segments]])
        self.reference_s = reference_s
        self.time_constant_s = time_constant_s
        self.min_factor, self.max_factor = min_factor, max_factor
        self.window_s = window_s
        self.delay_s = math.nan  # the latest estimate
        self.reference_delay_s: float | None = None
        self.factor = 1.0
        self._early: list[float] = []

    def plan_time(self, x_mm: float, y_mm: float, guess_s: float) -> float:
        """The plan time near guess_s whose point lies nearest (x, y)."""
        lo = max(0.0, guess_s - self.window_s)
        hi = min(float(self.t[-1]), guess_s + self.window_s)
        if hi <= lo:
            return min(max(guess_s, 0.0), float(self.t[-1]))
        tq = np.arange(lo, hi + 1e-9, 0.001)
        d2 = (np.interp(tq, self.t, self.x) - x_mm) ** 2 + (np.interp(tq, self.t, self.y) - y_mm) ** 2
        return float(tq[int(np.argmin(d2))])

    def report(self, t_s: float, x_mm: float, y_mm: float) -> float:
        """A status report received t_s after the path's start; returns the new feed factor."""
        if not (0.0 <= t_s <= float(self.t[-1])):
            return self.factor
        guess = t_s - (self.delay_s if math.isfinite(self.delay_s) else 0.0)
        self.delay_s = t_s - self.plan_time(x_mm, y_mm, guess)
        a, b = self.reference_s
        if t_s < a:
            return self.factor
        if t_s < b:
            self._early.append(self.delay_s)
            return self.factor
        if self.reference_delay_s is None:
            self.reference_delay_s = float(np.median(self._early)) if self._early else self.delay_s
        f = 1.0 + (self.delay_s - self.reference_delay_s) / self.time_constant_s
        self.factor = float(min(self.max_factor, max(self.min_factor, f)))
        return self.factor
