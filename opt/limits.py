"""The gantry's motion limits and the checks every planned or baseline path must pass."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from opt.errors import InfeasibleError, LimitsError
from opt.grid import TOKEN_RECT, Rect, check_rect


@dataclass(frozen=True)
class Limits:
    """Per-axis motion limits and the reachable workspace of a 2-D gantry.

    vmax_mm_s: largest speed of each axis (mm/s); the X-Carve's default is 120.
    amax_mm_s2: largest acceleration of each axis (mm/s^2); the X-Carve's default is 500.
    workspace_mm: the rectangle (x0, y0, x1, y1) the sensor may reach (mm), in the scene frame;
        it may be smaller than or offset from the token.
    jmax_mm_s3: largest jerk of each axis (mm/s^3), or None for no jerk limit.
    """

    vmax_mm_s: float = 120.0
    amax_mm_s2: float = 500.0
    workspace_mm: Rect = TOKEN_RECT
    jmax_mm_s3: float | None = None

    def __post_init__(self) -> None:
        for name in ("vmax_mm_s", "amax_mm_s2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise LimitsError(f"{name}: must be a positive number, got {v!r}")
            object.__setattr__(self, name, float(v))
        j = self.jmax_mm_s3
        if j is not None:
            if isinstance(j, bool) or not isinstance(j, int | float) or not math.isfinite(j) or j <= 0:
                raise LimitsError(f"jmax_mm_s3: must be a positive number or None, got {j!r}")
            object.__setattr__(self, "jmax_mm_s3", float(j))
        object.__setattr__(self, "workspace_mm", check_rect(self.workspace_mm, "workspace_mm"))

    def check_start(self, x: float, y: float) -> None:
        """Raise InfeasibleError when the point (x, y) lies outside the workspace."""
        x0, y0, x1, y1 = self.workspace_mm
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InfeasibleError(f"start: must be finite, got ({x!r}, {y!r})")
        tol = 1e-9 * max(x1 - x0, y1 - y0)
        if not (x0 - tol <= x <= x1 + tol and y0 - tol <= y <= y1 + tol):
            raise InfeasibleError(
                f"start ({x:g}, {y:g}) mm lies outside the workspace "
                f"({x0:g}, {y0:g}, {x1:g}, {y1:g}) mm"
            )

    def check_velocity(self, vx: float, vy: float) -> None:
        """Raise InfeasibleError when a start velocity exceeds the speed limit."""
        if not (math.isfinite(vx) and math.isfinite(vy)):
            raise InfeasibleError(f"start velocity: must be finite, got ({vx!r}, {vy!r})")
        # 1e-6: a plan's end velocity may sit at vmax to the solver's bound tolerance
        if max(abs(vx), abs(vy)) > self.vmax_mm_s * (1 + 1e-6):
            raise InfeasibleError(
                f"start velocity ({vx:g}, {vy:g}) mm/s exceeds vmax {self.vmax_mm_s:g} mm/s"
            )


def check_path(t: np.ndarray, x: np.ndarray, y: np.ndarray, limits: Limits) -> dict[str, Any]:
    """Largest per-axis speed and acceleration by finite differences of the samples (as the
    benchmark yardstick measures them) and the number of samples outside the workspace."""
    t = np.ravel(np.asarray(t, float))
    x = np.ravel(np.asarray(x, float))
    y = np.ravel(np.asarray(y, float))
    dt = np.diff(t)
    if t.size < 2 or np.any(dt <= 0):
        raise ValueError("a path needs at least 2 samples at increasing times")
    vx, vy = np.diff(x) / dt, np.diff(y) / dt
    v = float(max(np.abs(vx).max(), np.abs(vy).max()))
    if t.size > 2:
        ax, ay = np.diff(vx) / dt[1:], np.diff(vy) / dt[1:]
        a = float(max(np.abs(ax).max(), np.abs(ay).max()))
    else:
        a = 0.0
    x0, y0, x1, y1 = limits.workspace_mm
    tol = 1e-6
    oob = int(np.sum((x < x0 - tol) | (x > x1 + tol) | (y < y0 - tol) | (y > y1 + tol)))
    return dict(max_axis_speed=v, max_axis_acc=a, out_of_bounds=oob)
