"""Benchmark time alignment on a simulated episode."""

from __future__ import annotations

from pathlib import Path

import typer

from hapctl.cli.common import fail, print_json


def bench_align(
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
    seed: int = typer.Option(0, "--seed", help="Seed of the (first) simulated episode."),
    seeds: int = typer.Option(1, "--seeds", help="Number of episodes (seed, seed+1, ...)."),
    duration_s: float = typer.Option(60.0, "--duration", help="Episode length (s)."),
    config: Path | None = typer.Option(None, "--config",
                                       help="TOML file with AlignConfig fields (table [align] "
                                            "or top level)."),
) -> None:
    """Benchmark time alignment on a simulated episode."""
    from hapctl.align.config import AlignConfig
    from hapctl.benchmarks.align import run_benchmark
    from hapctl.config import from_mapping, load_toml

    if seeds < 1:
        raise fail("--seeds: must be >= 1")
    if not 20.0 <= duration_s <= 3600.0:
        raise fail("--duration: must be between 20 and 3600 s (the online warm-up is 15 s)")
    cfg = AlignConfig()
    if config is not None:
        data = load_toml(config)
        cfg = from_mapping(AlignConfig, data.get("align", data), "align" if "align" in data
                           else "")
    out = run_benchmark(seeds=seeds, seed0=seed, duration_s=duration_s, config=cfg)
    if json_out:
        print_json(out)
        return
    rows = [
        ("offline rmse (mm)", out["rmse_mm"]),
        ("online rmse (mm)", out["online_rmse_mm"]),
        ("forward filter rmse (mm)", out["filtered_rmse_mm"]),
        ("naive rmse (mm)", out["naive_rmse_mm"]),
        ("no-camera rmse (mm)", out["no_camera_rmse_mm"]),
        ("camera sigma (mm)", out["camera_sigma_mm"]),
        ("naive / rmse", out["naive_over_rmse"]),
        ("camera latency true / est (ms)",
         f"{out['latency_true_ms']:.2f} / {out['latency_est_ms']:.2f}"),
        ("status lag true / est (ms)",
         f"{out['status_lag_true_ms']:.2f} / {out['status_lag_est_ms']:.2f}"),
        ("clock offset err, max (ms)", out["clock_offset_err_ms"]),
        ("clock drift true / est (ppm)",
         f"{out['clock_drift_true_ppm']:.1f} / {out['clock_drift_est_ppm']:.1f}"),
        ("samples / usable", f"{out['samples']} / {out['usable']}"),
        ("smooth wall time (s)", out["time_smooth_s"]),
    ]
    for name, value in rows:
        shown = f"{value:.4f}" if isinstance(value, float) else str(value)
        typer.echo(f"{name:34s} {shown}")
    for name, ok in out["targets"].items():
        typer.echo(f"{'met' if ok else 'MISSED':6s} {name}")
