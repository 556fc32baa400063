"""What `hapctl rig check | follow | calibrate` do, as library functions a notebook can call.

Each returns a plain dict (JSON-ready) and raises the drivers' typed exceptions on faults.
"""

from __future__ import annotations

import csv
import logging
import math
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from opt.errors import TrajectoryFileError
from opt.trajectory import read_csv
from rig.grbl import Grbl, GrblConfig, GrblStatus
from rig.grbl.errors import GrblConfigError, GrblFault

log = logging.getLogger(__name__)


def load_trajectory_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The t (from 0), x, y of a trajectory CSV (`opt.trajectory.read_csv`, which checks it and
    raises TrajectoryFileError naming the line)."""
    tr = read_csv(path)
    return tr.t - tr.t[0], tr.x, tr.y


def gantry_summary(g: Grbl) -> dict[str, Any]:
    ms = g.settings
    assert ms is not None
    lim = g.limits
    x, y = g.position_mm()
    return {
        "port": g.port_name,
        "firmware": g.firmware,
        "build": g.build_version.version if g.build_version else "",
        "build_options": g.build_options.codes if g.build_options else "",
        "state": g.state,
        "position_mm": [x, y],
        "max_rate_mm_min": list(ms.max_rate_mm_min),
        "accel_mm_s2": list(ms.amax_mm_s2),
        "travel_mm": list(ms.travel_mm),
        "soft_limits": ms.soft_limits,
        "homing": ms.homing,
        "envelope_mm": list(g.envelope_mm),
        "envelope_source": g.envelope_source,
        "workspace_mm": list(lim.workspace_mm),
        "vmax_mm_s": list(lim.vmax_mm_s),
        "amax_mm_s2": list(lim.amax_mm_s2),
        "settings": {str(n): v for n, v, *_ in ms.describe()},
    }


def probe_gantry(port: str, config: GrblConfig | None = None) -> dict[str, Any]:
    """Open the gantry, read its firmware and settings, judge it."""
    out: dict[str, Any] = {"device": "gantry", "ok": False, "reasons": []}
    try:
        g = Grbl.open(port, config)
    except Exception as exc:  # any failure to open is the reason the device is unhealthy
        out["reasons"].append(f"{type(exc).__name__}: {exc}")
        return out
    try:
        out.update(gantry_summary(g))
        if g.state == "Alarm":
            alarms = [m for _, m in g.messages() if m.startswith("ALARM:")]
            if g.settings is not None and g.settings.homing and not alarms:
                # GRBL with $22=1 powers up in Alarm (the homing lock): the port open's reset
                # did that, not a fault; every command that moves homes first (--home)
                out.setdefault("warnings", []).append(
                    "in Alarm after the port open's reset (homing lock, $22=1): home ($H) before use")
            else:
                out["reasons"].append("in the Alarm state: home ($H) or unlock ($X) before use")
        if g.settings is not None and not g.settings.soft_limits:
            out["warnings"] = ["soft limits are off ($20=0): only the driver's workspace check guards the travel"]
        if g.settings is not None and g.settings.report_inches:
            out.setdefault("warnings", []).append("$13=1: reports in inches (converted)")
        out["ok"] = not out["reasons"]
    finally:
        g.close()
    return out


def probe_biotac(port: str, seconds: float = 2.0, baudrate: int = 1_000_000,
                 expected_hz: float = 100.0) -> dict[str, Any]:
    """Read the bridge for `seconds`: frame rate, CRC failures, gaps, rest values, health."""
    from rig.biotac import BiotacReader, BridgeError, electrode_health

    out: dict[str, Any] = {"device": "biotac", "ok": False, "reasons": []}
    try:
        reader = BiotacReader.open(port, baudrate=baudrate)
    except Exception as exc:
        out["reasons"].append(f"{type(exc).__name__}: {exc}")
        return out
    frames = []
    try:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                frames += reader.drain()
            except BridgeError as exc:
                out["reasons"].append(f"{type(exc).__name__}: {exc}")
                break
            time.sleep(0.02)
        stats = reader.stats()
    finally:
        reader.close()
    out.update({k: stats[k] for k in ("rate_hz", "crc_errors", "gaps", "lost_frames", "garbage_bytes",
                                      "out_of_order", "frames")})
    if len(frames) < 2:
        out["reasons"].append("no frames received (wrong port, baud rate, or the bridge is not running)")
        return out
    counts = np.array([f.counts for f in frames])
    out["rest_median_counts"] = np.median(counts, axis=0).tolist()
    out["rest_noise_counts"] = counts.std(axis=0).tolist()
    out["extras"] = frames[-1].extras is not None
    rate = stats["rate_hz"]
    if not (abs(rate - expected_hz) <= 0.1 * expected_hz):
        out["reasons"].append(f"frame rate {rate:.1f} Hz, expected {expected_hz:.0f} Hz")
    n_total = stats["frames"] + stats["crc_errors"]
    if n_total and stats["crc_errors"] / n_total > 0.01:
        out["reasons"].append(f"{stats['crc_errors']:.0f} CRC failures in {n_total:.0f} frames (> 1 %)")
    health = electrode_health(counts)
    out["saturated"] = list(health.saturated)
    out["stuck"] = list(health.stuck)
    out["reasons"] += list(health.reasons)
    out["ok"] = not out["reasons"]
    return out


def probe_camera(source: str, seconds: float = 2.0) -> dict[str, Any]:
    """Grab frames for `seconds`: resolution, frame rate, drops, the tags seen."""
    from rig.apriltag import TagDetector
    from rig.camera import Camera, CameraError

    out: dict[str, Any] = {"device": "camera", "ok": False, "reasons": []}
    try:
        cam = Camera(source)
    except Exception as exc:
        out["reasons"].append(f"{type(exc).__name__}: {exc}")
        return out
    det = TagDetector()
    seen: dict[int, int] = {}
    n = 0
    try:
        t_end = time.monotonic() + seconds
        last = None
        while time.monotonic() < t_end:
            try:
                frame = cam.read()
            except CameraError as exc:
                out["reasons"].append(f"{type(exc).__name__}: {exc}")
                break
            n += 1
            if last is None or frame.t_host_s - last >= 0.2:  # detect at 5 Hz: the check stays light
                last = frame.t_host_s
                for d in det.detect(frame.image):
                    seen[d.tag_id] = seen.get(d.tag_id, 0) + 1
        stats = cam.stats()
    finally:
        cam.close()
    out.update({"width": stats["width"], "height": stats["height"], "fps": stats["fps"],
                "dropped_source": stats["dropped_source"], "dropped_host": stats["dropped_host"],
                "frames": n, "tags_seen": sorted(seen)})
    if n < 2:
        out["reasons"].append("fewer than two frames received")
    elif not seen:
        out["reasons"].append("no AprilTag (tag36h11) seen: check the view, light and focus")
    out["ok"] = not out["reasons"]
    return out


def run_follow(
    port: str,
    t_s: np.ndarray,
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    *,
    config: GrblConfig | None = None,
    safe_feed_mm_min: float | None = None,
    record: str | Path | None = None,
    unlock: bool = False,
    home: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Connect, move to the path's start at a safe feed, follow the path, report tracking.

    Every path point is checked against the workspace before anything moves. Faults raise the
    driver's exceptions after the machine has been stopped (the context manager)."""
    cfg = config or GrblConfig()
    say = progress or (lambda _msg: None)
    with Grbl.open(port, cfg) as g:
        # refuse a bad path before the first move, homing included (the same check follow()
        # makes, start aside; the limits come from $$ at connect)
        x0, y0, x1, y1 = g.limits.workspace_mm
        out = (x_mm < x0) | (x_mm > x1) | (y_mm < y0) | (y_mm > y1)
        if out.any():
            from rig.grbl.errors import WorkspaceError

            i = int(np.argmax(out))
            raise WorkspaceError(
                f"trajectory point {i} ({x_mm[i]:.2f}, {y_mm[i]:.2f}) mm is outside the workspace "
                f"x {x0:g}..{x1:g}, y {y0:g}..{y1:g} mm; nothing was moved")
        ready_position(g, home=home, unlock=unlock, say=say)
        say(f"moving to the start ({x_mm[0]:.2f}, {y_mm[0]:.2f}) mm")
        g.move_to(float(x_mm[0]), float(y_mm[0]), safe_feed_mm_min)
        g.wait(300)
        g.drain_status()
        g.drain_commands()
        say(f"following {t_s[-1]:.1f} s of trajectory")
        g.follow(t_s, x_mm, y_mm)
        status: list[GrblStatus] = []
        commands = []
        while True:
            status += g.drain_status()
            commands += g.drain_commands()
            if not g.busy():
                break
            time.sleep(0.02)
        status += g.drain_status()
        commands += g.drain_commands()
        stats = g.tracking()
        dt = np.diff(t_s)
        vx, vy = np.diff(x_mm) / dt, np.diff(y_mm) / dt
        speed = np.hypot(vx, vy)
        tm = 0.5 * (t_s[1:] + t_s[:-1])
        accel = np.hypot(np.diff(vx), np.diff(vy)) / np.diff(tm) if t_s.size > 2 else np.zeros(1)
        result: dict[str, Any] = {
            "port": port,
            "points": int(t_s.size),
            "duration_s": float(t_s[-1]),
            "segments": len(commands),
            "status_reports": len(status),
            "final_position_mm": list(g.position_mm()),
            "tracking": stats.as_dict() if stats else None,
            # executed against planned position at the same time, after one constant delay
            "tracking_rms_mm": stats.rms_at_lag_mm if stats else None,
            "delay_s": stats.lag_s if stats else None,
            # what the trajectory asks of the machine (peak speed, peak acceleration of its knots)
            "plan_vmax_mm_s": float(speed.max()),
            "plan_amax_mm_s2": float(accel.max()),
            "limits": {"vmax_mm_s": list(g.limits.vmax_mm_s), "amax_mm_s2": list(g.limits.amax_mm_s2),
                       "workspace_mm": list(g.limits.workspace_mm)},
        }
    if record is not None:
        write_records(record, commands, status)
        result["record"] = str(record)
    return result


def ready_position(g: Grbl, *, home: bool = False, unlock: bool = False,
                   say: Callable[[str], None] | None = None) -> str:
    """Make the machine's position known after the port open's reset, or refuse.

    `home`: run `$H` (needs `$22=1`). `unlock`, on a machine without homing (`$22=0`): `$X` if
    in Alarm and accept GRBL's position as the truth (it counts from wherever the board was
    reset: the carriage must be where it was, with the G54 zero set); the assumption is said.
    With homing enabled only `$H` makes the position known. Returns what was done."""
    from rig.grbl.errors import GrblAlarm, GrblPositionUnknown

    tell = say or log.warning
    homing = g.settings is not None and g.settings.homing
    if home:
        if not homing:
            raise GrblConfigError("--home: homing is disabled on the machine ($22=0)")
        tell("homing ($H)")
        g.home()
        return "homed"
    if g.position_known:
        return "known"
    if homing:
        raise GrblPositionUnknown(
            f"the machine{' is in Alarm and' if g.state == 'Alarm' else ''} lost its position "
            "in the reset of the port open: home it (--home; [rig] on_alarm = \"home\")"
            + ("; --unlock cannot stand in for homing when $22=1" if unlock else ""))
    if not unlock:
        if g.state == "Alarm":
            raise GrblAlarm(None, "the machine is in the Alarm state: check it and pass --unlock")
        raise GrblPositionUnknown(
            "without homing ($22=0) GRBL counts from wherever it was reset: check the carriage "
            "against the work zero and pass --unlock to accept its reported position")
    if g.state == "Alarm":
        g.unlock()
    x, y = g.confirm_position()
    tell(f"--unlock: assuming the carriage is at work ({x:.3f}, {y:.3f}) mm, as GRBL reports "
         "after its reset (machine position = where the board was reset, G54 from EEPROM)")
    return "assumed"


def write_records(path: str | Path, commands: list[Any], status: list[Any]) -> None:
    """Commands and status reports as one CSV (kind, times, position, feed, state, line)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    rows = [("command", c.t_host_s, c.t_due_s, c.x_mm, c.y_mm, c.feed_mm_min, "", c.line) for c in commands]
    rows += [("status", s.t_host_s, math.nan, s.x_mm, s.y_mm, s.feed_mm_min, s.state, "") for s in status]
    rows.sort(key=lambda r: r[1])
    with p.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["kind", "t_host_s", "t_due_s", "x_mm", "y_mm", "feed_mm_min", "state", "line"])
        w.writerows(rows)


def run_calibration(
    gantry_port: str,
    camera_source: str,
    *,
    config: GrblConfig | None = None,
    grid: tuple[int, int] = (5, 5),
    margin_mm: float = 5.0,
    tag_id: int | None = None,
    threshold_mm: float = 0.5,
    ransac_mm: float = 1.0,
    feed_mm_min: float = 3000.0,
    settle_s: float = 0.3,
    frames_per_point: int = 5,
    unlock: bool = False,
    home: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Any:
    """Grid calibration. Returns the Calibration; raises CalibrationError over the threshold."""
    from rig.calibration import calibrate_from_capture, capture_grid, grid_points
    from rig.camera import Camera

    cfg = config or GrblConfig()
    with Grbl.open(gantry_port, cfg) as g:
        ready_position(g, home=home, unlock=unlock)
        pts = grid_points(g.limits.workspace_mm, grid[0], grid[1], margin_mm)
        with Camera(camera_source) as cam:
            cap = capture_grid(g, cam, pts, feed_mm_min=feed_mm_min, settle_s=settle_s,
                               frames_per_point=frames_per_point, progress=progress)
    return calibrate_from_capture(cap, tag_id=tag_id, threshold_mm=threshold_mm, ransac_mm=ransac_mm)


def config_with(base: GrblConfig | None = None, **changes: Any) -> GrblConfig:
    """A GrblConfig with the given fields changed (None values ignored)."""
    cfg = base or GrblConfig()
    return replace(cfg, **{k: v for k, v in changes.items() if v is not None})


__all__ = [
    "GrblFault",
    "TrajectoryFileError",
    "config_with",
    "load_trajectory_csv",
    "probe_biotac",
    "probe_camera",
    "probe_gantry",
    "run_calibration",
    "run_follow",
    "write_records",
]
