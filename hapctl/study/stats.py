"""A study's statistics: medians per scene and arm, and the default arm against each other arm
as paired per-seed ratios of the feature-cell MSE, with a bootstrap interval and a Wilcoxon
signed-rank test.

The pairing is by seed: the same seed gives the same scene noise, the same initial model
weights and the same BioTac unit to every arm, so the per-seed ratio removes what the seed
changes for all arms alike. Ratios below 1 favour the default arm.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any

import numpy as np

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0


def median_ci(values: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES,
              seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile bootstrap 95 % interval of the median of `values` (NaN when empty)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return (math.nan, math.nan)
    if len(v) == 1:
        return (float(v[0]), float(v[0]))
    rng = np.random.default_rng(seed)
    meds = np.median(v[rng.integers(0, len(v), size=(resamples, len(v)))], axis=1)
    lo, hi = np.percentile(meds, [2.5, 97.5])
    return (float(lo), float(hi))


def wilcoxon_p(ratios: np.ndarray) -> float | None:
    """Two-sided Wilcoxon signed-rank p-value of log(ratio) against 0 (exact for small samples);
    None with fewer than two pairs or when every ratio is exactly 1."""
    from scipy.stats import wilcoxon

    d = np.log(np.asarray(ratios, float))
    d = d[np.isfinite(d)]
    if len(d) < 2 or not np.any(d != 0):
        return None
    return float(wilcoxon(d, alternative="two-sided").pvalue)


def paired_ratio(default: dict[int, float], other: dict[int, float]) -> dict[str, Any]:
    """Per-seed ratio default / other over the seeds both have, with interval and p-value."""
    seeds = sorted(s for s in set(default) & set(other)
                   if _ok(default[s]) and _ok(other[s]) and other[s] > 0)
    r = np.array([default[s] / other[s] for s in seeds], float)
    if len(r) == 0:
        return {"median": None, "ci95": [None, None], "p_value": None, "n": 0, "per_seed": {}}
    lo, hi = median_ci(r)
    return {"median": float(np.median(r)), "ci95": [lo, hi], "p_value": wilcoxon_p(r),
            "n": len(r), "per_seed": {str(s): float(v) for s, v in zip(seeds, r, strict=True)}}


def summarise(rows: list[dict[str, Any]], default_arm: str) -> dict[str, Any]:
    """Per protocol, per scene: median test and feature-cell MSE per arm (with the bootstrap
    interval of the feature median), median salience AUC, mean speed, and
    `ratio_default_vs_<arm>` for every other arm."""
    by: dict[tuple[str, str], dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        by[(r["protocol"], r["scene"])][r["arm"]].append(r)
    out: dict[str, Any] = {}
    for (protocol, scene), arms in sorted(by.items()):
        s: dict[str, Any] = {"median_test_mse": {}, "median_feature_mse": {},
                             "feature_mse_ci95": {}, "salience_auc": {}, "mean_speed_mm_s": {},
                             "median_path_mm": {}, "median_time_s": {}, "seeds": {}}
        for arm, rs in sorted(arms.items()):
            s["median_test_mse"][arm] = _median(r["test_mse"] for r in rs)
            feats = np.array([_f(r["feature_mse"]) for r in rs])
            s["median_feature_mse"][arm] = _median(feats)
            s["feature_mse_ci95"][arm] = list(median_ci(feats))
            s["salience_auc"][arm] = _median(r["salience_auc"] for r in rs)
            s["mean_speed_mm_s"][arm] = _median(r["mean_speed_mm_s"] for r in rs)
            s["median_path_mm"][arm] = _median(r["path_mm"] for r in rs)
            s["median_time_s"][arm] = _median(r["time_s"] for r in rs)
            s["seeds"][arm] = sorted(int(r["seed"]) for r in rs)
        if default_arm in arms:
            base = {int(r["seed"]): _f(r["feature_mse"]) for r in arms[default_arm]}
            for arm, rs in sorted(arms.items()):
                if arm != default_arm:
                    other = {int(r["seed"]): _f(r["feature_mse"]) for r in rs}
                    s[f"ratio_default_vs_{arm}"] = paired_ratio(base, other)
        out.setdefault(protocol, {})[scene] = _finite(s)
    return out


def _f(v: Any) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def _ok(v: float) -> bool:
    return math.isfinite(v)


def _median(values: Any) -> float | None:
    v = np.array([_f(x) for x in values], float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else None


def _finite(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_finite(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
