"""`hapctl sim ...`: run a simulated exploration, serve a virtual rig."""

from __future__ import annotations

import typer

app = typer.Typer(help="Simulator: run a simulated exploration, serve a virtual rig.", no_args_is_help=True)
