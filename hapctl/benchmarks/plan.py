"""The planning benchmark: the standard problem on the family of targets stored with the project
(`hapctl.benchmarks.plan_family`: generated shapes and entropy maps of simulated runs, each with
a long converged reference solve) and on the yardstick's targets when ../shared/bench is there,
with the planner's defaults, against the references and the random-walk / raster baselines of
equal length.

The standard problem (../shared/bench/README.md): the 145 mm token, start at rest at
(72.5, 72.5) mm, T = 30 s, 300 knots, 120 mm/s and 500 mm/s^2 per axis. Figures come from
`opt.metrics.evaluate` (the project's own metric code, computed the way the yardstick does).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import ConfigError

# Best reference figures per target (../shared/bench/README.md and issue 3), erg x 1e-6.
REFERENCE = {
    "blobs": {"kl_sigma5": 0.028, "erg_K20": 0.103e-6},
    "ring": {"kl_sigma5": 0.200, "erg_K20": 0.034e-6},
    "edges": {"kl_sigma5": 0.220, "erg_K20": 0.072e-6},
}
KL_FACTOR = 1.1
ERG_FACTOR = 1.5
SOLVE_BUDGET_S = 1.0
WORST_SOLVE_BUDGET_S = 1.5
BUILD_BUDGET_S = 10.0
LIMIT_TOL = 0.01


def default_targets_dir() -> Path:
    """../shared/bench beside the project checkout (where the yardstick lives)."""
    return Path(__file__).resolve().parents[2].parent / "shared" / "bench"


def load_targets(directory: Path) -> dict[str, np.ndarray]:
    """The `target_*.npy` grids of `directory`, by name."""
    if not directory.is_dir():
        raise ConfigError(f"--targets: no such directory {directory} (the yardstick's bench folder)")
    out = {}
    for p in sorted(directory.glob("target_*.npy")):
        out[p.stem.removeprefix("target_")] = np.load(p)
    if not out:
        raise ConfigError(f"--targets: no target_*.npy files in {directory}")
    return out


def _figures(fig: dict[str, Any]) -> dict[str, Any]:
    keys = ("erg_K10", "erg_K20", "kl_sigma5", "path_mm", "duration_s", "max_axis_speed",
            "max_axis_acc", "out_of_bounds")
    return {k: fig[k] for k in keys}


def run_plan_benchmark(
    targets_dir: Path | None = None,
    repeats: int = 3,
    seed: int = 0,
    out_dir: Path | None = None,
    names: list[str] | None = None,
) -> dict[str, Any]:
    """Plan the standard problem on every target, `repeats` times each (median solve time)."""
    from hapctl.benchmarks.plan_family import load_family
    from opt.baselines import random_walk, raster
    from opt.grid import TargetGrid
    from opt.limits import Limits
    from opt.metrics import evaluate
    from opt.planner import Planner, PlannerConfig

    refs: dict[str, dict[str, float]] = dict(REFERENCE)
    if targets_dir is not None:
        grids = load_targets(targets_dir)
    else:
        grids, fam_refs, _ = load_family()
        refs.update({k: {"kl_sigma5": v["kl_sigma5"], "erg_K20": v["erg_K20"]} for k, v in fam_refs.items()})
        if default_targets_dir().is_dir():
            grids.update(load_targets(default_targets_dir()))
    if names:
        missing = sorted(set(names) - set(grids))
        if missing:
            raise ConfigError(f"--target: unknown target(s) {', '.join(missing)} (have {', '.join(grids)})")
        grids = {k: grids[k] for k in names}
    limits = Limits(120.0, 500.0, (0.0, 0.0, 145.0, 145.0))
    config = PlannerConfig()
    start = (72.5, 72.5)
    t0 = time.perf_counter()
    planner = Planner(limits, config)
    build_s = time.perf_counter() - t0
    results: dict[str, Any] = {}
    all_ok = build_s <= BUILD_BUDGET_S
    for name, values in grids.items():
        target = TargetGrid(np.asarray(values, float), limits.workspace_mm)
        runs = [planner.solve(target, start) for _ in range(max(1, repeats))]
        res = runs[-1]
        fig = _figures(evaluate(target, res.t, res.x, res.y, limits.workspace_mm))
        path_mm = fig["path_mm"]
        rng = np.random.default_rng(seed)
        rw = random_walk(path_mm, limits, start, rng, dt=config.horizon_s / config.knots)
        ra = raster(path_mm, limits, start, dt=config.horizon_s / config.knots)
        rw_fig = _figures(evaluate(target, rw.t, rw.x, rw.y, limits.workspace_mm))
        ra_fig = _figures(evaluate(target, ra.t, ra.x, ra.y, limits.workspace_mm))
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            res.trajectory.write_csv(out_dir / f"plan_{name}.csv")
            rw.write_csv(out_dir / f"random_{name}.csv")
            ra.write_csv(out_dir / f"raster_{name}.csv")
        solve_s = statistics.median(r.solve_s for r in runs)
        solve_cpu_s = statistics.median(r.solve_cpu_s for r in runs)
        checks = {
            "solve": solve_s <= SOLVE_BUDGET_S,
            "limits": fig["max_axis_speed"] <= limits.vmax_mm_s * (1 + LIMIT_TOL)
            and fig["max_axis_acc"] <= limits.amax_mm_s2 * (1 + LIMIT_TOL)
            and fig["out_of_bounds"] == 0,
            "beats_random": fig["kl_sigma5"] < rw_fig["kl_sigma5"] and fig["erg_K20"] < rw_fig["erg_K20"],
            "beats_raster": fig["kl_sigma5"] < ra_fig["kl_sigma5"] and fig["erg_K20"] < ra_fig["erg_K20"],
        }
        ref = refs.get(name)
        ratios = None
        if ref is not None:
            ratios = {"kl_sigma5": fig["kl_sigma5"] / ref["kl_sigma5"], "erg_K20": fig["erg_K20"] / ref["erg_K20"]}
            checks["kl_vs_reference"] = ratios["kl_sigma5"] <= KL_FACTOR
            checks["erg_vs_reference"] = ratios["erg_K20"] <= ERG_FACTOR
        all_ok = all_ok and all(checks.values())
        results[name] = {
            "ratio": ratios,
            "solve_s": solve_s,
            "solve_s_all": [r.solve_s for r in runs],
            "solve_cpu_s": solve_cpu_s,
            "iterations": res.iterations,
            "status": res.status,
            "converged": res.converged,
            **fig,
            "reference": ref,
            "random_walk": rw_fig,
            "raster": ra_fig,
            "checks": checks,
        }
    solves = [t["solve_s"] for t in results.values()]
    rated = {k: t["ratio"] for k, t in results.items() if t["ratio"] is not None}
    worst_kl = max(rated.items(), key=lambda kv: kv[1]["kl_sigma5"]) if rated else None
    worst_erg = max(rated.items(), key=lambda kv: kv[1]["erg_K20"]) if rated else None
    family = {
        "targets": len(results),
        "median_solve_s": statistics.median(solves),
        "worst_solve_s": max(solves),
        "worst_solve_target": max(results, key=lambda k: results[k]["solve_s"]),
        "worst_kl_ratio": worst_kl[1]["kl_sigma5"] if worst_kl else None,
        "worst_kl_target": worst_kl[0] if worst_kl else None,
        "worst_erg_ratio": worst_erg[1]["erg_K20"] if worst_erg else None,
        "worst_erg_target": worst_erg[0] if worst_erg else None,
        "median_kl_ratio": statistics.median(r["kl_sigma5"] for r in rated.values()) if rated else None,
        "limits_held": all(t["checks"]["limits"] for t in results.values()),
    }
    family["checks"] = {
        "median_solve": family["median_solve_s"] <= SOLVE_BUDGET_S,
        "worst_solve": family["worst_solve_s"] <= WORST_SOLVE_BUDGET_S,
        "worst_kl_ratio": worst_kl is not None and family["worst_kl_ratio"] <= KL_FACTOR,
        "worst_erg_ratio": worst_erg is not None and family["worst_erg_ratio"] <= ERG_FACTOR,
        "limits": family["limits_held"],
    }
    # one slow solve of many fails its own check; the family's bars are on the median and worst
    per_target_ok = all(all(v for k, v in t["checks"].items() if k != "solve") for t in results.values())
    all_ok = build_s <= BUILD_BUDGET_S and per_target_ok and all(family["checks"].values())
    return {
        "family": family,
        "problem": {"workspace_mm": list(limits.workspace_mm), "start_mm": list(start),
                    "horizon_s": config.horizon_s, "knots": config.knots,
                    "vmax_mm_s": limits.vmax_mm_s, "amax_mm_s2": limits.amax_mm_s2},
        "planner": {k: getattr(config, k) for k in ("metric", "control_intervals", "kl_sigma_mm",
                                                      "kl_grid", "fourier_terms", "fourier_weight",
                                                      "points_per_interval", "max_iter",
                                                      "obj_change_tol", "lbfgs_memory", "init",
                                                      "starts")},
        "build_s": build_s,
        "repeats": repeats,
        "targets": results,
        "all_targets_met": all_ok,
    }
