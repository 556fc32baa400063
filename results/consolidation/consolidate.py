"""Consolidate the finished runs of a study after the fact, through the loop's own resume.

Each run's store is copied to OUT/runs/RUN_ID/store without its summary (a run killed after its
last episode), and resumed with the run's own configuration and `[loop] consolidate_max_steps`
set: `run_sim` then does what a consolidated run does after its last episode
(`Explorer.consolidate`) and writes the summary, its headline figures the consolidated model's.
The exploration is the stored one; tests/loop/test_consolidate.py checks that a resumed
consolidation gives the figures of one run in the loop. One JSON line per run on stdout:

    python results/consolidation/consolidate.py STUDY OUT [--max-steps 40000]
        [--learning-rate 3e-4] [--weighting uniform|online] [--start fresh|online] [RUN_ID ...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import replace
from pathlib import Path

from hapctl.loop.config import CONSOLIDATION_STARTS, CONSOLIDATION_WEIGHTINGS
from hapctl.loop.run import run_settings, run_sim
from hapctl.runs import load


def consolidate(store: Path, out: Path, max_steps: int, learning_rate: float,
                weighting: str = "uniform", start: str = "fresh") -> dict:
    run = load(store)
    if not run.complete:
        raise SystemExit(f"{store}: not a finished run")
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(store, out, ignore=shutil.ignore_patterns(".lock", "report"))
    (out / "summary.json").unlink()
    cfg, scene = run_settings(run)
    cfg = replace(cfg, loop=replace(cfg.loop, consolidate_max_steps=max_steps,
                                    consolidate_learning_rate=learning_rate,
                                    consolidate_weighting=weighting, consolidate_start=start))
    s = run_sim(scene, cfg, out, resume=True, quiet=True)
    keep = ("scene", "strategy", "seed", "episodes", "test_mse", "test_cond_mse_features",
            "explained_features", "salience_auc", "online", "consolidated", "path_mm")
    return {**{k: s.get(k) for k in keep}, "first_test_mse": s["test_mse_by_episode"][0],
            "time_s": s["time_s_by_episode"][-1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("runs", nargs="*", help="run ids (default: every run of the study)")
    ap.add_argument("--max-steps", type=int, default=40_000)
    ap.add_argument("--learning-rate", type=float, default=3e-4)
    ap.add_argument("--weighting", choices=CONSOLIDATION_WEIGHTINGS, default="uniform")
    ap.add_argument("--start", choices=CONSOLIDATION_STARTS, default="fresh")
    a = ap.parse_intermixed_args()
    ids = a.runs or sorted(p.name for p in (a.study / "runs").iterdir() if (p / "store").is_dir())
    for rid in ids:
        row = consolidate(a.study / "runs" / rid / "store", a.out / "runs" / rid / "store", a.max_steps,
                          a.learning_rate, a.weighting, a.start)
        print(json.dumps({"run_id": rid, **row}), flush=True)
        print(f"{rid}: online {row['online']['test_cond_mse_features'] * 1e4:.4f}, consolidated "
              f"{row['test_cond_mse_features'] * 1e4:.4f} x 1e-4 ({row['consolidated']['steps']} steps)",
              file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
