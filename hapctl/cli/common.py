"""Helpers shared by the CLI modules: error reporting, JSON summaries, option parsing."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

import typer

from hapctl.errors import HapctlError

EXIT_USAGE = 2


def fail(message: str) -> typer.Exit:
    """Print `error: message` on stderr and return an Exit(2) to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(EXIT_USAGE)


def run_app(app: typer.Typer, argv: list[str]) -> int:
    """Run a Typer app, turning HapctlError into one line on stderr and exit code 2."""
    try:
        app(args=argv, prog_name="hapctl")
    except HapctlError as exc:
        typer.echo(f"error: {exc}", err=True)
        return EXIT_USAGE
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    return 0


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def print_json(summary: dict[str, Any]) -> None:
    """Print `summary` as one JSON line on stdout (the last line of a `--json` command)."""
    sys.stdout.write(json.dumps(_jsonable(summary)) + "\n")
    sys.stdout.flush()


def parse_floats(text: str, count: int, option: str) -> tuple[float, ...]:
    """Parse 'a,b[,c...]' into `count` floats, or raise a ConfigError naming `option`."""
    from hapctl.errors import ConfigError

    parts = [p.strip() for p in text.split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError as exc:
        raise ConfigError(f"{option}: expected {count} comma-separated numbers, got {text!r}") from exc
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{option}: expected {count} comma-separated numbers, got {text!r}")
    return values
