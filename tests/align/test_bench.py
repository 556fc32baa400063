"""`hapctl bench align`: the JSON summary and, on the full 60 s episode, the issue's targets."""

from __future__ import annotations

import json

import pytest

from hapctl.cli import main

FIELDS = ("rmse_mm", "online_rmse_mm", "naive_rmse_mm", "camera_sigma_mm", "latency_true_ms",
          "latency_est_ms", "clock_offset_err_ms")


def _last_json(capsys) -> dict:
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_bench_align_short_json(capsys) -> None:
    assert main(["bench", "align", "--json", "--duration", "25"]) == 0
    res = _last_json(capsys)
    for f in FIELDS:
        assert isinstance(res[f], float), f
    assert res["naive_rmse_mm"] > 5 * res["rmse_mm"]
    assert set(res["targets"]) and isinstance(res["all_targets_met"], bool)


def test_bench_align_bad_options(capsys, tmp_path) -> None:
    assert main(["bench", "align", "--seeds", "0"]) == 2
    assert capsys.readouterr().err.strip() == "error: --seeds: must be >= 1"
    cfg = tmp_path / "align.toml"
    cfg.write_text("[align]\nlag_s = -1.0\n")
    assert main(["bench", "align", "--config", str(cfg), "--duration", "20"]) == 2
    err = capsys.readouterr().err
    assert "lag_s" in err and "Traceback" not in err


@pytest.mark.slow
def test_bench_align_meets_the_issue_targets(capsys) -> None:
    assert main(["bench", "align", "--json"]) == 0
    res = _last_json(capsys)
    assert res["rmse_mm"] <= res["camera_sigma_mm"] / 2
    assert res["online_rmse_mm"] <= res["camera_sigma_mm"]
    assert res["naive_rmse_mm"] / res["rmse_mm"] >= 5
    assert abs(res["latency_est_ms"] - res["latency_true_ms"]) <= 3
    assert res["clock_offset_err_ms"] <= 2
    assert res["all_targets_met"]
