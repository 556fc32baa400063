"""Plan a trajectory for a target distribution."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer

from hapctl.cli.common import fail, parse_floats, print_json
from hapctl.errors import ConfigError, DataError


def load_target_file(path: Path) -> Any:
    """A target grid from a `.npy` array (rows = y upwards, columns = x) or a greyscale PNG
    (top image row = largest y; colour images are averaged to grey)."""
    import numpy as np

    if not path.is_file():
        raise DataError(f"--target: no such file {path}")
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            values = np.load(path, allow_pickle=False)
        elif suffix == ".png":
            import matplotlib.image as mpimg

            img = np.asarray(mpimg.imread(path), dtype=float)
            if img.ndim == 3:
                img = img[..., :3].mean(axis=2)
            values = img[::-1]
        else:
            raise DataError(f"--target: expected a .npy grid or a .png image, got {path.name}")
    except (OSError, ValueError, SyntaxError) as exc:
        if isinstance(exc, DataError):
            raise
        raise DataError(f"--target: cannot read {path}: {exc}") from exc
    values = np.asarray(values)
    if values.dtype.kind not in "biuf":
        raise DataError(f"--target: expected numbers, got dtype {values.dtype}")
    return values.astype(float)


def plot_plan(path: Path, target: Any, traj: Any, title: str) -> None:
    """Save the target with the path over it as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x0, y0, x1, y1 = target.extent
    fig, ax = plt.subplots(figsize=(5.5, 5))
    im = ax.imshow(target.values, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis")
    ax.plot(traj.x, traj.y, "-", color="white", lw=0.8)
    ax.plot(traj.x[:1], traj.y[:1], "o", color="red", ms=4)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, shrink=0.8, label="target")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plan(
    target: Path = typer.Option(..., "--target", help="Target grid: .npy (rows = y, columns = x, over the workspace) or greyscale PNG."),
    out: Path = typer.Option(..., "--out", help="Trajectory CSV to write (t_s,x_mm,y_mm,vx_mm_s,vy_mm_s)."),
    horizon_s: float = typer.Option(30.0, "--horizon-s", help="Duration of the plan (s)."),
    knots: int = typer.Option(300, "--knots", help="Samples of the plan (the planner uses knots/2 acceleration intervals when knots is even)."),
    vmax: float = typer.Option(120.0, "--vmax", help="Per-axis speed limit (mm/s)."),
    amax: float = typer.Option(500.0, "--amax", help="Per-axis acceleration limit (mm/s^2)."),
    start: str = typer.Option("", "--start", help="Start position X,Y (mm); default the workspace centre."),
    workspace: str = typer.Option("0,0,145,145", "--workspace", help="Reachable rectangle X0,Y0,X1,Y1 (mm)."),
    metric: str = typer.Option("kl", "--metric", help="kl (KL measure with a Fourier balance term) or fourier."),
    strategy: str = typer.Option("ergodic", "--strategy", help="ergodic, random or raster."),
    path_mm: float = typer.Option(0.0, "--path-mm", help="Path length of a random or raster baseline (mm)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the random walk."),
    plot: Path = typer.Option(None, "--plot", help="Save the target with the path over it (PNG)."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Plan a trajectory for a target distribution."""
    import numpy as np

    from opt.baselines import random_walk, raster
    from opt.errors import OptError, TargetError
    from opt.grid import TargetGrid
    from opt.limits import Limits
    from opt.metrics import evaluate

    if strategy not in ("ergodic", "random", "raster"):
        raise fail(f"--strategy: expected ergodic, random or raster, got {strategy!r}")
    if metric not in ("kl", "fourier"):
        raise fail(f"--metric: expected kl or fourier, got {metric!r}")
    if knots < 2:
        raise fail(f"--knots: must be at least 2, got {knots}")
    if not horizon_s > 0:
        raise fail(f"--horizon-s: must be positive, got {horizon_s:g}")
    for opt_name, value in (("--vmax", vmax), ("--amax", amax)):
        if not value > 0:
            raise fail(f"{opt_name}: the limit must be positive, got {value:g}")
    if strategy != "ergodic" and not path_mm > 0:
        raise fail(f"--path-mm: a positive length (mm) is required with --strategy {strategy}")
    ws = parse_floats(workspace, 4, "--workspace")
    try:
        limits = Limits(vmax, amax, ws)  # type: ignore[arg-type]
        values = load_target_file(target)
        grid = TargetGrid(values, limits.workspace_mm)
        if start:
            sx, sy = parse_floats(start, 2, "--start")
        else:
            sx, sy = 0.5 * (ws[0] + ws[2]), 0.5 * (ws[1] + ws[3])
        limits.check_start(sx, sy)
        dt = horizon_s / knots
        t0 = time.perf_counter()
        info: dict[str, Any]
        if strategy == "ergodic":
            from opt.planner import Planner, PlannerConfig

            config = PlannerConfig(horizon_s=horizon_s, knots=knots,
                                   control_intervals=knots // 2 if knots % 2 == 0 else knots,
                                   metric=metric)  # type: ignore[arg-type]
            planner = Planner(limits, config)
            res = planner.solve(grid, (sx, sy))
            traj = res.trajectory
            info = {"solve_s": res.solve_s, "build_s": planner.build_s, "iterations": res.iterations,
                    "status": res.status, "converged": res.converged}
        elif strategy == "random":
            traj = random_walk(path_mm, limits, (sx, sy), np.random.default_rng(seed), dt=dt)
            info = {"solve_s": time.perf_counter() - t0, "iterations": 0, "status": "ok", "converged": True}
        else:
            traj = raster(path_mm, limits, (sx, sy), dt=dt)
            info = {"solve_s": time.perf_counter() - t0, "iterations": 0, "status": "ok", "converged": True}
    except TargetError as exc:
        raise DataError(str(exc)) from exc
    except OptError as exc:
        raise ConfigError(str(exc)) from exc
    try:
        traj.write_csv(out)
    except OSError as exc:
        raise ConfigError(f"--out: cannot write {out}: {exc}") from exc
    fig = evaluate(grid, traj.t, traj.x, traj.y, limits.workspace_mm)
    if plot is not None:
        plot_plan(plot, grid, traj, f"{strategy} ({metric if strategy == 'ergodic' else 'baseline'}), "
                                     f"{fig['path_mm']:.0f} mm, kl_sigma5 {fig['kl_sigma5']:.3f}")
    summary = {
        "strategy": strategy,
        "metric": metric if strategy == "ergodic" else None,
        **info,
        "path_mm": fig["path_mm"],
        "duration_s": fig["duration_s"],
        "max_axis_speed": fig["max_axis_speed"],
        "max_axis_acc": fig["max_axis_acc"],
        "out_of_bounds": fig["out_of_bounds"],
        "kl_sigma5": fig["kl_sigma5"],
        "erg_K10": fig["erg_K10"],
        "erg_K20": fig["erg_K20"],
        "out": str(out),
    }
    typer.echo(
        f"{strategy}: {summary['status']} in {summary['solve_s']:.2f} s ({summary['iterations']} it), "
        f"path {fig['path_mm']:.0f} mm over {fig['duration_s']:.1f} s, max axis speed "
        f"{fig['max_axis_speed']:.1f} mm/s, acc {fig['max_axis_acc']:.0f} mm/s^2; kl_sigma5 "
        f"{fig['kl_sigma5']:.4f}, erg_K10 {fig['erg_K10']:.3g}, erg_K20 {fig['erg_K20']:.3g}; wrote {out}"
    )
    if json_out:
        print_json(summary)
