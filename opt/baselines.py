"""Baseline paths of a requested length under the same limits as the planner: a smooth random walk
and a raster (lawnmower). Both are polylines time-parameterised by `opt.timing` (constant-
acceleration pieces, so speed and acceleration stay within the limits at every instant and the
path never teleports); strategies are compared at equal path length (within 1 %)."""

from __future__ import annotations

import math

import numpy as np

from opt.errors import InfeasibleError
from opt.limits import Limits
from opt.timing import parameterize_length
from opt.trajectory import Trajectory


def _check_request(path_mm: float, start: tuple[float, float], limits: Limits) -> None:
    if not (math.isfinite(path_mm) and path_mm > 0):
        raise InfeasibleError(f"path_mm: must be a positive length, got {path_mm!r}")
    limits.check_start(float(start[0]), float(start[1]))


def random_walk_polyline(
    path_mm: float,
    limits: Limits,
    start: tuple[float, float],
    rng: np.random.Generator,
    step_mm: float = 2.0,
    turn_rad_per_mm: float = 0.08,
    margin_mm: float = 1.0,
) -> np.ndarray:
    """A smooth random polyline from `start`: a random initial heading that diffuses by
    ``turn_rad_per_mm * sqrt(step)`` per step of `step_mm` and reflects off the workspace walls
    (kept `margin_mm` inside them)."""
    _check_request(path_mm, start, limits)
    x0, y0, x1, y1 = limits.workspace_mm
    m = min(margin_mm, 0.25 * (x1 - x0), 0.25 * (y1 - y0))
    lo = np.array([x0 + m, y0 + m])
    hi = np.array([x1 - m, y1 - m])
    n = math.ceil(path_mm / step_mm) + 1
    sd = turn_rad_per_mm * math.sqrt(step_mm)
    turns = rng.normal(0.0, sd, n)
    heading = rng.uniform(0.0, 2.0 * math.pi)
    pts = np.empty((n + 1, 2))
    pts[0] = np.clip(np.asarray(start, float), lo, hi)
    for i in range(n):
        heading += turns[i]
        d = np.array([math.cos(heading), math.sin(heading)])
        nxt = pts[i] + step_mm * d
        if nxt[0] < lo[0] or nxt[0] > hi[0]:
            heading = math.pi - heading
            d[0] = -d[0]
        if nxt[1] < lo[1] or nxt[1] > hi[1]:
            heading = -heading
            d[1] = -d[1]
        pts[i + 1] = np.clip(pts[i] + step_mm * d, lo, hi)
    if np.hypot(*(pts[0] - np.asarray(start, float))) > 1e-12:
        pts = np.vstack([np.asarray(start, float), pts])
    return pts


def random_walk(
    path_mm: float,
    limits: Limits,
    start: tuple[float, float],
    rng: np.random.Generator,
    dt: float = 0.1,
    **kwargs: float,
) -> Trajectory:
    """A smooth random walk of `path_mm` (within 0.1 %), from rest at `start`, ending at rest,
    sampled every dt seconds. Keyword arguments go to :func:`random_walk_polyline`."""
    _check_request(path_mm, start, limits)
    poly = random_walk_polyline(path_mm * 1.05 + 20.0, limits, start, rng, **kwargs)
    return parameterize_length(poly, limits, path_mm, dt)


def raster_polyline(path_mm: float, limits: Limits, start: tuple[float, float]) -> np.ndarray:
    """A lawnmower over the workspace: lanes along x, as few as make the path at least
    `path_mm` long (so the lanes are as widely spaced as the length allows and cover the whole
    workspace once), entered from the corner nearest `start`; run back and forth again when even
    lanes 1 mm apart are not long enough."""
    _check_request(path_mm, start, limits)
    x0, y0, x1, y1 = limits.workspace_mm
    s = np.asarray(start, float)
    width, height = x1 - x0, y1 - y0

    def lanes(n: int) -> np.ndarray:
        h = height / n
        xl, xr = x0 + min(0.5 * h, 0.25 * width), x1 - min(0.5 * h, 0.25 * width)
        ys = y0 + (np.arange(n) + 0.5) * h
        best = None
        for flip_x in (False, True):
            for flip_y in (False, True):
                yy = ys[::-1] if flip_y else ys
                pts = []
                for j, y in enumerate(yy):
                    a, b = (xl, xr) if (j % 2 == 0) != flip_x else (xr, xl)
                    pts += [(a, y), (b, y)]
                p = np.array(pts)
                d = float(np.hypot(*(p[0] - s)))
                if best is None or d < best[0]:
                    best = (d, p)
        assert best is not None
        return np.vstack([s, best[1]])

    def length(p: np.ndarray) -> float:
        return float(np.sum(np.hypot(*np.diff(p, axis=0).T)))

    need = path_mm * 1.05 + 20.0
    n_max = max(2, int(height))
    for n in range(1, n_max + 1):
        p = lanes(n)
        if length(p) >= need:
            return p
    p = lanes(n_max)
    loop = np.vstack([p[1:], p[-2:0:-1]])
    while length(p) < need:
        p = np.vstack([p, loop])
    return p


def raster(
    path_mm: float, limits: Limits, start: tuple[float, float], dt: float = 0.1
) -> Trajectory:
    """A raster of `path_mm` (within 0.1 %) from rest at `start`, ending at rest, sampled every
    dt seconds."""
    return parameterize_length(raster_polyline(path_mm, limits, start), limits, path_mm, dt)
