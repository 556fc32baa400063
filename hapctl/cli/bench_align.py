"""Benchmark time alignment on a simulated episode."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail


def bench_align(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """Benchmark time alignment on a simulated episode."""
    raise fail("not built yet (issue 6)")
