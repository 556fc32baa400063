"""The leaf's ceiling against its training set (docs/science.md §10).

Trains the run's model the ceiling's way (`hapctl.loop.references.train_to_convergence`: held-out
blocks of the training windows stop it) on one of the scene's cached rasters and scores it on the
test set, feature cells and all, x 1e-4. RUN is any run of the scene and seed: it gives the
config and the tare (a 600 mm random walk will do: see README.md).

    python results/ceiling-bound/training_sets.py RUN dense            # the reference ceiling
    python results/ceiling-bound/training_sets.py RUN repeat           # the test's lanes again
    python results/ceiling-bound/training_sets.py RUN test             # the test windows themselves
    python results/ceiling-bound/training_sets.py RUN dense+repeat
    python results/ceiling-bound/training_sets.py RUN test --model '{"dropout": 0.0}'
    python results/ceiling-bound/training_sets.py RUN dense --tare range
    python results/ceiling-bound/training_sets.py RUN raster --lane 3   # evenly spread, ~205 s

`--tare range` normalises each electrode over its range on the dense raster (0.5-99.5 %), the
paper's "each electrode value is normalized to a range of [0,1]", instead of the loop's rest value
+- `[loop] tare_span_counts`; the units change, so it also prints the scale-free explained share
on the feature cells, (var - mse) / (var - floor), with var and floor in the same units.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import DataError
from hapctl.loop.references import (
    CEILING_NOISE_SEED,
    compute_levels,
    reference_passes,
    train_to_convergence,
)
from hapctl.loop.run import run_settings
from hapctl.loop.tare import Tare
from hapctl.loop.testset import sim_testset, stored_noise_stream
from hapctl.model import conditional_mse
from hapctl.runs import load
from hapctl.study.diagnostics import changed_model
from sim.scenes import load_scene

SETS = ("dense", "repeat", "test", "dense+repeat", "raster")


def run_arguments(ap: argparse.ArgumentParser) -> None:
    """The arguments of both scripts of this folder: RUN, `--model`, `--max-steps`."""
    ap.add_argument("run", type=Path)
    ap.add_argument("--model", default="{}", help="JSON of [model] fields to change")
    ap.add_argument("--max-steps", type=int, default=20_000, help="at least 1")


def parse_run(ap: argparse.ArgumentParser) -> tuple[argparse.Namespace, Any, Any, Any, Any]:
    """The parsed arguments and `run_context` of their RUN and `--model`."""
    a = ap.parse_args()
    if a.max_steps < 1:
        ap.error("--max-steps must be at least 1")
    try:
        return (a, *run_context(a.run, a.model))
    except (DataError, ValueError, TypeError) as exc:  # no such run, or a bad --model
        ap.error(str(exc))


def run_context(path: Path, model_json: str) -> tuple[Any, Any, Any, Any]:
    """A run's store, its scene, its configuration, and its `[model]` with the JSON's fields
    changed."""
    run = load(path)
    cfg, scene = run_settings(run)
    return run, load_scene(scene), cfg, changed_model(cfg.model, json.loads(model_json))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    run_arguments(ap)
    ap.add_argument("train", choices=SETS)
    ap.add_argument("--tare", choices=("loop", "range"), default="loop")
    ap.add_argument("--lane", type=float, default=3.0,
                    help="lane spacing of `raster` (mm): a raster in the test's directions and speed, "
                         "its own noise stream, lanes offset by half a spacing")
    a, run, scene, cfg, model_config = parse_run(ap)
    lc = cfg.loop
    motion = model_config.motion_condition
    common = (lc.feature_radius_mm, lc.test_axes)
    test = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, *common,
                       noise_seed=stored_noise_stream(run.config))
    repeat, dense = reference_passes(scene, cfg.sim, lc.seed,
                                     dataclasses.replace(lc, ceiling_max_steps=a.max_steps))
    assert dense is not None  # ceiling_max_steps >= 1
    tare = Tare.from_mapping(run.episodes[-1].alignment["tare"])
    if a.tare == "range":
        flat = dense.counts.reshape(-1, 19).astype(float)
        lo, hi = np.percentile(flat, 0.5, axis=0), np.percentile(flat, 99.5, axis=0)
        tare = Tare(tare.baseline, lo, np.maximum(hi, lo + 1.0), tare.noise)
    sets = {"dense": [dense], "repeat": [repeat], "test": [test], "dense+repeat": [dense, repeat]}.get(a.train)
    if sets is None:  # raster
        sets = [sim_testset(scene, cfg.sim, lc.seed, a.lane, lc.test_speed_mm_s, *common,
                            noise_seed=CEILING_NOISE_SEED + 1, offset_mm=a.lane / 2)]
    x = np.concatenate([s.x(tare.normalise) for s in sets])
    c = np.concatenate([s.conditions(motion) for s in sets])
    t0 = time.time()
    model, steps = train_to_convergence(model_config, x, c, lc.seed, a.max_steps)
    xt = test.x(tare.normalise)
    per = np.asarray(conditional_mse(model, xt, test.conditions(motion), reduction="none"))
    f = test.feature
    levels = compute_levels(test, repeat, None, tare.normalise, model_config, lc.seed, 0)
    var_f, floor_f = levels.test_var_features, levels.noise_floor_features
    print(json.dumps({
        "train": a.train if a.train != "raster" else f"raster {a.lane:g} mm", "model": json.loads(a.model), "tare": a.tare, "samples": len(x),
        "steps": steps, "wall_s": round(time.time() - t0),
        "all_1e4": round(float(per.mean()) * 1e4, 4), "features_1e4": round(float(per[f].mean()) * 1e4, 4),
        "features_var_1e4": round(var_f * 1e4, 4), "features_floor_1e4": round(floor_f * 1e4, 4),
        "explained_features": round((var_f - float(per[f].mean())) / (var_f - floor_f), 4)}))


if __name__ == "__main__":
    main()
