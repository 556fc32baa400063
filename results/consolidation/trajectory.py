"""A diagnostic of the consolidation (docs/science.md §30): a fresh model trained on a stored
run's samples as the consolidation trains it (3e-4, the held-out blocks of its path), scored on
the run's test set every `--every` steps. Shows where the held-out blocks stop it against the
best the test set would pick (an oracle stop) and against the run's online model. With
`--start online` the model starts from the run's online model, as `[loop] consolidate_start =
"online"` does (§32), and is scored before the first step too.

    python results/consolidation/trajectory.py RUN [--steps 20000] [--every 500] [--lr 3e-4]
        [--start fresh|online]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from hapctl.loop.config import CONSOLIDATION_STARTS
from hapctl.loop.references import block_split, consolidation_block, consolidation_config
from hapctl.loop.testset import sim_testset, stored_noise_stream
from hapctl.model import conditional_mse
from hapctl.model.train import OnlineTrainer
from hapctl.study.diagnostics import feature_mse, load_sim_run, sample_conditions


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--start", choices=CONSOLIDATION_STARTS, default="fresh")
    a = ap.parse_args()
    run, scene, cfg, online, tare = load_sim_run(a.run)
    lc = cfg.loop
    mc = consolidation_config(cfg.model, a.lr)
    parts = [sample_conditions(ep.samples, bool(mc.motion_condition)) for ep in run.episodes]
    x = np.concatenate([p[0] for p in parts])
    c = np.concatenate([p[1] for p in parts])
    ts = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, lc.feature_radius_mm,
                     str(run.config.get("loop", {}).get("test_axes", "x")),
                     noise_seed=stored_noise_stream(run.config))
    fit, val = block_split(len(x), consolidation_block(len(x)))  # as references.consolidate
    trainer = OnlineTrainer(mc, seed=lc.seed)
    if a.start == "online":
        trainer.start_from(online)
    trainer.add(x[fit], c[fit])

    def row():
        m = trainer.model_copy()
        return {"steps": trainer.steps, "held_out": float(conditional_mse(m, x[val], c[val])),
                "feature_mse": feature_mse(m, tare, ts)}

    rows = [row()] if a.start == "online" else []
    while trainer.steps < a.steps:
        trainer.train_steps(a.every)
        rows.append(row())
    print(json.dumps({"run": str(a.run), "start": a.start, "online_feature_mse": feature_mse(online, tare, ts),
                      "trajectory": rows}))


if __name__ == "__main__":
    main()
