"""`hapctl sim ...`: run a simulated exploration, serve a virtual rig."""

from __future__ import annotations

from pathlib import Path

import typer

from hapctl.loop.config import STRATEGIES

app = typer.Typer(rich_markup_mode=None, help="Simulator: run a simulated exploration, serve a virtual rig.", no_args_is_help=True)


@app.command("serve")
def serve(
    scene: str = typer.Option(..., "--scene", help="Built-in scene name or a scene file (.yaml/.png)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the World's noise and of the faults."),
    fault: list[str] = typer.Option([], "--fault", help="DEVICE.KIND=VALUE, repeatable; e.g. biotac.crc=0.01, gantry.drop_reply=0.05, gantry.alarm=1@10, gantry.disconnect=5:2 (docs/virtual-rig.md)."),
    camera: bool = typer.Option(True, "--camera/--no-camera", help="Render and serve 30 Hz camera frames."),
    homing_lock: bool = typer.Option(True, "--homing-lock/--no-homing-lock", help="Power up in Alarm until $H or $X, as GRBL with homing enabled."),
    machine_origin: str = typer.Option("workspace", "--machine-origin", help="'workspace': MPos zero at the workspace corner, G54 makes WPos the scene frame (as a homed X-Carve); 'scene': MPos is the scene frame."),
    biotac_extras: bool = typer.Option(False, "--biotac-extras", help="The bridge also sends pdc, tac, tdc."),
    boot_s: float = typer.Option(0.5, "--boot-s", help="Port open (DTR reset) to GRBL banner, seconds."),
    camera_port: int = typer.Option(0, "--camera-port", help="TCP port of the camera stream (0: any free port)."),
    control_port: int = typer.Option(0, "--control-port", help="TCP port of the control interface (0: any; -1: none)."),
    truth: Path = typer.Option(None, "--truth", help="Write every BioTac sample's ground truth (frame seq, simulated time, carriage x, y in mm, force) to this CSV, to score a rig run's labels with `hapctl diagnose RUN --truth FILE`."),
) -> None:
    """Serve a virtual rig: GRBL gantry and BioTac bridge on pseudo-terminals, camera on TCP.

    Prints one JSON line with the endpoints ({"gantry", "biotac", "camera", "control"}) once
    all are ready, then runs in real time until SIGINT or SIGTERM.
    """
    import logging

    from hapctl.cli.common import print_json
    from hapctl.errors import ConfigError

    try:
        from sim.materials import SimConfigError
        from sim.serve import ServeConfig, ServeError, parse_fault, run

        config = ServeConfig(
            scene=scene, seed=seed, faults=tuple(parse_fault(f) for f in fault), camera=camera,
            homing_lock=homing_lock, machine_origin=machine_origin, biotac_extras=biotac_extras, boot_s=boot_s,
            camera_port=camera_port, control_port=control_port, truth_path=str(truth) if truth else "",
        )
    except (ValueError, TypeError) as exc:
        raise ConfigError(str(exc)) from exc
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        run(config, on_ready=print_json, on_event=print_json)
    except (ServeError, SimConfigError) as exc:
        raise ConfigError(str(exc)) from exc
    except OSError as exc:
        raise ConfigError(f"cannot serve the virtual rig: {exc}") from exc


@app.command("run")
def run_cmd(
    scene: str = typer.Option(None, "--scene", help="Built-in scene name or a scene file (.yaml/.png; default: leaf, or with --resume the run's own)."),
    strategy: str = typer.Option(None, "--strategy", help=f"{' | '.join(STRATEGIES)} (default: the config's, active)."),
    budget_mm: float = typer.Option(None, "--budget-mm", help="Path length every strategy spends (mm; default: the config's)."),
    seed: int = typer.Option(None, "--seed", help="Seed of the world, the model and the baselines (default: the config's)."),
    out: Path = typer.Option(..., "--out", help="Run directory to create (or to continue with --resume)."),
    config: Path = typer.Option(None, "--config", help="TOML file with [loop] [model] [align] [planner] [sim] tables (default: the defaults, or with --resume the run's own)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last completed episode."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing run in --out."),
    report: bool = typer.Option(True, "--report/--no-report", help="Write the HTML report at the end."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Run an exploration on the lockstep PyBullet simulator and store it in --out."""
    from hapctl.loop.run import load_run_config, run_sim, stored_run_config, with_loop_overrides

    overrides = {"strategy": strategy, "budget_mm": budget_mm, "seed": seed}
    if resume and config is None:  # continue the run as it began (a budget may be extended)
        own, own_scene = stored_run_config(out)
        cfg = with_loop_overrides(own, **overrides)
        scene = scene or own_scene
    else:
        cfg = load_run_config(config, **overrides)
    summary = run_sim(scene or "leaf", cfg, out, resume=resume, overwrite=overwrite, quiet=json_out)
    if report:
        from hapctl.report import make_report

        summary["report"] = str(make_report(out))
    _print_summary(summary, json_out)


def _print_summary(summary: dict, json_out: bool) -> None:
    from hapctl.cli.common import print_json

    if json_out:
        print_json(summary)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{summary.get('strategy', '')} on {summary.get('scene', '')}")
    for name in ("ep", "path m", "time s", "MSE e-4", "feat e-4", "expl f", "AUC", "label mm"):
        table.add_column(name, justify="right")
    n = summary.get("episodes", 0)

    def column(key: str) -> list:
        values = summary.get(key) or []
        return list(values) + [None] * (n - len(values))

    def fmt(v: object, spec: str) -> str:
        return "-" if not isinstance(v, int | float) or v != v else format(v, spec)

    for k, (p, t, m, f, e, a, lbl) in enumerate(zip(
            column("path_mm_by_episode"), column("time_s_by_episode"), column("test_mse_by_episode"),
            column("feature_mse_by_episode"), column("explained_features_by_episode"),
            column("salience_auc_by_episode"), column("label_error_rms_mm"), strict=True)):
        table.add_row(str(k), fmt(p / 1000 if p is not None else None, ".2f"), fmt(t, ".0f"),
                      fmt(m * 1e4 if m is not None else None, ".3f"),
                      fmt(f * 1e4 if f is not None else None, ".3f"), fmt(e, ".2f"), fmt(a, ".3f"),
                      fmt(lbl, ".2f"))
    con = summary.get("consolidated")
    if con is not None:  # the run's final model, trained on all its samples after the last episode
        m, f = summary.get("test_mse"), summary.get("test_cond_mse_features")
        table.add_row("cons.", "-", "-", fmt(m * 1e4 if m is not None else None, ".3f"),
                      fmt(f * 1e4 if f is not None else None, ".3f"),
                      fmt(summary.get("explained_features"), ".2f"),
                      fmt(summary.get("salience_auc"), ".3f"), "-")
    Console().print(table)
    typer.echo("MSE: held-out test conditional MSE (x 1e-4), overall and on feature cells; expl f: "
               "explained fraction on feature cells; label: training-label error (simulation)"
               + ("; cons.: the model consolidated after the last episode "
                  f"({con.get('steps')} steps at {con.get('learning_rate')}), the run's final one"
                  if con is not None else ""))
    ref = summary.get("references")
    if ref:
        typer.echo("reference levels (x 1e-4, overall / feature cells): test variance "
                   f"{1e4 * ref['test_var']:.3f} / {1e4 * ref['test_var_features']:.3f}, ceiling "
                   f"{1e4 * ref['ceiling_mse']:.3f} / {1e4 * ref['ceiling_mse_features']:.3f}, "
                   f"noise floor {1e4 * ref['noise_floor']:.3f} / "
                   f"{1e4 * ref['noise_floor_features']:.3f}")
    typer.echo(f"duty cycle {summary.get('duty_cycle', float('nan')):.3f}, mean speed "
               f"{summary.get('mean_speed_mm_s', float('nan')):.0f} mm/s, wall {summary.get('wall_s', 0):.0f} s")
    if "report" in summary:
        typer.echo(f"report: {summary['report']}")
