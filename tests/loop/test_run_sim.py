"""End to end on the lockstep simulator: artifacts, metrics, budgets, determinism, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hapctl.cli import main
from hapctl.loop.run import load_run_config, run_sim
from hapctl.runs import load

TOPICS = ("/gantry/command", "/gantry/status", "/camera/tag", "/biotac/frame")


def test_short_active_run_stores_everything(small_config, tmp_path) -> None:
    cfg = load_run_config(small_config("active", 900.0))
    out = tmp_path / "run"
    summary = run_sim("leaf", cfg, out, quiet=True)
    run = load(out)
    assert run.complete and len(run.episodes) == summary["episodes"] >= 2
    ws = run.scene_meta["workspace_mm"]
    for k, ep in enumerate(run.episodes):
        m = ep.metrics
        assert m["episode"] == k
        for key in ("test_recon_mse", "test_cond_mse", "salience_auc", "duty_cycle", "plan_solve_s"):
            assert math.isfinite(m[key]), key
        s = ep.samples
        assert s["x"].shape[1] == 57 and len(s["c"]) > 100
        assert 0.0 <= s["x"].min() and s["x"].max() <= 1.0
        c = s["c"][s["usable"]]
        assert np.all((c[:, 0] >= ws[0] - 1) & (c[:, 0] <= ws[2] + 1))
        assert np.all((c[:, 1] >= ws[1] - 1) & (c[:, 1] <= ws[3] + 1))
        assert ep.entropy.shape == (24, 24) and ep.target.shape == (24, 24)
        assert ep.checkpoint and len(ep.checkpoint) > 1000
        raw = run.raw(k)
        for topic in TOPICS:
            assert topic in raw and len(next(iter(raw[topic].values()))) > 0, topic
    # the budget is spent exactly (the last episode is cut), and only once
    assert summary["path_mm"] == pytest.approx(900.0, rel=1e-3)
    assert summary["path_mm_by_episode"] == sorted(summary["path_mm_by_episode"])
    # episode 0 follows an ergodic plan of the uniform target
    t0 = run.episodes[0].target
    assert np.allclose(t0, t0.mean())
    assert 0.9 <= summary["duty_cycle"] <= 1.0


@pytest.mark.parametrize("strategy", ["active", "uniform", "random", "raster"])
def test_labels_match_the_truth_on_every_episode(strategy, small_config, tmp_path) -> None:
    """Every episode (at least three) of every strategy: the reported label error (aligned
    positions of the training samples against where the carriage truly was when each reading
    was taken) is small, and agrees with a second measure, the truth path interpolated at the
    samples' own times. The defect this guards against showed only from episode 1 on, and only
    for planner-driven episodes: labels 120 ms ahead, 7.7 mm rms."""
    from hapctl.loop.plants import SimPlant

    truths = []
    original = SimPlant.close

    def keep_truth(self):  # record the true carriage path before the world goes away
        truths.append(self.truth())
        original(self)

    cfg = load_run_config(small_config(strategy, 1300.0, seed=1))
    try:
        SimPlant.close = keep_truth  # type: ignore[method-assign]
        summary = run_sim("acrylic_shapes", cfg, tmp_path / "run", quiet=True)
    finally:
        SimPlant.close = original  # type: ignore[method-assign]
    t, x, y = truths[-1]
    run = load(tmp_path / "run")
    assert len(run.episodes) >= 3
    assert summary["label_error_rms_mm"] == [ep.metrics["label_error_rms_mm"] for ep in run.episodes]
    for ep in run.episodes:
        s = ep.samples
        u = s["usable"]
        assert u.sum() > 100
        err = np.hypot(s["c"][u, 0] - np.interp(s["t_host_s"][u], t, x),
                       s["c"][u, 1] - np.interp(s["t_host_s"][u], t, y))
        at_own_time = float(np.sqrt(np.mean(err**2)))
        reported = ep.metrics["label_error_rms_mm"]
        assert reported < 0.3, f"episode {ep.metrics['episode']}: labels {reported:.2f} mm rms off"
        assert at_own_time < 0.3
        assert abs(reported - at_own_time) < 0.1  # the BioTac clock puts samples at their time
        assert ep.metrics["latency_accepted"]


@pytest.mark.parametrize("strategy", ["uniform", "random", "raster"])
def test_every_strategy_spends_the_same_budget(strategy, small_config, tmp_path) -> None:
    cfg = load_run_config(small_config(strategy, 700.0))
    summary = run_sim("leaf", cfg, tmp_path / strategy, quiet=True)
    assert summary["path_mm"] == pytest.approx(700.0, rel=0.01)
    run = load(tmp_path / strategy)
    # the executed plans respect the gantry's limits
    for ep in run.episodes:
        p = ep.plan
        dt = np.diff(p["t_s"])
        vx, vy = np.diff(p["x_mm"]) / dt, np.diff(p["y_mm"]) / dt
        assert max(np.abs(vx).max(), np.abs(vy).max()) <= 120.0 * 1.01


@pytest.mark.slow
def test_same_seed_same_metrics(small_config, tmp_path) -> None:
    cfg = load_run_config(small_config("active", 600.0, seed=3))
    a = run_sim("leaf", cfg, tmp_path / "a", quiet=True)
    b = run_sim("leaf", cfg, tmp_path / "b", quiet=True)
    assert a["test_mse_by_episode"] == b["test_mse_by_episode"]
    assert a["salience_auc_by_episode"] == b["salience_auc_by_episode"]
    assert a["path_mm_by_episode"] == b["path_mm_by_episode"]
    ra, rb = load(tmp_path / "a"), load(tmp_path / "b")
    for ea, eb in zip(ra.episodes, rb.episodes, strict=True):
        assert np.array_equal(ea.samples["x"], eb.samples["x"])
        assert np.array_equal(ea.entropy, eb.entropy)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--scene", "no_such_scene"], "scene"),
        (["--budget-mm", "-5"], "budget_mm"),
        (["--strategy", "spiral"], "strategy"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle, tmp_path, capsys) -> None:
    code = main(["sim", "run", "--out", str(tmp_path / "r"), "--no-report", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error:") and needle in err[0], err


def test_bad_config_field_is_named(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop]\nbudgte_mm = 5\n")
    code = main(["sim", "run", "--out", str(tmp_path / "r"), "--config", str(bad)])
    err = capsys.readouterr().err
    assert code == 2 and "loop.budgte_mm" in err
