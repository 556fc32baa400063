"""Plan a trajectory for a target distribution."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail


def plan(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """Plan a trajectory for a target distribution."""
    raise fail("not built yet (issue 3)")
