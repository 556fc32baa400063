"""Benchmark the PyBullet simulation: real-time factors."""

from __future__ import annotations

import typer

from hapctl.cli.common import print_json


def bench_sim(
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
    seconds: float = typer.Option(5.0, help="Simulated seconds per contact-only repeat."),
    camera_seconds: float = typer.Option(3.0, help="Simulated seconds per repeat with camera frames."),
    repeats: int = typer.Option(3, help="Timed repeats of each run (medians are reported)."),
    seed: int = typer.Option(0, help="World seed of the first repeat."),
) -> None:
    """Benchmark the PyBullet simulation: real-time factors."""
    from hapctl.benchmarks.sim import run_sim_benchmark

    r = run_sim_benchmark(seconds=seconds, camera_seconds=camera_seconds, repeats=repeats, seed=seed)
    typer.echo(f"leaf scene at {r['speed_mm_s']:.0f} mm/s, 1 kHz physics, medians of {r['repeats']} repeats (wall clock; CPU time in brackets)")
    typer.echo(f"rtf_contact     {r['rtf_contact']:6.2f}  ({r['rtf_contact_cpu']:6.2f})  target >= 8   physics + tactile sensor")
    typer.echo(f"rtf_with_camera {r['rtf_with_camera']:6.2f}  ({r['rtf_with_camera_cpu']:6.2f})  target >= 2   + 30 Hz 1280x720 frames")
    typer.echo(f"steps_per_s     {r['steps_per_s']:6.0f}  ({r['steps_per_s_cpu']:6.0f})")
    typer.echo(f"world build {r['build_s']:.2f} s; tactile {r['tactile_hz']:.0f} Hz, camera {r['camera_fps']:.1f} fps (2 % dropped); in contact {r['contact_fraction']:.0%}, on the leaf {r['leaf_fraction']:.0%}")
    if json_out:
        print_json(r)
