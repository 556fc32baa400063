"""Benchmark the ergodic planner on the standard problem."""

from __future__ import annotations

from pathlib import Path

import typer

from hapctl.cli.common import fail, print_json


def bench_plan(
    json_out: bool = typer.Option(False, "--json", help="Print a JSON summary as the last line."),
    targets: Path = typer.Option(None, "--targets", help="Folder of target_*.npy grids (default: the stored family, and ../shared/bench when present)."),
    target: list[str] = typer.Option(None, "--target", help="Only this target (repeatable), e.g. ring_small."),
    repeats: int = typer.Option(3, help="Solves per target (the median time is reported)."),
    seed: int = typer.Option(0, help="Seed of the random-walk baseline."),
    out: Path = typer.Option(None, "--out", help="Write the plans and baselines as CSV files here."),
) -> None:
    """Benchmark the ergodic planner on the standard problem (145 mm, 30 s, 300 knots)."""
    from hapctl.benchmarks.plan import (
        BUILD_BUDGET_S,
        ERG_FACTOR,
        KL_FACTOR,
        SOLVE_BUDGET_S,
        WORST_SOLVE_BUDGET_S,
        run_plan_benchmark,
    )

    if repeats < 1:
        raise fail("--repeats must be at least 1")
    r = run_plan_benchmark(targets, repeats=repeats, seed=seed, out_dir=out, names=target or None)
    typer.echo(f"build {r['build_s']:.2f} s (target <= {BUILD_BUDGET_S:g}); planner {r['planner']}")
    for name, t in r["targets"].items():
        ref = t["reference"] or {}
        ratio = t["ratio"] or {}
        typer.echo(
            f"{name:22s} ratio to reference: kl_sigma5 {ratio.get('kl_sigma5', float('nan')):.3f} "
            f"(<= {KL_FACTOR:g}), erg_K20 {ratio.get('erg_K20', float('nan')):.3f} (<= {ERG_FACTOR:g})"
        )
        typer.echo(
            f"       solve {t['solve_s']:.2f} s wall median of {r['repeats']} "
            f"(cpu {t['solve_cpu_s']:.2f} s; target <= {SOLVE_BUDGET_S:g}), {t['iterations']} it, {t['status']}; "
            f"kl_sigma5 {t['kl_sigma5']:.4f} (<= {KL_FACTOR * ref.get('kl_sigma5', float('nan')):.4f}), "
            f"erg_K20 {t['erg_K20'] * 1e6:.4f}e-6 (<= {ERG_FACTOR * ref.get('erg_K20', float('nan')) * 1e6:.4f}e-6), "
            f"erg_K10 {t['erg_K10'] * 1e6:.4f}e-6; path {t['path_mm']:.0f} mm; "
            f"max axis speed {t['max_axis_speed']:.2f} mm/s, acc {t['max_axis_acc']:.1f} mm/s^2, "
            f"out of bounds {t['out_of_bounds']}"
        )
        for base in ("random_walk", "raster"):
            b = t[base]
            typer.echo(f"       {base:11s} kl_sigma5 {b['kl_sigma5']:.4f}, erg_K20 {b['erg_K20'] * 1e6:.4f}e-6, "
                       f"path {b['path_mm']:.0f} mm")
        failed = [k for k, ok in t["checks"].items() if not ok]
        typer.echo(f"       checks: {'all met' if not failed else 'NOT met: ' + ', '.join(failed)}")
    f = r["family"]
    typer.echo(
        f"family of {f['targets']}: median solve {f['median_solve_s']:.2f} s (<= {SOLVE_BUDGET_S:g}), "
        f"worst {f['worst_solve_s']:.2f} s on {f['worst_solve_target']} (<= {WORST_SOLVE_BUDGET_S:g}); "
        f"worst kl_sigma5 ratio {f['worst_kl_ratio'] or float('nan'):.3f} on {f['worst_kl_target']} (<= {KL_FACTOR:g}), "
        f"worst erg_K20 ratio {f['worst_erg_ratio'] or float('nan'):.3f} on {f['worst_erg_target']} (<= {ERG_FACTOR:g}); "
        f"limits held: {f['limits_held']}"
    )
    typer.echo(f"all targets met: {r['all_targets_met']}")
    if json_out:
        print_json(r)
