"""A bound on what any target could give the paper's loop (docs/science.md §25): the `active`
run with its target replaced by one that knows where the scene's features are.

From episode 1 on, the loop plans every episode on the scene's true feature mask on its grid
(the cells within `[loop] feature_radius_mm` of an edge or object, the cells the feature-cell MSE
is scored on), turned into a target the way the entropy map is (`target_from_entropy`, the same
exploration floor, or `--floor`: the share of the mass left off the features). Everything else is the loop's: the model still trains online on what the
sensor reads, the entropy map is still computed and reported, and the run is scored on the same
test pass. It is a diagnostic, not a strategy: no real scene tells the loop where its features
are. A target as concentrated on the features as this one is the most any salience map could
give; if the oracle misses a bar, no better map of the same model reaches it.

    python results/oracle/run.py --scene leaf --protocol path --budget 12000 --seeds 1,2,3 \\
        --config results/replicate/study.toml --out runs/oracle/12m

It prints one JSON line per run (the study's row fields that `both_strategies.py` reads are the
run's summary: `test_cond_mse_features`, `salience_auc`, `path_mm`, ...).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from hapctl.loop import engine
from hapctl.loop.run import load_run_config, run_sim
from hapctl.model import target_from_entropy
from hapctl.study.spec import Arm, RunKey

ENTROPY_TARGET = engine.Explorer.current_target


def oracle_target(floor: float | None) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """`Explorer.current_target` planning on the true feature mask, with `floor` of the mass off
    the features (None: the loop's exploration floor)."""

    def current_target(self: engine.Explorer, x_recent: np.ndarray | None,
                       c_recent: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        target, ent = ENTROPY_TARGET(self, x_recent, c_recent)  # the entropy map, as reported
        if self.parts.trainer.n_samples == 0:  # episode 0: the uniform plan, as every strategy's
            return target, ent
        truth = np.asarray(self.parts.features, dtype=float)
        share = self.cfg.exploration_floor if floor is None else floor
        return target_from_entropy(truth, floor=share), ent

    return current_target


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", required=True)
    ap.add_argument("--protocol", choices=("path", "time"), required=True)
    ap.add_argument("--budget", type=float, required=True, help="mm (path) or s (time)")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--config", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--floor", type=float, default=None,
                    help="the share of the target's mass off the features (default: the loop's "
                         "exploration floor, 0.05)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)  # as a study's worker
    engine.Explorer.current_target = oracle_target(args.floor)  # type: ignore[method-assign]
    for seed in (int(s) for s in args.seeds.split(",")):
        key = RunKey(args.scene, Arm("active"), seed, args.protocol, args.budget)
        cfg = load_run_config(args.config)
        cfg = replace(cfg, loop=replace(cfg.loop, **key.loop_overrides()))  # the study's budgets
        out = args.out / f"{args.scene}-oracle-{args.protocol}-s{seed}"
        if args.floor is not None:
            out = out.with_name(out.name + f"-floor{args.floor:g}")
        s = run_sim(args.scene, cfg, out, overwrite=True, quiet=True)
        print(json.dumps({"scene": args.scene, "protocol": args.protocol, "seed": seed,
                          "floor": args.floor,
                          "feature_mse": s.get("test_cond_mse_features"), "test_mse": s.get("test_mse"),
                          "explained_features": s.get("explained_features"),
                          "salience_auc": s.get("salience_auc"), "path_mm": s.get("path_mm"),
                          "mean_speed_mm_s": s.get("mean_speed_mm_s"),
                          "feature_mse_by_episode": s.get("feature_mse_by_episode"),
                          "run_dir": str(out)}), flush=True)


if __name__ == "__main__":
    main()
