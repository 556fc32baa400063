"""Write figures and an HTML report for a run directory."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail


def report(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """Write figures and an HTML report for a run directory."""
    raise fail("not built yet (issue 7)")
