"""`hapctl demo`: the main job on the embedded default, no hardware, no files to prepare."""

from __future__ import annotations

from pathlib import Path

import typer

DEMO_SCENE = "leaf"
DEMO_BUDGET_MM = 10_000.0


def demo(
    out: Path = typer.Option(Path("demo-out"), "--out", help="Run directory (replaced if it holds a run)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the world, the model and the planner's inputs."),
    budget_mm: float = typer.Option(DEMO_BUDGET_MM, "--budget-mm", help="Path length to explore (mm)."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """A simulated active-exploration run on the `leaf` scene, with its report.

    The BioTac-like sensor explores the PyBullet leaf token: episode 0 covers the scene
    ergodically, each later episode follows the entropy of the CVAE trained so far. Writes the
    run and report.html into --out and prints the learning curve beside the scene's reference
    levels (about 3-4 minutes on 2 cores, and 3 more the first time, for the reference levels,
    which are cached)."""
    from hapctl.cli.sim_cmd import _print_summary
    from hapctl.loop.run import load_run_config, run_sim
    from hapctl.report import make_report

    cfg = load_run_config(None, strategy="active", budget_mm=budget_mm, seed=seed)
    summary = run_sim(DEMO_SCENE, cfg, out, overwrite=True, quiet=json_out)
    summary["report"] = str(make_report(out))
    _print_summary(summary, json_out)
