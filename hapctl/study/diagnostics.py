"""What a run's own store says about the questions issue 10 left open (docs/science.md §8).

The per-episode figures are computed from what the loop saved per episode (target, plan,
samples, model checkpoint); nothing is re-simulated:

- **target concentration**: the share of the target's mass on its top 10 % of cells (0.1 for a
  uniform target, 1 when all of it sits on a tenth of the scene), and its **feature enrichment**:
  the target's mass on feature cells over the feature cells' share of the area (1: no
  preference, above 1: the target points at the features).
- **latent use**: the mean KL(q(z | x, c) || N(0, I)) of the episode's own samples under the
  episode's model, in nats (0: the latent carries nothing).
- **plan repetition**: the overlap of consecutive plans' time-occupancy over 10 mm cells
  (`sum(min(p, q))`, 1 for the same coverage, 0 for disjoint) and the share of moving time spent
  along x (|vx| > |vy|).
- **retention**: on the samples of earlier episodes, the conditional MSE of the model after this
  episode over the model before it, separately where this episode's path came (within one cell)
  and where it did not (10 mm cells). Above 1 where it did not come: forgetting.

Two figures score a run's final model again, on data the loop did not score it on:
`crossed_test` on test rasters in other directions or at another speed (re-simulated by the
same unit, cached like the loop's), and `converged_test` beside a fresh model trained offline
to convergence on the run's own samples: the data a strategy collected, apart from how well
the online trainer used it (docs/science.md §8-§9).

`truth_labels` scores a rig run's labels against the virtual rig's ground truth
(`hapctl sim serve --truth FILE`), matched by the BioTac frame's seq.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import DataError

TOP_SHARE = 0.10
CELL_MM = 10.0


def top_share(density: np.ndarray, top: float = TOP_SHARE) -> float:
    """Share of a density's mass on its `top` fraction of cells (the highest ones)."""
    d = np.asarray(density, dtype=float).ravel()
    if d.size == 0 or not np.all(np.isfinite(d)) or np.any(d < 0) or d.sum() <= 0:
        raise DataError("top_share: the density must be finite, non-negative and not all zero")
    if not 0.0 < top <= 1.0:
        raise DataError(f"top_share: top must be in (0, 1], got {top}")
    k = max(1, round(top * d.size))
    return float(np.sort(d)[::-1][:k].sum() / d.sum())


def enrichment(density: np.ndarray, mask: np.ndarray) -> float:
    """The density's mass on the mask's cells over the mask's share of the cells."""
    d = np.asarray(density, dtype=float)
    m = np.asarray(mask, dtype=bool)
    if d.shape != m.shape:
        raise DataError(f"enrichment: density {d.shape} and mask {m.shape} differ in shape")
    if not m.any() or m.all():
        raise DataError("enrichment: the mask needs both feature and flat cells")
    return float((d[m].sum() / d.sum()) / m.mean())


def occupancy(x_mm: np.ndarray, y_mm: np.ndarray, extent_mm: tuple[float, float, float, float],
              cell_mm: float = CELL_MM) -> np.ndarray:
    """Share of the samples (rows = y) in each `cell_mm` cell of the extent; samples evenly
    spaced in time make it the share of time."""
    x0, y0, x1, y1 = extent_mm
    nx = max(1, math.ceil((x1 - x0) / cell_mm))
    ny = max(1, math.ceil((y1 - y0) / cell_mm))
    h, _, _ = np.histogram2d(np.asarray(y_mm, float), np.asarray(x_mm, float), bins=(ny, nx),
                             range=((y0, y1), (x0, x1)))
    if h.sum() == 0:
        raise DataError("occupancy: no sample inside the extent")
    return np.asarray(h / h.sum())


def overlap(p: np.ndarray, q: np.ndarray) -> float:
    """Histogram intersection of two occupancies: 1 identical, 0 disjoint."""
    return float(np.minimum(p, q).sum())


def along_x_share(vx: np.ndarray, vy: np.ndarray, moving_mm_s: float = 1.0) -> float:
    """Share of the moving samples whose motion is mostly along x."""
    vx, vy = np.abs(np.asarray(vx, float)), np.abs(np.asarray(vy, float))
    moving = np.hypot(vx, vy) > moving_mm_s
    return float(np.mean(vx[moving] > vy[moving])) if moving.any() else math.nan


def feature_mask(features: np.ndarray, origin_mm: tuple[float, float], cell_mm: float,
                 extent_mm: tuple[float, float, float, float], shape: tuple[int, int],
                 radius_mm: float) -> np.ndarray:
    """The scene's stored feature mask (fine grid, rows = y; a run's `scene/features.npy`)
    within `radius_mm`, at the cell centres of a square grid of `shape` over `extent_mm`: the
    mask the loop scores salience against (`sim.scenes.FeatureMap.sample`)."""
    from hapctl.loop.engine import grid_axes
    from sim.scenes import FeatureMap

    mask = np.asarray(features, bool)
    fmap = FeatureMap(mask, np.zeros_like(mask), np.zeros(mask.shape, int), origin_mm, cell_mm, ())
    if shape[0] != shape[1]:
        raise DataError(f"feature_mask: the grid must be square, got {shape}")
    xs, ys = grid_axes(extent_mm, shape[0])
    gx, gy = np.meshgrid(xs, ys)
    return np.asarray(fmap.sample(gx, gy, "salient", radius_mm=radius_mm))


def model_from_checkpoint(data: bytes, where: str) -> Any:
    """The CVAE (eval mode) of a checkpoint's bytes."""
    import torch

    from hapctl.model.train import model_from_state

    state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    return model_from_state(state, where)


def latent_kl(model: Any, x: np.ndarray, c: np.ndarray) -> float:
    """Mean KL(q(z | x, c) || N(0, I)) over the samples, nats (the encoder without dropout)."""
    import torch

    from hapctl.model.cvae import as_tensor, kl_to_standard_normal

    with torch.inference_mode():
        mu, logvar_z = model._encode(as_tensor(x), model.encode_condition(as_tensor(c)), None)
        return float(kl_to_standard_normal(mu, logvar_z).mean())


def sample_conditions(samples: dict[str, np.ndarray], motion: bool) -> tuple[np.ndarray, np.ndarray]:
    """(x, c) of an episode's usable samples as the trainer takes them: c is the position, and
    for a motion-conditioned model (`motion`) the velocity beside it."""
    usable = samples["usable"] if "usable" in samples else samples["flags"] == 0
    c = samples["c"]
    if motion:
        if "v" not in samples:
            raise DataError("the run's model is motion-conditioned but its samples have no velocities")
        c = np.column_stack([c, samples["v"]])
    return np.asarray(samples["x"][usable], np.float32), np.asarray(c[usable], np.float32)


def retention(before: Any, after: Any, x_old: np.ndarray, c_old: np.ndarray,
              visited: np.ndarray) -> dict[str, float]:
    """Conditional MSE of `after` over `before` on earlier samples, where the new episode came
    (`visited` True) and where it did not; NaN where a side has fewer than 50 samples."""
    from hapctl.model.evaluate import conditional_mse

    out: dict[str, float] = {}
    for name, sel in (("visited", visited), ("unvisited", ~visited)):
        if sel.sum() < 50:
            out[f"retention_{name}"] = math.nan
            continue
        mb = float(conditional_mse(before, x_old[sel], c_old[sel]))
        ma = float(conditional_mse(after, x_old[sel], c_old[sel]))
        out[f"retention_{name}"] = ma / mb
    out["unvisited_share"] = float(np.mean(~visited))
    return out


def diagnose_run(path: str | Path, feature_radius_mm: float = 5.0) -> list[dict[str, Any]]:
    """Per-episode diagnostics of the run stored at `path` (a run store, or a study run's folder
    holding `store/`). Feature cells lie within the run's `[loop] feature_radius_mm` (else
    `feature_radius_mm`) of an edge or object."""
    from hapctl.loop.config import ERGODIC
    from hapctl.runs import load

    p = Path(path)
    run = load(p / "store" if (p / "store" / "run.toml").is_file() else p)
    if not run.episodes:
        raise DataError(f"{p}: no complete episode")
    meta = run.scene_meta
    planned = run.meta.get("strategy", run.config.get("loop", {}).get("strategy")) in ERGODIC
    radius = float(run.config.get("loop", {}).get("feature_radius_mm", feature_radius_mm))
    rows: list[dict[str, Any]] = []
    prev_model = None
    prev_occ = None
    old_x: list[np.ndarray] = []
    old_c: list[np.ndarray] = []
    for ep in run.episodes:
        ext = ep.grid_extent_mm or tuple(meta["workspace_mm"])
        row: dict[str, Any] = {"episode": ep.index}
        target = ep.target
        if planned and target is not None:  # random walks and rasters plan on no target
            row["target_top10_share"] = top_share(target)
            mask = feature_mask(run.scene["features"], tuple(meta["origin_mm"]), float(meta["cell_mm"]),
                                ext, target.shape, radius)
            row["target_feature_enrichment"] = enrichment(target, mask)
        plan = ep.plan
        occ = occupancy(plan["x_mm"], plan["y_mm"], ext)
        row["plan_overlap_with_previous"] = overlap(occ, prev_occ) if prev_occ is not None else math.nan
        if "vx_mm_s" in plan:
            row["plan_along_x_share"] = along_x_share(plan["vx_mm_s"], plan["vy_mm_s"])
        prev_occ = occ
        model = model_from_checkpoint(ep.checkpoint, f"episode {ep.index}") if ep.checkpoint else None
        motion = bool(model is not None and model.config.motion_condition)
        x, c = sample_conditions(ep.samples, motion)
        if model is not None and len(x):
            row["latent_kl_nats"] = latent_kl(model, x, c)
            if prev_model is not None and old_x:
                xo, co = np.concatenate(old_x), np.concatenate(old_c)
                seen = occupancy(c[:, 0], c[:, 1], ext) > 0
                visited = _in_cells(co[:, 0], co[:, 1], seen, ext)
                row.update(retention(prev_model, model, xo, co, visited))
        old_x.append(x)
        old_c.append(c)
        prev_model = model
        rows.append(row)
    return rows


def _in_cells(x: np.ndarray, y: np.ndarray, cells: np.ndarray,
              extent_mm: tuple[float, float, float, float]) -> np.ndarray:
    """Whether each point lies in a True cell of `cells` (rows = y) over the extent."""
    ny, nx = cells.shape
    x0, y0, x1, y1 = extent_mm
    j = np.clip(((x - x0) / (x1 - x0) * nx).astype(int), 0, nx - 1)
    i = np.clip(((y - y0) / (y1 - y0) * ny).astype(int), 0, ny - 1)
    return np.asarray(cells[i, j])


def _median(values: list[float]) -> float:
    """The median of the values that are not NaN; NaN when none is."""
    kept = [v for v in values if not math.isnan(v)]
    return float(np.median(kept)) if kept else math.nan


def summarise(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Medians over a run's episodes (episode 0, planned on a uniform target, left out of the
    target figures; NaNs ignored)."""
    keys = sorted({k for r in rows for k in r if k != "episode"})
    return {k: _median([r[k] for r in rows if k in r
                        and not (k.startswith("target_") and r["episode"] == 0)]) for k in keys}


def diagnose_study(out: str | Path) -> list[dict[str, Any]]:
    """One row per run of a study directory (`hapctl study --out`): its key and `summarise` of
    its episodes, in the order of the study's results.csv."""
    from hapctl.study import load_rows

    rows = []
    for r in load_rows(out):
        folder = Path(out) / "runs" / str(r["run_id"])
        rows.append({k: r[k] for k in ("scene", "arm", "seed", "protocol")} | summarise(diagnose_run(folder)))
    if not rows:
        raise DataError(f"{out}: no finished run")
    return rows


def by_arm(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Medians over seeds of `diagnose_study` rows, per scene, arm and protocol."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scene"], r["arm"], r["protocol"]), []).append(r)
    out = []
    for (scene, arm, protocol), rs in groups.items():
        keys = sorted({k for r in rs for k in r} - {"scene", "arm", "seed", "protocol"})
        med = {k: _median([r.get(k, math.nan) for r in rs]) for k in keys}
        out.append({"scene": scene, "arm": arm, "protocol": protocol, "seeds": len(rs)} | med)
    return out


def load_sim_run(path: str | Path) -> tuple[Any, Any, Any, Any, Any]:
    """(run, scene, run config, final model, final tare) of a simulated run stored at `path`."""
    from hapctl.loop.run import run_settings
    from hapctl.loop.tare import Tare
    from hapctl.runs import load
    from sim.scenes import load_scene

    p = Path(path)
    run = load(p / "store" if (p / "store" / "run.toml").is_file() else p)
    if not run.episodes or run.episodes[-1].checkpoint is None:
        raise DataError(f"{p}: no episode with a model checkpoint")
    cfg, scene = run_settings(run)
    if not scene:
        raise DataError(f"{p}: the run does not name its scene's source")
    last = run.episodes[-1]
    model = model_from_checkpoint(last.checkpoint or b"", f"{p} episode {last.index}")
    tare = Tare.from_mapping(last.alignment["tare"])
    return run, load_scene(scene), cfg, model, tare


TRUTH_COLUMNS = ("seq", "t_sim_s", "x_mm", "y_mm", "force_n")  # sim.serve.TRUTH_HEADER


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    """The virtual rig's truth log (`hapctl sim serve --truth`): one array per column."""
    p = Path(path)
    try:
        with open(p, encoding="ascii") as f:
            header = f.readline().strip().split(",")
            if tuple(header) != TRUTH_COLUMNS:
                raise DataError(f"{p}: not a truth log of hapctl sim serve (its header is {','.join(header)!r})")
            rows = [line for line in f if line.endswith("\n")]  # a last line being written is left out
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{p}: cannot read the truth log: {exc}") from exc
    try:
        data = np.loadtxt(io.StringIO("".join(rows)), delimiter=",", ndmin=2) if rows else np.zeros((0, 5))
    except ValueError as exc:
        raise DataError(f"{p}: a row of the truth log is not {len(TRUTH_COLUMNS)} numbers ({exc})") from exc
    if data.shape[1] != len(TRUTH_COLUMNS):
        raise DataError(f"{p}: rows of {data.shape[1]} numbers, expected {len(TRUTH_COLUMNS)}")
    out = {name: data[:, k] for k, name in enumerate(TRUTH_COLUMNS)}
    out["seq"] = out["seq"].astype(np.int64)
    return out


def truth_labels(path: str | Path, truth: str | Path) -> list[dict[str, Any]]:
    """Per episode of the run at `path` (a rig run against the virtual rig), how far its usable
    samples' positions lie from where the carriage truly was at their last reading: rms, median
    and 95th percentile (mm), and the share of the samples found in the truth log. The labels
    and the truth are both in the scene frame, so this includes the camera calibration's error."""
    from hapctl.loop.engine import label_distances_mm
    from hapctl.runs import load

    p = Path(path)
    run = load(p / "store" if (p / "store" / "run.toml").is_file() else p)
    if not run.episodes:
        raise DataError(f"{p}: no complete episode")
    t = read_truth(truth)
    if len(t["seq"]) == 0:
        raise DataError(f"{truth}: the truth log has no rows")
    xy = np.column_stack([t["x_mm"], t["y_mm"]])
    rows = []
    for ep in run.episodes:
        smp = ep.samples
        n = int(np.count_nonzero(smp["usable"]))
        d = label_distances_mm(smp, t["seq"], xy, modulo=2**32)
        row: dict[str, Any] = {"episode": ep.index, "samples": n,
                               "found_share": len(d) / n if n else math.nan}
        if len(d):
            row.update(label_error_rms_mm=float(np.sqrt(np.mean(d**2))), label_error_median_mm=float(np.median(d)),
                       label_error_p95_mm=float(np.percentile(d, 95)))
        else:
            row.update(label_error_rms_mm=math.nan, label_error_median_mm=math.nan, label_error_p95_mm=math.nan)
        rows.append(row)
    if not any(r["found_share"] > 0 for r in rows):  # NaN (no usable sample) is not > 0
        raise DataError(f"{truth}: none of the run's samples is in the truth log (another rig's, or another run's?)")
    return rows


def feature_mse(model: Any, tare: Any, ts: Any) -> float:
    """Feature-cell conditional MSE of `model` on the test set `ts`."""
    from hapctl.model.evaluate import conditional_mse

    f = ts.feature
    return float(conditional_mse(model, ts.x(tare.normalise)[f], ts.conditions(model.config.motion_condition)[f]))


def _scores(model: Any, tare: Any, ts: Any) -> tuple[float, float]:
    """(feature-cell, overall) conditional MSE of `model` on the test set `ts`."""
    from hapctl.model.evaluate import conditional_mse

    x, c = ts.x(tare.normalise), ts.conditions(model.config.motion_condition)
    return feature_mse(model, tare, ts), float(conditional_mse(model, x, c))


def crossed_test(path: str | Path, axis: str = "y", speed_mm_s: float | None = None) -> dict[str, Any]:
    """The final model of a simulated run scored on feature cells of two test rasters by the
    same simulated unit: the along-x one, one whose lanes run along `axis`, and both joined
    (`"x" + axis`, what `[loop] test_axes = "xy"` scores); the one the run was scored on must
    agree with the run's own figure (`reported`, on `reported_axes`). A strategy whose paths run
    mostly along x trains on the loop's test directions; the crossed raster shows whether its
    lead survives test data in directions it rarely moved in. `speed_mm_s` runs the rasters at
    another speed than the run's `[loop] test_speed_mm_s` (then `reported` is not comparable)."""
    from hapctl.loop.testset import TestSet, cached_sim_testset, stored_noise_stream

    run, scene, cfg, model, tare = load_sim_run(path)
    lc = cfg.loop
    speed = lc.test_speed_mm_s if speed_mm_s is None else float(speed_mm_s)
    if not (math.isfinite(speed) and speed > 0):
        raise DataError(f"test speed must be a positive number of mm/s, got {speed_mm_s!r}")
    # the axes the run was scored on: runs from before `test_axes` existed ran along x only
    scored = str(run.config.get("loop", {}).get("test_axes", "x"))
    out: dict[str, Any] = {"reported": float(run.episodes[-1].metrics.get("test_cond_mse_features", math.nan)),
                           "reported_axes": scored, "test_speed_mm_s": speed}
    passes = [cached_sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, speed,
                                 lc.feature_radius_mm, axis=ax, noise_seed=stored_noise_stream(run.config))
              for ax in ("x", axis)]
    for name, ts in (("x", passes[0]), (axis, passes[1]), ("x" + axis, TestSet.join(passes))):
        out[f"feature_mse_{name}"] = feature_mse(model, tare, ts)
    return out


def changed_model(model_config: Any, changes: Mapping[str, Any]) -> Any:
    """`model_config` with the `changes`' fields replaced, built as a `[model]` table is
    (`hapctl.config.from_mapping`: an unknown field or a bad value is a ConfigError naming it)."""
    from hapctl.config import from_mapping, to_mapping

    return from_mapping(type(model_config), {**to_mapping(model_config), **changes}, "model")


def converged_test(path: str | Path, max_steps: int = 20_000,
                   model_changes: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What a strategy collected, apart from how well the online trainer used it: the run's own
    usable samples (every complete episode) trained offline into a fresh model of the run's
    configuration until it converges (the reference ceiling's procedure, by the rule of the
    loop's own consolidation, `hapctl.loop.references.consolidate`), and that model and the
    run's final online model scored on the run's test set (feature cells and all of it). The
    online score must agree with the run's own figure (`reported`). `model_changes` trains the
    offline model with those `[model]` fields changed (a larger network, another learning
    rate): what the same samples give another model."""
    from hapctl.loop.references import consolidate
    from hapctl.loop.testset import sim_testset, stored_noise_stream

    run, scene, cfg, online, tare = load_sim_run(path)
    lc = cfg.loop
    model_config = changed_model(cfg.model, model_changes or {})
    motion = bool(model_config.motion_condition)
    parts = [sample_conditions(ep.samples, motion) for ep in run.episodes]
    x = np.concatenate([p[0] for p in parts])
    c = np.concatenate([p[1] for p in parts])
    axes = str(run.config.get("loop", {}).get("test_axes", "x"))
    ts = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, lc.feature_radius_mm, axes,
                     noise_seed=stored_noise_stream(run.config))
    model, steps = consolidate(model_config, x, c, lc.seed, max_steps)
    online_f, online_all = _scores(online, tare, ts)
    conv_f, conv_all = _scores(model, tare, ts)
    return {"reported": float(run.episodes[-1].metrics.get("test_cond_mse_features", math.nan)),
            "samples": len(x), "converged_steps": steps, "max_steps": max_steps,
            "model_changes": dict(model_changes or {}),
            "feature_mse_online": online_f, "feature_mse_converged": conv_f,
            "test_mse_online": online_all, "test_mse_converged": conv_all}


def _per_arm(out: str | Path, score: Any, names: tuple[str, ...], reported: str,
             default_arm: str | None = None) -> list[dict[str, Any]]:
    """`score(run_dir)` for every run of a study; per scene, protocol and arm the median over
    seeds of each `names` figure and of the default arm's figure over the arm's (`ratio_<name>`,
    paired by seed), each also seed by seed (`<name>_by_seed`, `ratio_<name>_by_seed`: seed ->
    value), and the largest relative disagreement of the figure `reported` names with the run's
    own."""
    from hapctl.study import load_rows

    runs = load_rows(out)
    if not runs:
        raise DataError(f"{out}: no finished run")
    default = default_arm or json_default_arm(Path(out))
    scores: dict[tuple[str, str, str, int], dict[str, Any]] = {}
    for r in runs:
        scores[(r["scene"], r["protocol"], r["arm"], int(r["seed"]))] = score(Path(out) / "runs" / str(r["run_id"]))
    rows = []
    for scene, protocol, arm in sorted({k[:3] for k in scores}):
        seeds = sorted(k[3] for k in scores if k[:3] == (scene, protocol, arm))
        row: dict[str, Any] = {"scene": scene, "protocol": protocol, "arm": arm, "seeds": len(seeds)}
        for name in names:
            by_seed = {s: float(scores[(scene, protocol, arm, s)][name]) for s in seeds}
            paired = {s: scores[(scene, protocol, default, s)][name] / by_seed[s]
                      for s in seeds if (scene, protocol, default, s) in scores and arm != default}
            ratio = "ratio_" + name.removeprefix("feature_mse_")
            row[name] = float(np.median(list(by_seed.values())))
            row[ratio] = float(np.median(list(paired.values()))) if paired else math.nan
            row[name + "_by_seed"] = by_seed
            row[ratio + "_by_seed"] = paired
        row["largest_disagreement_with_reported"] = max(
            abs(sc[reported.format(**sc)] / sc["reported"] - 1.0)
            for sc in (scores[(scene, protocol, arm, s)] for s in seeds))
        rows.append(row)
    return rows


def crossed_study(out: str | Path, axis: str = "y", default_arm: str | None = None,
                  speed_mm_s: float | None = None) -> list[dict[str, Any]]:
    """`crossed_test` for every run of a study, and per scene, protocol and arm the median over
    seeds of the default arm's feature MSE over the arm's, on the along-x raster (`ratio_x`),
    the crossed one (`ratio_<axis>`) and both (`ratio_x<axis>`)."""
    names = tuple(f"feature_mse_{n}" for n in ("x", axis, "x" + axis))
    return _per_arm(out, lambda run: crossed_test(run, axis, speed_mm_s), names,
                    "feature_mse_{reported_axes}", default_arm)


def converged_study(out: str | Path, max_steps: int = 20_000, default_arm: str | None = None,
                    model_changes: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """`converged_test` for every run of a study, per scene, protocol and arm (medians over
    seeds, the default arm's figures over the arm's: `ratio_online`, `ratio_converged`), each
    row with the `max_steps` and `model_changes` its offline models were trained with."""
    rows = _per_arm(out, lambda run: converged_test(run, max_steps, model_changes),
                    ("feature_mse_online", "feature_mse_converged"), "feature_mse_online", default_arm)
    return [{**r, "max_steps": max_steps, "model_changes": dict(model_changes or {})} for r in rows]


def json_default_arm(out: Path) -> str:
    """The arm a study's ratios are taken against (summary.json's `default_strategy`)."""
    import json

    try:
        return str(json.loads((out / "summary.json").read_text())["default_strategy"])
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f"{out}: summary.json does not name the default strategy ({exc})") from exc
