"""`hapctl report RUN_DIR`: figures and one self-contained HTML page for a run directory."""

from __future__ import annotations

from pathlib import Path

import typer

from hapctl.cli.common import print_json


def report(
    run_dir: Path = typer.Argument(..., help="The run directory (made by `hapctl sim run`, `rig run` or `demo`)."),
    out: Path | None = typer.Option(None, "--out", help="Where to write the figures and report.html (default: RUN_DIR/report)."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Write figures and an HTML report for a run directory (finished, running or killed)."""
    from hapctl.report import FIGURES, make_report
    from hapctl.runs import load

    page = make_report(run_dir, out)
    run = load(run_dir)
    if json_out:
        print_json(
            {
                "html": str(page),
                "figures": [str(page.parent / f"{name}.png") for name in FIGURES],
                "episodes": len(run.episodes),
                "complete": run.complete,
            }
        )
    else:
        typer.echo(f"report: {page}")
