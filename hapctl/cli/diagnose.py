"""`hapctl diagnose PATH`: what a run's or a study's stores say about target, plans, latent and
retention (hapctl.study.diagnostics)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import typer

from hapctl.cli.common import print_json

COLUMNS = (("target_top10_share", "target top-10 %"), ("target_feature_enrichment", "target on features"),
           ("plan_overlap_with_previous", "plan overlap"), ("plan_along_x_share", "along x"),
           ("latent_kl_nats", "latent KL (nats)"), ("retention_visited", "retention, visited"),
           ("retention_unvisited", "retention, not visited"))


def diagnose(
    path: Path = typer.Argument(..., help="A run directory (hapctl sim run / rig run / demo) or a study directory (hapctl study --out)."),
    test_axis: str = typer.Option(None, "--test-axis", help="y: instead, score the run's final model (or each of a study's, with the default arm's paired ratios) on the feature cells of a raster along x, one along y (simulated, the same unit) and both joined."),
    json_out: bool = typer.Option(False, "--json", help="Print the rows as JSON on the last line."),
) -> None:
    """Per episode of a run, or per scene and arm of a study (medians over seeds): the target's
    share of mass on its top 10 % of cells and on the feature cells, the overlap of consecutive
    plans, the share of time moving along x, the latent's KL in nats, and the model's MSE on
    earlier samples after an episode over before it, where the episode came and where not."""
    from hapctl.errors import DataError
    from hapctl.study.diagnostics import (
        by_arm,
        crossed_study,
        crossed_test,
        diagnose_run,
        diagnose_study,
    )

    if not path.is_dir():
        raise DataError(f"{path}: not a directory")
    study = (path / "results.csv").is_file()
    if test_axis is not None:
        if test_axis != "y":
            raise DataError(f"--test-axis must be y (the loop's own raster runs along x), got {test_axis!r}")
        if not study:  # one run: its final model on both rasters
            row = crossed_test(path, test_axis)
            _print([row], ("reported_axes",), [(k, k) for k in ("reported", "feature_mse_x", "feature_mse_y", "feature_mse_xy")],
                   json_out, scale={k: 1e4 for k in ("reported", "feature_mse_x", "feature_mse_y", "feature_mse_xy")})
            return
        rows = crossed_study(path, test_axis)
        _print(rows, ("scene", "protocol", "arm"), [(k, k) for k in ("feature_mse_x", "feature_mse_y", "feature_mse_xy",
                                                                   "ratio_x", "ratio_y", "ratio_xy")],
               json_out, scale={"feature_mse_x": 1e4, "feature_mse_y": 1e4, "feature_mse_xy": 1e4})
        return
    if study:
        rows = by_arm(diagnose_study(path))
        keys = ("scene", "arm", "protocol")
    else:
        rows = diagnose_run(path)
        keys = ("episode",)
    _print(rows, keys, COLUMNS, json_out)


def _print(rows: list[dict[str, Any]], keys: tuple[str, ...], columns: Sequence[tuple[str, str]], json_out: bool,
           scale: dict[str, float] | None = None) -> None:
    """JSON on one line, or a plain table (values times `scale`, e.g. MSE in 1e-4)."""
    if json_out:
        print_json({"rows": rows})
        return
    scale = scale or {}
    names = [*keys] + [title + (" (1e-4)" if k in scale else "") for k, title in columns]
    cells = [[str(r[k]) for k in keys]
             + ["-" if r.get(k) is None or r[k] != r[k] else f"{scale.get(k, 1.0) * r[k]:.3f}" for k, _ in columns]
             for r in rows]
    widths = [max(len(n), *(len(c[i]) for c in cells)) for i, n in enumerate(names)]
    typer.echo("  ".join(n.ljust(w) for n, w in zip(names, widths, strict=True)))
    for c in cells:
        typer.echo("  ".join(v.ljust(w) for v, w in zip(c, widths, strict=True)))
