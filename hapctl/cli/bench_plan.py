"""Benchmark the ergodic planner on the standard problem."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail


def bench_plan(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """Benchmark the ergodic planner on the standard problem."""
    raise fail("not built yet (issue 3)")
