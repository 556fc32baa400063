"""Benchmark the CVAE: entropy-map latency and training throughput."""

from __future__ import annotations

import typer

from hapctl.cli.common import fail, print_json


def bench_model(
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
    grid: int = typer.Option(100, help="Entropy map grid: GRID x GRID cells."),
    latents: int = typer.Option(8, help="Latent vectors averaged in the entropy map."),
    repeats: int = typer.Option(7, help="Timed repeats (the median is reported)."),
    train_steps: int = typer.Option(60, help="Optimiser steps per timed training repeat."),
    threads: int = typer.Option(0, help="torch threads = entropy-map workers (0: torch's default, the cores)."),
    train_threads: int = typer.Option(1, help="Trainer's torch threads (OnlineTrainer's default 1; 0: --threads)."),
    encoding: str = typer.Option("", help="Condition encoding, plain or fourier (default: the config's)."),
    ema_decay: float | None = typer.Option(None, "--ema-decay", help="[model] ema_decay of the trainer (default: the config's); its moving average is updated after every timed step."),
) -> None:
    """Benchmark the CVAE: entropy-map latency and training throughput."""
    from hapctl.benchmarks.model import run_model_benchmark
    from hapctl.errors import ConfigError
    from hapctl.model.config import ModelConfig

    if grid < 2 or latents < 1 or repeats < 1 or train_steps < 1 or threads < 0 or train_threads < 0:
        raise fail("need --grid >= 2, --latents >= 1, --repeats >= 1, --train-steps >= 1, "
                   "--threads >= 0 and --train-threads >= 0")
    changes: dict[str, object] = {}
    if encoding:
        changes["condition_encoding"] = encoding
    if ema_decay is not None:
        changes["ema_decay"] = ema_decay
    try:
        config = ModelConfig().replace(**changes)
    except ConfigError as exc:
        raise fail(str(exc)) from exc
    result = run_model_benchmark(config, grid=grid, latents=latents, repeats=repeats,
                                 train_steps=train_steps, threads=threads or None,
                                 train_threads=train_threads or None)
    typer.echo(f"entropy map {grid}x{grid}, {latents} latents: {result['entropy_map_ms']:.1f} ms median "
               f"(target <= 300; plain full-decoder pass {result.get('entropy_map_naive_ms', float('nan')):.1f} ms)")
    typer.echo(f"training, batch {result['batch_size']}: {result['train_steps_per_s']:.1f} steps/s median "
               f"(target >= 80) on {result['train_threads']} thread(s); entropy map on {result['torch_threads']} "
               f"worker(s); encoding {result['condition_encoding']}, ema_decay {config.ema_decay}")
    if json_out:
        print_json(result)
