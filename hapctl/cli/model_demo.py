"""`hapctl model-demo`: the CVAE alone on a synthetic tactile field, with its entropy map."""

from __future__ import annotations

from pathlib import Path

import typer

from hapctl.cli.common import fail, print_json


def demo(
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
    out: Path = typer.Option(Path("demo-out"), help="Directory for entropy_map.png and model.pt."),
    seed: int = typer.Option(0, help="Seed of the data and of training."),
    data_s: float = typer.Option(30.0, "--data-s", help="Seconds of data to collect (100 samples/s)."),
    encoding: str = typer.Option("", help="Condition encoding, plain or fourier (default: the config's)."),
    grid: int = typer.Option(100, help="Entropy map grid: GRID x GRID cells."),
    threads: int = typer.Option(0, help="torch threads (0: torch's default)."),
) -> None:
    """The CVAE alone on a synthetic tactile field: train, map entropy, write PNG.

    Trains the paper's CVAE online on a synthetic tactile scene (a triangle and a disc on a flat
    background), maps its entropy, and writes the map and the planner's target as a PNG next to
    a printed summary. `hapctl demo` runs the whole loop on the simulator."""
    from hapctl.model.config import ModelConfig
    from hapctl.model.demo import run_model_demo

    if not data_s > 0 or grid < 2 or threads < 0:
        raise fail("need --data-s > 0, --grid >= 2 and --threads >= 0")
    if threads:
        import torch

        torch.set_num_threads(threads)
    config = ModelConfig(condition_encoding=encoding) if encoding else ModelConfig()  # type: ignore[arg-type]
    r = run_model_demo(out, seed=seed, data_s=data_s, config=config, grid=grid)
    typer.echo(f"CVAE ({r.encoding} condition) trained online on {r.data_s:.0f} s of data "
               f"({r.samples} samples): {r.steps} steps in {r.train_s:.1f} s ({r.steps_per_s:.0f} steps/s)")
    typer.echo(f"entropy map {grid}x{grid}: H from {r.entropy_min:.1f} to {r.entropy_max:.1f} nats; "
               f"salience ROC AUC against the true features {r.auc:.3f}")
    typer.echo(f"target: {100 * r.target_feature_mass:.1f} % of the mass on feature cells "
               f"({100 * r.feature_share:.1f} % of the area)")
    typer.echo(f"held-out raster: reconstruction MSE {r.reconstruction_mse:.5f}, conditional MSE "
               f"{r.conditional_mse:.5f}; on feature cells {r.conditional_mse_features:.5f} "
               f"(raw variance there {r.raw_variance_features:.5f})")
    typer.echo(f"wrote {r.png} and {r.checkpoint}")
    if json_out:
        print_json(r.summary())
