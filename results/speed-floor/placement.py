"""Where a run's training samples lie against the test set's feature cells.

    python results/speed-floor/placement.py RUN_STORE...

For each run store: the usable samples; the share of them on feature cells (within the loop's
`feature_radius_mm` of an edge or object); the 10th, 50th and 90th percentiles of their speed
there; and, for every feature-cell window of the test set (both directions), how many training
samples moving along the same axis lie within 2 mm of it (median, 90th percentile, and the
share of test windows with fewer than 5). The run stores are the studies' `runs/*/store`
directories (not kept here: the studies' commands in README.md make them again).
"""

import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from hapctl.loop.run import run_settings
from hapctl.loop.testset import cached_sim_testset, stored_noise_stream
from hapctl.runs import load
from sim.scenes import load_scene

RADIUS_MM = 2.0


def placement(store: Path) -> dict:
    run = load(store)
    cfg, name = run_settings(run)
    scene = load_scene(name)
    lc = cfg.loop
    s = run.samples()
    usable = s["usable"] if "usable" in s else s["flags"] == 0
    c, v = s["c"][usable], s["v"][usable]
    on = scene.feature_map().sample(c[:, 0], c[:, 1], "salient", radius_mm=lc.feature_radius_mm)
    speed = np.hypot(v[:, 0], v[:, 1])
    counts = []
    for k, axis in enumerate("xy"):
        ts = cached_sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s,
                                lc.feature_radius_mm, axis=axis, noise_seed=stored_noise_stream(run.config))
        windows = ts.conditions(True)[ts.feature][:, :2]
        along = np.abs(v[:, k]) > np.abs(v[:, 1 - k])
        near = cKDTree(c[along]).query_ball_point(windows, RADIUS_MM)
        counts.append(np.array([len(i) for i in near]))
    n = np.concatenate(counts)
    return {"run": f"{lc.strategy} {run.scene_meta.get('name')} seed {lc.seed}", "samples": int(usable.sum()),
            "feature_share": round(float(on.mean()), 3),
            "feature_speed_q10_q50_q90": np.percentile(speed[on], [10, 50, 90]).round(0).tolist(),
            "same_axis_within_2mm_q50_q90": np.percentile(n, [50, 90]).round(0).tolist(),
            "share_below_5": round(float(np.mean(n < 5)), 3)}


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(json.dumps(placement(Path(arg))))
