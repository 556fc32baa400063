"""What the machine allows, pure: the workspace and rates derived from `$$`, `$I` and the work
offset, and the checks of a target or a path against them (nothing is sent when one fails)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from opt.grid import TOKEN_RECT
from rig.grbl import protocol as P
from rig.grbl.config import GrblConfig
from rig.grbl.errors import GrblConfigError, PathError, WorkspaceError
from rig.grbl.records import GrblLimits

Box = tuple[float, float, float, float]


def derive_limits(
    ms: P.MachineSettings,
    config: GrblConfig,
    *,
    force_origin: bool = False,
    wco: tuple[float, float, float] | None = None,
    work_xy_mm: tuple[float, float] | None = None,
) -> tuple[GrblLimits, Box, str]:
    """The limits, the soft-limit box in machine coordinates, and where the box came from.

    force_origin: the build option `Z` (HOMING_FORCE_SET_ORIGIN) from `$I`; wco: the work offset;
    work_xy_mm: the machine's reported position in the work frame (a position outside the box
    the build options imply but inside the mirrored one means the firmware was built the other
    way: believe the machine). The workspace is the configured one, or the 145 mm token, kept
    `edge_margin_mm` inside the box (GRBL compares float32 targets)."""
    wco = wco or (0.0, 0.0, 0.0)
    env_m = config.envelope_mm or P.machine_envelope_mm(ms, force_origin)
    source = "config" if config.envelope_mm else "$130/$131, $I, $23"
    if config.envelope_mm is None and work_xy_mm is not None:
        m = (work_xy_mm[0] + wco[0], work_xy_mm[1] + wco[1])
        box = [(env_m[0], env_m[2]), (env_m[1], env_m[3])]
        for axis, t in ((0, ms.travel_mm[0]), (1, ms.travel_mm[1])):
            lo, hi = box[axis]
            if not (lo - 0.5 <= m[axis] <= hi + 0.5):
                alt = (0.0, t) if lo < 0 else (-t, 0.0)
                if alt[0] - 0.5 <= m[axis] <= alt[1] + 0.5:
                    box[axis] = alt
                    source = "inferred from the machine position"
        env_m = (box[0][0], box[1][0], box[0][1], box[1][1])
    env = (env_m[0] - wco[0], env_m[1] - wco[1], env_m[2] - wco[0], env_m[3] - wco[1])
    eps = 1e-6
    mg = config.edge_margin_mm
    inner = (env[0] + mg, env[1] + mg, env[2] - mg, env[3] - mg)
    if config.workspace_mm is not None:
        ws = config.workspace_mm
        if ws[0] < env[0] - eps or ws[1] < env[1] - eps or ws[2] > env[2] + eps or ws[3] > env[3] + eps:
            raise GrblConfigError(
                f"workspace {ws} (scene/work frame) is outside the machine's travel {env} "
                f"($130/$131 with work offset {wco[:2]})"
            )
        ws = (max(ws[0], inner[0]), max(ws[1], inner[1]), min(ws[2], inner[2]), min(ws[3], inner[3]))
    else:
        tok = TOKEN_RECT
        ws = (max(tok[0], inner[0]), max(tok[1], inner[1]), min(tok[2], inner[2]), min(tok[3], inner[3]))
        if not (ws[2] > ws[0] and ws[3] > ws[1]):
            raise GrblConfigError(
                f"the 145 mm token does not overlap the machine's travel {env} in the work "
                "frame: set the G54 zero at the token's lower-left corner, or give workspace_mm"
            )
    vmax = ms.vmax_mm_s
    amax = ms.amax_mm_s2
    if not all(v > 0 for v in (*vmax, *amax)):
        raise GrblConfigError(f"$110/$111 and $120/$121 must be positive, got {vmax}, {amax}")
    ws_f = (float(ws[0]), float(ws[1]), float(ws[2]), float(ws[3]))
    return GrblLimits(vmax_mm_s=vmax, amax_mm_s2=amax, workspace_mm=ws_f), env_m, source


def check_target(limits: GrblLimits, x: float, y: float, where: str = "target") -> None:
    """WorkspaceError unless (x, y) is finite and inside the workspace."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise WorkspaceError(f"{where} ({x!r}, {y!r}) is not finite")
    x0, y0, x1, y1 = limits.workspace_mm
    eps = 1e-6
    if not (x0 - eps <= x <= x1 + eps and y0 - eps <= y <= y1 + eps):
        raise WorkspaceError(
            f"{where} ({x:.3f}, {y:.3f}) mm is outside the workspace "
            f"x {x0:g}..{x1:g}, y {y0:g}..{y1:g} mm; nothing was sent"
        )


def check_path(limits: GrblLimits, config: GrblConfig, position_mm: tuple[float, float],
               t_s: Any, x_mm: Any, y_mm: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The path as arrays, or PathError/WorkspaceError naming the first point at fault: shapes,
    finite values, strictly increasing times, the workspace, the per-axis rates ($110/$111 with
    `speed_tolerance`) and a start within `start_tolerance_mm` of the position."""
    try:
        t = np.asarray(t_s, dtype=float)
        x = np.asarray(x_mm, dtype=float)
        y = np.asarray(y_mm, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PathError(f"path arrays must be numeric: {exc}") from None
    if t.ndim != 1 or x.shape != t.shape or y.shape != t.shape:
        raise PathError(f"t, x, y must be 1-d of one length, got {t.shape}, {x.shape}, {y.shape}")
    if t.size < 2:
        raise PathError("a path needs at least two points")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise PathError("path contains NaN or infinite values")
    if not np.all(np.diff(t) > 0):
        i = int(np.argmax(~(np.diff(t) > 0)))
        raise PathError(f"path times must increase strictly (t[{i}]={t[i]}, t[{i + 1}]={t[i + 1]})")
    x0, y0, x1, y1 = limits.workspace_mm
    out = (x < x0 - 1e-6) | (x > x1 + 1e-6) | (y < y0 - 1e-6) | (y > y1 + 1e-6)
    if out.any():
        i = int(np.argmax(out))
        check_target(limits, float(x[i]), float(y[i]), where=f"path point {i}")
    vx = np.abs(np.diff(x) / np.diff(t))
    vy = np.abs(np.diff(y) / np.diff(t))
    tol = 1.0 + config.speed_tolerance
    for axis, v, vm in (("x", vx, limits.vmax_mm_s[0]), ("y", vy, limits.vmax_mm_s[1])):
        if v.max() > vm * tol:
            i = int(np.argmax(v))
            raise PathError(
                f"path needs {v[i]:.1f} mm/s on {axis} between points {i} and {i + 1}; "
                f"the machine is set to {vm:.1f} mm/s (${110 if axis == 'x' else 111})"
            )
    px, py = position_mm
    d = math.hypot(x[0] - px, y[0] - py)
    if d > config.start_tolerance_mm:
        raise PathError(
            f"path starts at ({x[0]:.2f}, {y[0]:.2f}) mm but the machine is at "
            f"({px:.2f}, {py:.2f}) mm ({d:.2f} mm away): move_to() the start first"
        )
    return t, x, y
