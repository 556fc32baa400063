"""`hapctl scenes ...`: Built-in and file tactile scenes."""

from __future__ import annotations

import typer

app = typer.Typer(help="Built-in and file tactile scenes.", no_args_is_help=True)
