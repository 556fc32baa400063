"""Run `active` with its target replaced, seed by seed, as a study's worker would: the shared
part of the diagnostic scripts that swap `Explorer.current_target` (results/oracle/run.py,
results/error-oracle/run.py, results/frozen-target/run.py, results/outer-band/run.py). Not a
strategy: the library keeps its targets; these scripts only read what a different target would
do.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

from hapctl.loop import engine
from hapctl.loop.run import load_run_config, run_sim
from hapctl.study.spec import Arm, RunKey

ENTROPY_TARGET = engine.Explorer.current_target  # the loop's own, before any script swaps it


def arguments(description: str) -> argparse.ArgumentParser:
    """The arguments every such script takes: scene, protocol and budget, seeds, config, out."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--protocol", choices=("path", "time"), required=True)
    ap.add_argument("--budget", type=float, required=True, help="mm (path) or s (time)")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--config", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    return ap


def add_floor(ap: argparse.ArgumentParser, share_of: str) -> None:
    """`--floor`: the share of the target's mass on `share_of` (default: the loop's exploration
    floor, as `target_from_entropy` takes it)."""
    ap.add_argument("--floor", type=float, default=None,
                    help=f"the share of the target's mass {share_of} (default: the loop's "
                         "exploration floor, 0.05)")


def variant_name(base: str, floor: float | None) -> str:
    """The runs' name: `base`, or `base-floorF` with a `--floor`."""
    return base if floor is None else f"{base}-floor{floor:g}"


def run_seeds(args: argparse.Namespace, name: str, target: Callable[[], Callable[..., Any]],
              extra: dict[str, Any],
              after: Callable[[Path], dict[str, Any]] | None = None) -> None:
    """One `active` run per seed of `args`, with `Explorer.current_target` set to a fresh
    `target()` for each, in `args.out / f"{scene}-{name}-{protocol}-s{seed}"`; prints one JSON
    line per run (`extra`, then the run's summary figures, then `after(run_dir)` if given)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)  # as a study's worker
    for seed in (int(s) for s in args.seeds.split(",")):
        engine.Explorer.current_target = target()  # type: ignore[method-assign]
        key = RunKey(args.scene, Arm("active"), seed, args.protocol, args.budget)
        cfg = load_run_config(args.config)
        cfg = replace(cfg, loop=replace(cfg.loop, **key.loop_overrides()))  # the study's budgets
        out = args.out / f"{args.scene}-{name}-{args.protocol}-s{seed}"
        s = run_sim(args.scene, cfg, out, overwrite=True, quiet=True)
        print(json.dumps({"scene": args.scene, "protocol": args.protocol, "seed": seed, **extra,
                          "feature_mse": s.get("test_cond_mse_features"), "test_mse": s.get("test_mse"),
                          "explained_features": s.get("explained_features"),
                          "salience_auc": s.get("salience_auc"), "path_mm": s.get("path_mm"),
                          "mean_speed_mm_s": s.get("mean_speed_mm_s"),
                          "feature_mse_by_episode": s.get("feature_mse_by_episode"),
                          "run_dir": str(out), **(after(out) if after else {})}), flush=True)
