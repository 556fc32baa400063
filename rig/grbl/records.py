"""The driver's records (pure data): limits, commands as sent, status reports in the scene
frame, and the tracking statistics of a followed path."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.grbl import protocol as P

INCH_MM = 25.4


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
    t_query_s: float = math.nan  # host time of the `?` this report answered; nan if not paired


@dataclass(frozen=True)
class TrackingStats:
    """Commanded versus reported position over a followed path."""

    n_reports: int
    rms_mm: float
    max_mm: float
    p95_mm: float
    lag_s: float  # the delay of reported behind plan that minimises the RMS error (< 0: ahead)
    rms_at_lag_mm: float
    duration_s: float  # from the first segment sent to Idle

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}



def tracking_stats(
    t_plan: np.ndarray,
    x_plan: np.ndarray,
    y_plan: np.ndarray,
    t0_host_s: float,
    status: Sequence[Any],
    *,
    t_end_host_s: float | None = None,
    max_lag_s: float = 0.5,
    min_lag_s: float = -0.2,
) -> TrackingStats:
    """Error between the plan (times from 0, started at host time t0) and status reports; the
    best single delay is searched over [min_lag_s, max_lag_s] in 5 ms steps. It may be negative:
    a machine ahead of the plan (GRBL dropping a block's time, a pace keeper that overshoots)."""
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
    lags = np.arange(round(min_lag_s / 0.005), round(max_lag_s / 0.005) + 1) * 0.005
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


def status_record(st: P.Status, raw: bytes, t_host_s: float,
                  wco: tuple[float, float, float] | None, inches: bool = False,
                  t_query_s: float = math.nan,
                  ) -> tuple[GrblStatus, tuple[float, float, float] | None]:
    """A parsed report in the work (scene) frame, mm, and the work offset it implies (its own
    `WCO:` field, else the last one known). GRBL reports either MPos or WPos ($10 bit 0), in
    inches with $13=1; WPos = MPos - WCO."""
    scale = INCH_MM if inches else 1.0
    if st.wco is not None:
        wco = (st.wco[0] * scale, st.wco[1] * scale, st.wco[2] * scale)
    w = wco or (0.0, 0.0, 0.0)
    if st.wpos is not None:
        pos = tuple(v * scale for v in st.wpos[:3])
    else:
        if st.mpos is None:
            raise P.GrblParseError("status report without MPos or WPos")
        pos = tuple(v * scale - o for v, o in zip(st.mpos[:3], w, strict=True))
    rec = GrblStatus(
        t_host_s=t_host_s,
        state=st.state,
        x_mm=pos[0],
        y_mm=pos[1],
        z_mm=pos[2],
        feed_mm_min=(st.feed or 0.0) * scale,
        substate=st.substate,
        planner_free=st.planner_free,
        rx_free=st.rx_free,
        raw=raw.decode("ascii", "replace"),
        t_query_s=t_query_s,
    )
    return rec, wco


def move_time(dist_mm: float, v_mm_s: float, a_mm_s2: float) -> float:
    """Duration of a rest-to-rest trapezoidal move, s."""
    if dist_mm <= 0:
        return 0.0
    d_acc = v_mm_s**2 / a_mm_s2
    if dist_mm >= d_acc:
        return dist_mm / v_mm_s + v_mm_s / a_mm_s2
    return 2.0 * math.sqrt(dist_mm / a_mm_s2)
