"""`hapctl rig ...`: the physical rig: check, calibrate, follow, run.

The commands parse options and call `rig.session`; heavy imports happen inside them. Bad input
(options, files, a trajectory outside the workspace) exits 2 with one `error:` line; a device
fault or an unhealthy device exits 1 with the reason; the machine is stopped first.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import typer

from hapctl.cli.common import parse_floats, print_json
from hapctl.errors import ConfigError, DataError
from hapctl.loop.config import STRATEGIES

app = typer.Typer(rich_markup_mode=None, help="The physical rig: check, calibrate, follow, run.", no_args_is_help=True)

EXIT_FAULT = 1


def _grbl_config(workspace: str | None, envelope: str | None, **changes: Any) -> Any:
    from rig.grbl import GrblConfig, GrblConfigError

    ws = parse_floats(workspace, 4, "--workspace") if workspace else None
    env = parse_floats(envelope, 4, "--envelope") if envelope else None
    fields = {k: v for k, v in changes.items() if v is not None}
    try:
        return GrblConfig(workspace_mm=ws, envelope_mm=env, **fields)  # type: ignore[arg-type]
    except GrblConfigError as exc:
        raise ConfigError(str(exc)) from None


def _fault_exit(exc: BaseException) -> typer.Exit:
    """A device fault: one line on stderr, exit 1 (the drivers already stopped the machine)."""
    typer.echo(f"error: {type(exc).__name__}: {exc}", err=True)
    return typer.Exit(EXIT_FAULT)


def _map_errors(exc: BaseException) -> BaseException:
    """Bad input from rig (ValueErrors) as hapctl's ConfigError/DataError; faults unchanged."""
    from rig.grbl import GrblConfigError, PathError, WorkspaceError
    from rig.session import TrajectoryFileError

    if isinstance(exc, TrajectoryFileError | WorkspaceError | PathError):
        return DataError(str(exc))
    if isinstance(exc, GrblConfigError):
        return ConfigError(str(exc))
    return exc


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:g}"
    if isinstance(v, list | tuple):
        return "/".join(_fmt(x) for x in v)
    return str(v)


def _print_check(rows: list[dict[str, Any]]) -> None:
    for r in rows:
        status = "ok" if r["ok"] else "FAIL"
        typer.echo(f"{r['device']:<7} {status}")
        if r["device"] == "gantry" and "firmware" in r:
            typer.echo(f"    firmware Grbl {r['firmware']} ({r['build']}, options {r['build_options']})"
                       f", state {r['state']} at {_fmt(r['position_mm'])} mm")
            typer.echo(f"    $110/$111 {_fmt(r['max_rate_mm_min'])} mm/min, $120/$121 "
                       f"{_fmt(r['accel_mm_s2'])} mm/s^2, $130/$131 {_fmt(r['travel_mm'])} mm, "
                       f"soft limits {'on' if r['soft_limits'] else 'off'}, homing "
                       f"{'on' if r['homing'] else 'off'}")
            typer.echo(f"    travel {_fmt(r['envelope_mm'])} mm ({r['envelope_source']}), "
                       f"workspace {_fmt(r['workspace_mm'])} mm")
        if r["device"] == "biotac" and "rate_hz" in r:
            typer.echo(f"    {r['rate_hz']:.1f} frames/s, {r['frames']:.0f} frames, CRC failures "
                       f"{r['crc_errors']:.0f}, gaps {r['gaps']:.0f} ({r['lost_frames']:.0f} lost), "
                       f"garbage bytes {r['garbage_bytes']:.0f}")
            if "rest_median_counts" in r:
                med = r["rest_median_counts"]
                noise = r["rest_noise_counts"]
                typer.echo(f"    rest values {min(med):.0f}..{max(med):.0f} counts, noise "
                           f"{min(noise):.1f}..{max(noise):.1f} counts")
                typer.echo("    rest " + " ".join(f"{v:.0f}" for v in med))
        if r["device"] == "camera" and "fps" in r:
            typer.echo(f"    {_fmt(r['width'])}x{_fmt(r['height'])}, {_fmt(r['fps'])} frames/s, dropped "
                       f"{_fmt(r['dropped_source'])} at the source and {_fmt(r['dropped_host'])} "
                       f"unread, tags seen {r['tags_seen']}")
        for w in r.get("warnings", []):
            typer.echo(f"    warning: {w}")
        for reason in r["reasons"]:
            typer.echo(f"    reason: {reason}")


def check(
    gantry: str | None = typer.Option(None, "--gantry", help="GRBL serial port (path or pyserial URL)."),
    biotac: str | None = typer.Option(None, "--biotac", help="BioTac bridge serial port."),
    camera: str | None = typer.Option(None, "--camera", help="Camera: index, /dev/videoN, file or tcp://HOST:PORT."),
    seconds: float = typer.Option(2.0, "--seconds", help="How long to read the BioTac and the camera (s)."),
    biotac_baud: int = typer.Option(1_000_000, "--biotac-baud", help="Bridge baud rate."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Open each device given and report its health; exit 1 when one is missing or unhealthy."""
    from rig import session

    if not (gantry or biotac or camera):
        raise ConfigError("give at least one of --gantry, --biotac, --camera")
    if not (math.isfinite(seconds) and 0.2 <= seconds <= 600):
        raise ConfigError(f"--seconds: expected 0.2..600, got {seconds}")
    rows = []
    if gantry:
        rows.append(session.probe_gantry(gantry))
    if biotac:
        rows.append(session.probe_biotac(biotac, seconds, biotac_baud))
    if camera:
        rows.append(session.probe_camera(camera, seconds))
    ok = all(r["ok"] for r in rows)
    _print_check(rows)
    for r in rows:
        if not r["ok"]:
            typer.echo(f"error: {r['device']}: {'; '.join(r['reasons'])}", err=True)
    if json_out:
        print_json({"ok": ok, "devices": {r["device"]: r for r in rows}})
    if not ok:
        raise typer.Exit(EXIT_FAULT)


def follow(
    gantry: str = typer.Option(..., "--gantry", help="GRBL serial port (path or pyserial URL)."),
    traj: Path = typer.Option(..., "--traj", help="Trajectory CSV as `hapctl plan` writes it."),
    workspace: str | None = typer.Option(None, "--workspace", help="X0,Y0,X1,Y1 mm (default: the token inside the travel)."),
    envelope: str | None = typer.Option(None, "--envelope", help="Override the soft-limit box, machine X0,Y0,X1,Y1 mm."),
    safe_feed: float = typer.Option(1500.0, "--safe-feed", help="Feed to the start point (mm/min)."),
    segment_s: float | None = typer.Option(None, "--segment-s", help="Jog segment duration (s)."),
    lookahead_s: float | None = typer.Option(None, "--lookahead-s", help="Motion queued ahead (s)."),
    home: bool = typer.Option(False, "--home", help="Home the machine ($H) first: the port open's reset loses its position (needs $22=1)."),
    unlock: bool = typer.Option(False, "--unlock", help="Without homing ($22=0): $X if in Alarm and accept the reported position (says what it assumes)."),
    record: Path | None = typer.Option(None, "--record", help="Write the commands and status reports as CSV."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Run a trajectory on the gantry (after a move to its start) and report the tracking error."""
    from rig import session
    from rig.grbl.errors import GrblFault
    from rig.transport import TransportError

    if not (math.isfinite(safe_feed) and safe_feed > 0):
        raise ConfigError(f"--safe-feed: expected a positive feed in mm/min, got {safe_feed}")
    cfg = _grbl_config(workspace, envelope, segment_s=segment_s, lookahead_s=lookahead_s,
                       safe_feed_mm_min=safe_feed)
    try:
        t, x, y = session.load_trajectory_csv(traj)
    except ValueError as exc:
        raise _map_errors(exc) from None
    try:
        res = session.run_follow(gantry, t, x, y, config=cfg, safe_feed_mm_min=safe_feed,
                                 record=record, unlock=unlock, home=home,
                                 progress=None if json_out else typer.echo)
    except (GrblFault, TransportError) as exc:
        raise _fault_exit(exc) from None
    except ValueError as exc:
        raise _map_errors(exc) from None
    tr = res["tracking"] or {}
    typer.echo(f"followed {res['duration_s']:.2f} s ({res['points']} points) as {res['segments']} jog "
               f"segments; {res['status_reports']} status reports")
    if tr:
        typer.echo(f"tracking error: RMS {tr['rms_mm']:.3f} mm, p95 {tr['p95_mm']:.3f} mm, max "
                   f"{tr['max_mm']:.3f} mm; with the best lag {tr['lag_s'] * 1000:.0f} ms: RMS "
                   f"{tr['rms_at_lag_mm']:.3f} mm")
    if json_out:
        print_json(res)


def calibrate(
    gantry: str = typer.Option(..., "--gantry", help="GRBL serial port (path or pyserial URL)."),
    camera: str = typer.Option(..., "--camera", help="Camera: index, /dev/videoN, file or tcp://HOST:PORT."),
    out: Path = typer.Option(Path("calibration.toml"), "--out", help="Where to save the calibration (TOML)."),
    grid: str = typer.Option("5x5", "--grid", help="Grid points NXxNY over the workspace."),
    margin_mm: float = typer.Option(5.0, "--margin-mm", help="Grid inset from the workspace edges (mm)."),
    tag_id: int | None = typer.Option(None, "--tag-id", help="Carriage tag id (default: the tag that moves)."),
    threshold_mm: float = typer.Option(0.5, "--threshold-mm", help="Refuse above this RMS residual (mm)."),
    workspace: str | None = typer.Option(None, "--workspace", help="X0,Y0,X1,Y1 mm (default: the token inside the travel)."),
    envelope: str | None = typer.Option(None, "--envelope", help="Override the soft-limit box, machine X0,Y0,X1,Y1 mm."),
    feed: float = typer.Option(3000.0, "--feed", help="Feed between grid points (mm/min)."),
    settle_s: float = typer.Option(0.3, "--settle-s", help="Wait after Idle before grabbing frames (s)."),
    frames: int = typer.Option(5, "--frames", help="Frames averaged (median) per point."),
    home: bool = typer.Option(False, "--home", help="Home the machine ($H) first: the port open's reset loses its position (needs $22=1)."),
    unlock: bool = typer.Option(False, "--unlock", help="Without homing ($22=0): $X if in Alarm and accept the reported position (says what it assumes)."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Fit the image-to-gantry map over a grid; save it, or refuse (exit 1) over the threshold."""
    from rig import session
    from rig.calibration import CalibrationError
    from rig.camera import CameraError
    from rig.grbl.errors import GrblFault
    from rig.transport import TransportError

    try:
        nx, ny = (int(v) for v in grid.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--grid: expected NXxNY such as 5x5, got {grid!r}") from None
    if nx < 2 or ny < 2 or nx * ny < 4:
        raise ConfigError(f"--grid: need at least 2x2 points, got {grid!r}")
    for name, v in (("--threshold-mm", threshold_mm), ("--feed", feed), ("--margin-mm", margin_mm + 1)):
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{name}: expected a positive number, got {v}")
    if frames < 1:
        raise ConfigError(f"--frames: expected >= 1, got {frames}")
    cfg = _grbl_config(workspace, envelope)

    def progress(k: int, n: int) -> None:
        if not json_out:
            typer.echo(f"  point {k}/{n}")

    try:
        cal = session.run_calibration(gantry, camera, config=cfg, grid=(nx, ny), margin_mm=margin_mm,
                                      tag_id=tag_id, threshold_mm=threshold_mm, feed_mm_min=feed,
                                      settle_s=settle_s, frames_per_point=frames, unlock=unlock, home=home,
                                      progress=progress)
        refused = None
    except CalibrationError as exc:
        if exc.calibration is None:
            raise _fault_exit(exc) from None
        cal, refused = exc.calibration, exc
    except (GrblFault, CameraError, TransportError) as exc:
        raise _fault_exit(exc) from None
    except ValueError as exc:
        raise _map_errors(exc) from None
    typer.echo(f"calibration with tag {cal.tag_id} over {len(cal.residuals_mm)} points "
               f"({int(cal.inliers.sum())} inliers):")
    for (x, y), r, inl in zip(cal.points_mm, cal.residuals_mm, cal.inliers, strict=True):
        typer.echo(f"  ({x:7.2f}, {y:7.2f}) mm  residual {r:.3f} mm{'' if inl else '  (outlier)'}")
    typer.echo(f"overall: RMS {cal.rms_mm:.3f} mm, max {cal.max_mm:.3f} mm (threshold {threshold_mm:g} mm)")
    summary = {"ok": refused is None, "rms_mm": cal.rms_mm, "max_mm": cal.max_mm, "tag_id": cal.tag_id,
               "threshold_mm": threshold_mm, "points": len(cal.residuals_mm),
               "inliers": int(cal.inliers.sum()), "residuals_mm": cal.residuals_mm,
               "created": cal.created, "reference_tags": sorted(cal.reference_tags)}
    if refused is None:
        path = cal.save(out)
        typer.echo(f"saved {path}")
        summary["out"] = str(path)
    else:
        typer.echo(f"error: {refused}; not saved", err=True)
    if json_out:
        print_json(summary)
    if refused is not None:
        raise typer.Exit(EXIT_FAULT)


app.command("check")(check)
app.command("follow")(follow)
app.command("calibrate")(calibrate)


def run(
    config: Path = typer.Option(..., "--config", help="TOML file: the rig table (ports, camera, calibration) and the loop, model, align, planner tables."),
    out: Path = typer.Option(..., "--out", help="Run directory to create (or to continue with --resume)."),
    strategy: str | None = typer.Option(None, "--strategy", help=f"{' | '.join(STRATEGIES)} (default: the config's, active)."),
    budget_mm: float | None = typer.Option(None, "--budget-mm", help="Path length every strategy spends (mm; default: the config's)."),
    seed: int | None = typer.Option(None, "--seed", help="Seed of the model and the baselines (default: the config's)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last completed episode."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing run in --out."),
    report: bool = typer.Option(True, "--report/--no-report", help="Write the HTML report at the end."),
    allow_no_soft_limits: bool = typer.Option(False, "--allow-no-soft-limits", help="Run on a machine with soft limits off ($20=0); the driver's workspace check is then the only guard."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Run an exploration on the rig (physical gantry or `hapctl sim serve`) and store it in --out.

    Bad input (config, calibration, a device that cannot be opened) exits 2 before anything moves; a device fault during the run stops the machine, keeps the complete episodes (continue with --resume) and exits 1.
    """
    from hapctl.cli.sim_cmd import _print_summary
    from hapctl.loop.rig_run import RigFault, load_rig_run_config, run_on_rig

    rig_cfg, cfg = load_rig_run_config(config, strategy=strategy, budget_mm=budget_mm, seed=seed)
    if allow_no_soft_limits:
        from dataclasses import replace

        rig_cfg = replace(rig_cfg, require_soft_limits=False)
    try:
        summary = run_on_rig(rig_cfg, cfg, out, resume=resume, overwrite=overwrite, quiet=json_out)
    except RigFault as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(EXIT_FAULT) from None
    if report:
        from hapctl.report import make_report

        summary["report"] = str(make_report(out))
    _print_summary(summary, json_out)


app.command("run")(run)
