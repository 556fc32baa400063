"""Benchmark the PyBullet simulation: real-time factors."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail


def bench_sim(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """Benchmark the PyBullet simulation: real-time factors."""
    raise fail("not built yet (issue 4)")
