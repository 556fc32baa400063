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
    test_speed: float = typer.Option(None, "--test-speed", help="With --test-axis (implied): run those rasters at this speed (mm/s) instead of the run's [loop] test_speed_mm_s."),
    converged: bool = typer.Option(False, "--converged", help="Instead, train a fresh model offline to convergence on each run's own samples (the reference ceiling's procedure) and score it beside the run's final model on its test set: what the strategy collected, apart from how well the online trainer used it (minutes per run)."),
    max_steps: int = typer.Option(20_000, "--max-steps", help="With --converged: most optimiser steps of the offline model."),
    model: str = typer.Option(None, "--model", help="With --converged: train the offline model with these [model] fields changed, a JSON object (e.g. '{\"first_width\": 600}'): what the same samples give another model."),
    truth: Path = typer.Option(None, "--truth", help="Instead, score a rig run's labels against the virtual rig's ground truth (the CSV of `hapctl sim serve --truth`), per episode: rms, median and 95th percentile distance (mm)."),
    json_out: bool = typer.Option(False, "--json", help="Print the rows as JSON on the last line (for a study with --test-axis or --converged, with each figure and ratio seed by seed too: `<name>_by_seed`)."),
) -> None:
    """Per episode of a run, or per scene and arm of a study (medians over seeds): the target's
    share of mass on its top 10 % of cells and on the feature cells, the overlap of consecutive
    plans, the share of time moving along x, the latent's KL in nats, and the model's MSE on
    earlier samples after an episode over before it, where the episode came and where not."""
    from hapctl.errors import DataError
    from hapctl.study.diagnostics import (
        by_arm,
        converged_study,
        converged_test,
        crossed_study,
        crossed_test,
        diagnose_run,
        diagnose_study,
        truth_labels,
    )

    if not path.is_dir():
        raise DataError(f"{path}: not a directory")
    study = (path / "results.csv").is_file()
    if truth is not None:
        if study or converged or test_axis is not None or test_speed is not None:
            raise DataError("--truth scores one rig run's labels: give a run directory, without --converged, --test-axis or --test-speed")
        rows = truth_labels(path, truth)
        _print(rows, ("episode", "samples"), [(k, k) for k in ("found_share", "label_error_rms_mm",
                                                              "label_error_median_mm", "label_error_p95_mm")], json_out)
        return
    arm_keys = ("scene", "protocol", "arm")
    if model is not None and not converged:
        raise DataError("--model changes the offline model of --converged: give it with --converged")
    if converged:
        if test_axis is not None or test_speed is not None:
            raise DataError("--converged scores on the run's own test set: give it without --test-axis and --test-speed")
        if max_steps < 1:
            raise DataError(f"--max-steps must be at least 1, got {max_steps}")
        changes = _model_changes(model)
        mse = ("feature_mse_online", "feature_mse_converged", "test_mse_online", "test_mse_converged")
        scale = {k: 1e4 for k in ("reported", *mse)}
        if not study:
            row = converged_test(path, max_steps, changes)
            _print([row], ("samples", "converged_steps"), [(k, k) for k in ("reported", *mse)], json_out, scale=scale)
            return
        rows = converged_study(path, max_steps, model_changes=changes)
        _print(rows, arm_keys, [(k, k) for k in ("feature_mse_online", "feature_mse_converged",
                                                 "ratio_online", "ratio_converged")], json_out, scale=scale)
        return
    if test_speed is not None and test_axis is None:
        test_axis = "y"
    if test_axis is not None:
        if test_axis != "y":
            raise DataError(f"--test-axis must be y (the loop's own raster runs along x), got {test_axis!r}")
        if test_speed is not None and not (test_speed > 0 and test_speed < float("inf")):
            raise DataError(f"--test-speed must be a positive number of mm/s, got {test_speed}")
        mse = ("feature_mse_x", "feature_mse_y", "feature_mse_xy")
        scale = {k: 1e4 for k in ("reported", *mse)}
        if not study:  # one run: its final model on both rasters
            row = crossed_test(path, test_axis, test_speed)
            _print([row], ("reported_axes", "test_speed_mm_s"), [(k, k) for k in ("reported", *mse)],
                   json_out, scale=scale)
            return
        rows = crossed_study(path, test_axis, speed_mm_s=test_speed)
        _print(rows, arm_keys, [(k, k) for k in (*mse, "ratio_x", "ratio_y", "ratio_xy")], json_out, scale=scale)
        return
    if study:
        rows = by_arm(diagnose_study(path))
        keys = ("scene", "arm", "protocol")
    else:
        rows = diagnose_run(path)
        keys = ("episode",)
    _print(rows, keys, COLUMNS, json_out)


def _model_changes(text: str | None) -> dict[str, Any]:
    """`--model`'s JSON object of [model] fields (none: {})."""
    import json

    from hapctl.errors import DataError
    from hapctl.model.config import ModelConfig
    from hapctl.study.diagnostics import changed_model

    if text is None:
        return {}
    try:
        changes = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"--model must be a JSON object of [model] fields, got {text!r} ({exc})") from None
    if not isinstance(changes, dict):
        raise DataError(f"--model must be a JSON object of [model] fields, got {text!r}")
    changed_model(ModelConfig(), changes)  # names and values checked before any run is read
    return changes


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
