"""Benchmark the CVAE: entropy-map latency and training throughput."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail


def bench_model(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """Benchmark the CVAE: entropy-map latency and training throughput."""
    raise fail("not built yet (issue 2)")
