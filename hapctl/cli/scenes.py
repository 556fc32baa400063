"""`hapctl scenes ...`: Built-in and file tactile scenes."""

from __future__ import annotations

from pathlib import Path

import typer

from hapctl.cli.common import print_json
from hapctl.errors import ConfigError

app = typer.Typer(rich_markup_mode=None, help="Built-in and file tactile scenes.", no_args_is_help=True)


def _load(spec: str):
    from sim.scenes import SceneError, load_scene

    try:
        return load_scene(spec)
    except SceneError as exc:
        raise ConfigError(str(exc)) from exc


@app.command("list")
def list_scenes(json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line.")) -> None:
    """List the built-in scenes with their workspace and materials."""
    from sim.scenes import builtin_names

    rows = [_load(name).summary() for name in builtin_names()]
    for r in rows:
        x0, y0, x1, y1 = r["workspace_mm"]
        typer.echo(f"{r['name']:18s} workspace {x0:g}..{x1:g} x {y0:g}..{y1:g} mm  features {r['object_fraction']:5.1%}  {', '.join(r['materials'])}  - {r['description']}")
    if json_out:
        print_json({"scenes": rows})


@app.command("show")
def show(
    scene: str = typer.Argument(..., help="A built-in scene name, or a scene file (.yaml, or .png with an optional .yaml beside it)."),
    out: Path = typer.Option(..., "--out", help="PNG to write: height and material maps side by side."),
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
) -> None:
    """Draw a scene's height and material maps (with its edges and workspace) to a PNG."""
    from sim.scenes import SceneError, render_scene

    s = _load(scene)
    try:
        path = render_scene(s, out)
    except SceneError as exc:
        raise ConfigError(str(exc)) from exc
    summary = s.summary()
    summary["out"] = str(path)
    typer.echo(f"{s.name}: {summary['grid'][1]} x {summary['grid'][0]} cells of {s.cell_mm:g} mm, heights {summary['height_range_mm'][0]:g}..{summary['height_range_mm'][1]:g} mm -> {path}")
    if json_out:
        print_json(summary)
