"""Is the leaf's residual a matter of representation or of noise? (docs/science.md §18)

§10 trained the default model on the test windows themselves and found it 0.506 x 1e-4 on the
leaf's feature cells (seed 1), far above the noise floor (0.411): the model is smoother than the
leaf's signal, or the noise hides the signal from it. This script separates the two. It
collects the test raster a second time with the simulated sensor's noise, glitches and drift
walk off (the same World seed, lanes and physics: the contact repeats to the last bit, §16; the
unit's warm-up offset is deterministic and is kept, as every model learns it), and
trains the default model the ceiling's way on

- the noisy test windows (§10's row), scored on the noisy windows and on the noiseless ones;
- the noiseless test windows, scored on the noiseless ones: what the model family can represent
  of the leaf's signal, with no noise to hide it.

With `--score RUN2 ...` it scores those runs' final models (loop runs of the same scene, seed
and test) on both versions of the test set instead: the error against the noiseless windows is
the part of a run's figure above the noise, measured directly.

Feature cells and all, x 1e-4. RUN is any run of the scene and seed (config and tare): a 600 mm
random walk with `[loop] ceiling_max_steps = 0` will do.

    python results/ceiling-bound/noiseless.py RUN
    python results/ceiling-bound/noiseless.py RUN --model '{"nll_beta": 1.0}'
    python results/ceiling-bound/noiseless.py RUN --score ACTIVE_RUN RANDOM_RUN
    python results/ceiling-bound/noiseless.py RUN --regions [--score ...]

With --regions every feature-cell figure is also given by region of the feature cells, as
`results/heading/directions.py` splits them (`near_edge`, `interior`, `outer`; docs/science.md
§26-§27): `..._features_by_region_1e4`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from training_sets import parse_run, run_arguments  # the sibling script (its folder is on sys.path)

from hapctl.loop.references import train_to_convergence
from hapctl.loop.tare import Tare
from hapctl.loop.testset import sim_testset, stored_noise_stream
from hapctl.model import conditional_mse
from hapctl.runs import load
from hapctl.study.diagnostics import model_from_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    run_arguments(ap)
    ap.add_argument("--score", type=Path, nargs="+", default=[], help="runs whose final models to score")
    ap.add_argument("--regions", action="store_true", help="split the feature-cell figures by region")
    a, run, scene, cfg, model_config = parse_run(ap)
    lc = cfg.loop
    motion = model_config.motion_condition
    quiet = dataclasses.replace(cfg.sim, sensor=dataclasses.replace(
        cfg.sim.sensor, noise_counts=0.0, glitch_prob=0.0, drift_walk_counts=0.0))
    args = (lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, lc.feature_radius_mm, lc.test_axes)
    stream = stored_noise_stream(run.config)  # the test pass the run was scored on
    noisy, clean = sim_testset(scene, cfg.sim, *args, noise_seed=stream), sim_testset(scene, quiet, *args, noise_seed=stream)
    if not (np.array_equal(noisy.c, clean.c) and np.array_equal(noisy.feature, clean.feature)):
        raise SystemExit("error: the noiseless pass did not repeat the noisy pass's windows")
    tare = Tare.from_mapping(run.episodes[-1].alignment["tare"])
    xn, xc = noisy.x(tare.normalise), clean.x(tare.normalise)
    cond = noisy.conditions(motion)
    f = noisy.feature
    regions = feature_regions(scene, lc.feature_radius_mm, noisy.c[f]) if a.regions else {}

    def score(model: object, x: np.ndarray) -> tuple[float, float, dict[str, float]]:
        per = np.asarray(conditional_mse(model, x, cond, reduction="none"))
        by = {k: round(float(per[f][m].mean()) * 1e4, 4) for k, m in regions.items()}
        return round(float(per[f].mean()) * 1e4, 4), round(float(per.mean()) * 1e4, 4), by

    out: dict[str, object] = {"model": json.loads(a.model), "windows": len(xn),
                              "feature_windows": int(f.sum()),
                              # what the noise adds: noisy against noiseless windows, per value
                              "noise_features_1e4": round(float(((xn - xc)[f] ** 2).mean()) * 1e4, 4),
                              "signal_var_features_1e4": round(float(xc[f].var(axis=0).mean()) * 1e4, 4)}
    if regions:
        out["feature_windows_by_region"] = {k: int(m.sum()) for k, m in regions.items()}
    if a.score:
        for path in a.score:
            other = load(path)
            last = other.episodes[-1]
            if last.checkpoint is None:
                raise SystemExit(f"error: {path}: its last episode has no model checkpoint")
            model = model_from_checkpoint(last.checkpoint, f"{path} episode {last.index}")
            # each run's own tare: the figures are in its units, as its summary's are
            t = Tare.from_mapping(last.alignment["tare"])
            on_noisy = score(model, noisy.x(t.normalise))
            on_clean = score(model, clean.x(t.normalise))
            out[str(path)] = {"strategy": other.config["loop"]["strategy"], **figures(on_noisy, on_clean)}
        print(json.dumps(out))
        return
    for name, x in (("trained_noisy", xn), ("trained_noiseless", xc)):
        t0 = time.time()
        model, steps = train_to_convergence(model_config, x, cond, lc.seed, a.max_steps)
        on_noisy, on_clean = score(model, xn), score(model, xc)
        out[name] = {"steps": steps, "wall_s": round(time.time() - t0), **figures(on_noisy, on_clean)}
    print(json.dumps(out))


def figures(on_noisy: tuple[float, float, dict[str, float]],
            on_clean: tuple[float, float, dict[str, float]]) -> dict[str, object]:
    """A model's scores as the output's fields (the regions' only when they were asked for)."""
    out: dict[str, object] = {}
    for name, (features, whole, by) in (("noisy", on_noisy), ("noiseless", on_clean)):
        out[f"on_{name}_features_1e4"] = features
        out[f"on_{name}_all_1e4"] = whole
        if by:
            out[f"on_{name}_features_by_region_1e4"] = by
    return out


def feature_regions(scene: object, radius_mm: float, c: np.ndarray) -> dict[str, np.ndarray]:
    """The feature windows' regions (`near_edge`, `interior`, `outer`) from the heading folder's
    `Edges`, so that both scripts split the feature cells alike."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "heading"))
    from directions import Edges

    regions = Edges(scene, radius_mm).regions(c)
    regions.pop("flat")  # feature windows only: empty
    return regions


if __name__ == "__main__":
    main()
