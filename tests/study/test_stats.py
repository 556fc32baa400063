"""The study's statistics against known answers and scipy."""

from __future__ import annotations

import numpy as np
import pytest

from hapctl.study.stats import median_ci, paired_ratio, summarise, wilcoxon_p


def test_wilcoxon_exact_small_samples() -> None:
    # n pairs all on one side: the exact two-sided p-value is 2 / 2^n
    assert wilcoxon_p(np.array([0.5, 0.6, 0.7])) == pytest.approx(2 / 8)
    assert wilcoxon_p(np.array([0.5, 0.6, 0.7, 0.8, 0.9])) == pytest.approx(2 / 32)
    assert wilcoxon_p(np.array([1.0, 1.0])) is None  # no differences
    assert wilcoxon_p(np.array([0.5])) is None


def test_bootstrap_interval_of_the_median() -> None:
    assert median_ci(np.array([2.0, 2.0, 2.0])) == (2.0, 2.0)
    lo, hi = median_ci(np.array([1.0, 2.0, 3.0, 4.0, 5.0]))
    assert 1.0 <= lo < 3.0 < hi <= 5.0
    # a wide sample gives a wider interval than a narrow one around the same median
    rng = np.random.default_rng(0)
    narrow = median_ci(3 + 0.1 * rng.standard_normal(30))
    wide = median_ci(3 + 1.0 * rng.standard_normal(30))
    assert wide[1] - wide[0] > 3 * (narrow[1] - narrow[0])
    assert narrow[0] < 3 < narrow[1]


def test_paired_ratio_pairs_by_seed() -> None:
    default = {1: 1.0, 2: 2.0, 3: 3.0, 4: 9.0}
    other = {1: 2.0, 2: 4.0, 3: 6.0}  # seed 4 has no partner
    r = paired_ratio(default, other)
    assert r["n"] == 3 and r["median"] == pytest.approx(0.5)
    assert r["ci95"] == [pytest.approx(0.5), pytest.approx(0.5)]
    assert r["p_value"] == pytest.approx(0.25)
    assert r["per_seed"] == {"1": 0.5, "2": 0.5, "3": 0.5}
    assert paired_ratio({1: 1.0}, {2: 1.0})["median"] is None


def row(scene: str, arm: str, seed: int, feat: float, protocol: str = "path") -> dict:
    return {"scene": scene, "arm": arm, "strategy": arm, "seed": seed, "protocol": protocol,
            "feature_mse": feat, "test_mse": 2 * feat, "salience_auc": 0.9, "mean_speed_mm_s": 60.0,
            "path_mm": 1000.0, "time_s": 20.0}


def test_summarise_by_protocol_and_scene() -> None:
    rows = [row("leaf", "active", s, 1.0 * s) for s in (1, 2, 3)]
    rows += [row("leaf", "random", s, 4.0 * s) for s in (1, 2, 3)]
    rows += [row("leaf", "active", s, 1.0, "time") for s in (1, 2)]
    out = summarise(rows, "active")
    leaf = out["path"]["leaf"]
    assert leaf["median_feature_mse"] == {"active": 2.0, "random": 8.0}
    assert leaf["median_test_mse"]["random"] == 16.0
    assert leaf["ratio_default_vs_random"]["median"] == pytest.approx(0.25)
    assert "ratio_default_vs_active" not in leaf
    assert out["time"]["leaf"]["seeds"] == {"active": [1, 2]}
    # a run without a feature MSE (a scene without features) is left out, not a crash
    rows.append({**row("leaf", "raster", 1, 1.0), "feature_mse": None})
    assert summarise(rows, "active")["path"]["leaf"]["median_feature_mse"]["raster"] is None
