"""`hapctl config ...`: show the effective configuration."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(rich_markup_mode=None, help="Configuration: show the effective configuration.", no_args_is_help=True)


@app.command("show")
def show(
    config: Path = typer.Option(None, "--config", help="A TOML file to read over the defaults."),
) -> None:
    """Print the effective configuration (defaults, overridden by --config) as TOML."""
    import tomli_w

    from hapctl.loop.run import load_run_config

    cfg = load_run_config(config)
    plain = _no_none(cfg.to_mapping())
    assert isinstance(plain, dict)
    typer.echo(tomli_w.dumps(plain), nl=False)


def _no_none(value: object) -> object:
    if isinstance(value, dict):
        return {k: _no_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_no_none(v) for v in value]
    return value
