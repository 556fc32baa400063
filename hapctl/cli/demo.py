"""Run the demo on the embedded default."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail


def demo(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """Run the demo on the embedded default."""
    raise fail("not built yet (issue 2)")
