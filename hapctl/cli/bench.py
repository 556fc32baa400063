"""`hapctl bench ...`: benchmark commands. Each prints a table, or with --json one JSON line last."""

from __future__ import annotations

import typer

from hapctl.cli import bench_align, bench_model, bench_plan, bench_sim

app = typer.Typer(rich_markup_mode=None, help="Benchmarks (speed, quality); medians over repeats.", no_args_is_help=True)
app.command("model")(bench_model.bench_model)
app.command("plan")(bench_plan.bench_plan)
app.command("sim")(bench_sim.bench_sim)
app.command("align")(bench_align.bench_align)
