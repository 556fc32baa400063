"""`hapctl study`: sweep scenes x strategies x seeds through the simulated loop."""

from __future__ import annotations

from pathlib import Path

import typer


def study(
    scenes: str = typer.Option("all", "--scenes", help="'all', or comma-separated built-in scene names and scene files (.yaml/.png)."),
    strategies: str = typer.Option("active,uniform,random,raster", "--strategies", help="Comma-separated strategies (see `hapctl sim run --help`)."),
    seeds: str = typer.Option("3", "--seeds", help="N (seeds 1..N) or a comma-separated list of seeds."),
    budget_mm: float = typer.Option(None, "--budget-mm", help="Path length every run spends under the equal-path protocol (mm)."),
    budget_s: float = typer.Option(None, "--budget-s", help="Seconds every run spends under the equal-time protocol."),
    protocol: str = typer.Option("path", "--protocol", help="path (equal path length, the paper's), time (equal time) or both."),
    out: Path = typer.Option(..., "--out", help="Study directory (created; a study already there is continued)."),
    config: Path = typer.Option(None, "--config", help="TOML run config every run starts from: [loop] [model] [align] [planner] [sim]."),
    vary: list[str] = typer.Option([], "--vary", help="TABLE.FIELD=V1,V2: every strategy with each value instead (an ablation; the config's own value is the plain strategy); repeatable (their product)."),
    default_strategy: str = typer.Option(None, "--default-strategy", help="The arm ratios are taken against (default: the strategy `hapctl sim run` uses, when swept; else the first)."),
    executor: str = typer.Option("local", "--executor", help="local (a process pool over this machine's cores) or ray (tasks on a running Ray cluster)."),
    address: str = typer.Option(None, "--address", help="Ray cluster: auto, or the head's host:port (with --executor ray)."),
    workers: int = typer.Option(None, "--workers", help="Runs at once (default: the cores, or the cluster's CPUs)."),
    json_out: bool = typer.Option(False, "--json", help="Print summary.json's content as the last line."),
) -> None:
    """Run every combination through the loop in lockstep simulation and write results.csv,
    summary.json (medians, paired ratios with bootstrap intervals and Wilcoxon p-values) and
    the figures into --out. Finished runs are never recomputed; an interrupted study resumes."""
    from hapctl.config import load_toml
    from hapctl.errors import ConfigError
    from hapctl.loop.config import LoopConfig
    from hapctl.study import StudySpec, parse_scenes, parse_seeds, parse_vary, run_study

    protocols = {"path": ("path",), "time": ("time",), "both": ("path", "time")}.get(protocol)
    if protocols is None:
        raise ConfigError(f"--protocol must be path, time or both, got {protocol!r}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    base = load_toml(config) if config is not None else {}
    arms = tuple(s.strip() for s in strategies.split(",") if s.strip())
    # the arm ratios are taken against: the one named, else `hapctl sim run`'s when it is swept,
    # else the first
    default = default_strategy or (LoopConfig().strategy if LoopConfig().strategy in arms
                                   else (arms[0] if arms else LoopConfig().strategy))
    spec = StudySpec(scenes=parse_scenes(scenes), strategies=arms, seeds=parse_seeds(seeds),
                     budget_mm=budget_mm if budget_mm is not None else 0.0, protocols=protocols, budget_s=budget_s,
                     variants=parse_vary(vary, base), base_config=base,
                     default_strategy=default)
    if default not in arms:
        raise ConfigError(f"--default-strategy {default!r} is not among --strategies")
    summary = run_study(spec, out, executor=executor, address=address, workers=workers,
                        progress=not json_out)
    if json_out:
        from hapctl.cli.common import print_json

        print_json(summary)
        return
    _print_table(summary)


def _print_table(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    default = summary["default_strategy"]
    console = Console()
    for protocol, scenes in summary["protocols"].items():
        table = Table(title=f"equal {protocol}: median feature-cell MSE (x 1e-4); {default} / X per seed: median [95 % CI] p")
        arms = sorted({a for s in scenes.values() for a in s["median_feature_mse"]},
                      key=lambda a: (a != default, a))
        table.add_column("scene")
        for a in arms:
            table.add_column(a, justify="right")
        for name, s in scenes.items():
            cells = []
            for a in arms:
                m = s["median_feature_mse"].get(a)
                text = "-" if m is None else f"{1e4 * m:.3f}"
                r = s.get(f"ratio_default_vs_{a}")
                if r and r["median"] is not None:
                    lo, hi = r["ci95"]
                    p = "" if r["p_value"] is None else f" p={r['p_value']:.2g}"
                    text += f"\n{r['median']:.2f} [{lo:.2f}, {hi:.2f}]{p}"
                auc = s["salience_auc"].get(a)
                if auc is not None:
                    text += f"\nAUC {auc:.3f}"
                cells.append(text)
            table.add_row(name, *cells)
        console.print(table)
    typer.echo(f"{summary['runs']} runs; wall {summary['wall_s']:.0f} s this time, "
               f"{summary['run_wall_s_total']:.0f} s of runs in all")
