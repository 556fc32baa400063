"""`hapctl rig ...`: the physical rig: check, calibrate, follow, run."""

from __future__ import annotations

import typer

app = typer.Typer(help="The physical rig: check, calibrate, follow, run.", no_args_is_help=True)
