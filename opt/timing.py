"""Time-parameterise a polyline under per-axis speed and acceleration limits.

The motion is made of constant-acceleration pieces only, so the limits hold exactly at every
instant (not just at samples):

- on each straight segment the speed follows a trapezoid (accelerate, cruise, brake) under the
  segment's own limits: the per-axis limits divided by the largest component of its direction;
- each interior vertex is passed with a parabolic blend: the velocity turns linearly from
  ``s u_in`` to ``s u_out`` in ``tau = s |u_out - u_in|_inf / amax``, starting ``s tau / 2``
  before the vertex and ending as far after it (so no axis ever exceeds amax, and the blend stays
  inside the convex hull of the corner: a convex workspace is never left);
- the vertex speeds s come from the classic forward/backward passes, capped so that a blend never
  uses more than half of an adjacent segment.

A sharp corner is taken slowly, a gentle one at speed. The path runs from rest at the first
point; it ends at rest at the last point unless ``stop_at_end`` is False.
"""

from __future__ import annotations

import math

import numpy as np

from opt.errors import InfeasibleError
from opt.limits import Limits
from opt.trajectory import Trajectory

Piece = tuple[float, np.ndarray, np.ndarray, np.ndarray]  # duration, p0, v0, a


def _clean(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must be an (n, 2) array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points must be finite")
    if p.shape[0] == 0:
        raise ValueError("points: empty polyline")
    keep = np.concatenate([[True], np.hypot(*np.diff(p, axis=0).T) > 1e-9])
    return p[keep]


def vertex_speeds(points: np.ndarray, limits: Limits, stop_at_end: bool = True) -> np.ndarray:
    """The speed at each vertex of a (cleaned) polyline: (n,) array, 0 at the first point."""
    p = points
    n = p.shape[0]
    if n < 2:
        return np.zeros(n)
    seg = np.diff(p, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    u = seg / length[:, None]
    uinf = np.max(np.abs(u), axis=1)
    vs = limits.vmax_mm_s / uinf  # along-segment speed limit
    acc = limits.amax_mm_s2 / uinf  # along-segment acceleration limit
    c = np.zeros(n)  # blend distance per unit speed^2: d_i = c_i s_i^2
    cap = np.full(n, np.inf)
    du = np.max(np.abs(u[1:] - u[:-1]), axis=1)
    c[1:-1] = du / (2.0 * limits.amax_mm_s2)
    cap[1:-1] = np.minimum(vs[1:], vs[:-1])
    half = 0.5 * np.minimum(length[1:], length[:-1])
    with np.errstate(divide="ignore"):
        cap[1:-1] = np.minimum(cap[1:-1], np.where(du > 0, np.sqrt(half / np.where(du > 0, c[1:-1], 1.0)), np.inf))
    cap[0] = 0.0
    cap[-1] = 0.0 if stop_at_end else vs[-1]
    s2 = cap**2
    for i in range(n - 1):  # forward: what can be reached from the previous vertex
        a2 = 2.0 * acc[i]
        lim = (s2[i] * (1.0 - a2 * c[i]) + a2 * length[i]) / (1.0 + a2 * c[i + 1])
        s2[i + 1] = min(s2[i + 1], max(lim, 0.0))
    for i in range(n - 2, -1, -1):  # backward: what can still brake for the next vertex
        a2 = 2.0 * acc[i]
        lim = (s2[i + 1] * (1.0 - a2 * c[i + 1]) + a2 * length[i]) / (1.0 + a2 * c[i])
        s2[i] = min(s2[i], max(lim, 0.0))
    return np.sqrt(s2)


def pieces(points: np.ndarray, limits: Limits, stop_at_end: bool = True) -> list[Piece]:
    """The constant-acceleration pieces (duration, start position, start velocity, acceleration)
    of the time-optimal-within-this-scheme motion along the polyline."""
    p = _clean(points)
    if p.shape[0] < 2:
        return []
    s = vertex_speeds(p, limits, stop_at_end)
    seg = np.diff(p, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    u = seg / length[:, None]
    uinf = np.max(np.abs(u), axis=1)
    amax = limits.amax_mm_s2
    out: list[Piece] = []
    n = p.shape[0]
    d = np.zeros(n)
    tau = np.zeros(n)
    for i in range(1, n - 1):
        du = float(np.max(np.abs(u[i] - u[i - 1])))
        tau[i] = s[i] * du / amax
        d[i] = 0.5 * s[i] * tau[i]
    for i in range(n - 1):
        if i > 0 and tau[i] > 0:
            a = s[i] * (u[i] - u[i - 1]) / tau[i]
            out.append((float(tau[i]), p[i] - u[i - 1] * d[i], s[i] * u[i - 1], a))
        ell = max(float(length[i] - d[i] - d[i + 1]), 0.0)
        vs = limits.vmax_mm_s / uinf[i]
        acc = amax / uinf[i]
        sa, sb = float(s[i]), float(s[i + 1])
        start = p[i] + u[i] * d[i]
        vp = min(vs, math.sqrt(max((2.0 * acc * ell + sa * sa + sb * sb) / 2.0, 0.0)))
        vp = max(vp, sa, sb)
        la = max((vp * vp - sa * sa) / (2.0 * acc), 0.0)
        lb = max((vp * vp - sb * sb) / (2.0 * acc), 0.0)
        lc = max(ell - la - lb, 0.0)
        pos = start
        if vp - sa > 0:
            dur = (vp - sa) / acc
            out.append((dur, pos, sa * u[i], acc * u[i]))
            pos = pos + u[i] * la
        if lc > 0 and vp > 0:
            out.append((lc / vp, pos, vp * u[i], np.zeros(2)))
            pos = pos + u[i] * lc
        if vp - sb > 0:
            dur = (vp - sb) / acc
            out.append((dur, pos, vp * u[i], -acc * u[i]))
    return [pc for pc in out if pc[0] > 0]


def sample_pieces(pcs: list[Piece], dt: float, start: np.ndarray | None = None) -> Trajectory:
    """Sample constant-acceleration pieces every dt seconds. Samples stay evenly spaced: when the
    motion ends at rest between two sample times, the last sample repeats the final position one
    step later; a motion that ends moving is sampled up to its last full step."""
    if not pcs:
        p0 = np.zeros(2) if start is None else np.asarray(start, float)
        z = np.zeros(1)
        return Trajectory(z, z + p0[0], z + p0[1], z, z, z, z)
    dur = np.array([pc[0] for pc in pcs])
    t0 = np.concatenate([[0.0], np.cumsum(dur)])
    total = float(t0[-1])
    n = math.floor(total / dt + 1e-9)
    end_v = pcs[-1][2] + pcs[-1][3] * pcs[-1][0]
    at_rest = float(np.max(np.abs(end_v))) < 1e-9
    if at_rest and total - n * dt > 1e-9:
        n += 1
    ts = np.arange(n + 1) * dt
    k = np.clip(np.searchsorted(t0, ts, side="right") - 1, 0, len(pcs) - 1)
    tau = np.minimum(ts - t0[k], dur[k])[:, None]
    P0 = np.array([pc[1] for pc in pcs])[k]
    V0 = np.array([pc[2] for pc in pcs])[k]
    A = np.array([pc[3] for pc in pcs])[k]
    pos = P0 + V0 * tau + 0.5 * A * tau**2
    vel = V0 + A * tau
    A = np.where((ts > total)[:, None], 0.0, A)
    return Trajectory(ts, pos[:, 0], pos[:, 1], vel[:, 0], vel[:, 1], A[:, 0], A[:, 1])


def time_parameterize(
    points: np.ndarray, limits: Limits, dt: float = 0.1, stop_at_end: bool = True
) -> Trajectory:
    """The trajectory along a polyline (n, 2) in mm, from rest, under the per-axis limits of
    `limits`, sampled every dt seconds (the last sample at the end of the motion).

    Raises InfeasibleError when a point lies outside the workspace."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be positive, got {dt!r}")
    p = _clean(points)
    x0, y0, x1, y1 = limits.workspace_mm
    tol = 1e-9
    if np.any((p[:, 0] < x0 - tol) | (p[:, 0] > x1 + tol) | (p[:, 1] < y0 - tol) | (p[:, 1] > y1 + tol)):
        raise InfeasibleError("polyline: a point lies outside the workspace")
    return sample_pieces(pieces(p, limits, stop_at_end), dt, p[0])


def cut_polyline(points: np.ndarray, length_mm: float) -> np.ndarray:
    """The first `length_mm` of a polyline (the last point interpolated on its segment)."""
    p = _clean(points)
    seg = np.hypot(*np.diff(p, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if length_mm >= cum[-1]:
        return p
    i = int(np.searchsorted(cum, length_mm, side="right"))
    f = (length_mm - cum[i - 1]) / seg[i - 1]
    end = p[i - 1] + f * (p[i] - p[i - 1])
    return np.vstack([p[:i], end])


def parameterize_length(
    points: np.ndarray, limits: Limits, length_mm: float, dt: float = 0.1, rtol: float = 1e-3
) -> Trajectory:
    """Time-parameterise a prefix of the polyline whose run (blends included) is `length_mm`
    long, within `rtol`. The polyline must be long enough (blends only shorten it)."""
    p = _clean(points)
    total = float(np.sum(np.hypot(*np.diff(p, axis=0).T)))
    if total < length_mm * (1 - rtol):
        raise InfeasibleError(f"polyline of {total:.1f} mm is shorter than the requested {length_mm:.1f} mm")
    lo, hi = length_mm, total
    cut = min(length_mm, total)
    traj = time_parameterize(cut_polyline(p, cut), limits, dt)
    for _ in range(40):
        got = _run_length(traj)
        if abs(got - length_mm) <= rtol * length_mm:
            return traj
        if got < length_mm:
            lo = cut
            cut = min(hi, cut + (length_mm - got))
            if cut <= lo:
                cut = 0.5 * (lo + hi)
        else:
            hi = cut
            cut = 0.5 * (lo + hi)
        traj = time_parameterize(cut_polyline(p, cut), limits, dt)
    return traj


def _run_length(traj: Trajectory) -> float:
    return traj.path_mm
