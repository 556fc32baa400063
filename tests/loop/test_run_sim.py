"""End to end on the lockstep simulator: artifacts, metrics, budgets, determinism, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hapctl.cli import main
from hapctl.loop.config import STRATEGIES
from hapctl.loop.run import load_run_config, run_sim
from hapctl.runs import load, read_raw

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
        assert ep.entropy is not None and ep.target is not None
        assert ep.entropy.shape == (24, 24) and ep.target.shape == (24, 24)
        assert ep.checkpoint and len(ep.checkpoint) > 1000
        raw = run.raw(k)
        for topic in TOPICS:
            assert topic in raw and len(next(iter(raw[topic].values()))) > 0, topic
    # the budget is spent exactly (the last episode is cut), and only once
    assert summary["path_mm"] == pytest.approx(900.0, rel=1e-3)
    assert summary["path_mm_by_episode"] == sorted(summary["path_mm_by_episode"])
    # the check before any comparison: held-out data near the samples is predicted about as
    # well as the samples are fitted (the label defect showed as 3.5)
    assert all(0.5 < ep.metrics["near_ratio"] < 1.6 for ep in run.episodes[1:])
    # episode 0 follows an ergodic plan of the uniform target
    t0 = run.episodes[0].target
    assert t0 is not None and np.allclose(t0, t0.mean())
    assert 0.9 <= summary["duty_cycle"] <= 1.0


@pytest.mark.parametrize("strategy", STRATEGIES)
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
        # the velocity over the last reading, the motion-conditioned model's input
        tu = s["t_host_s"][u]
        v_true = np.column_stack([np.interp(tu, t, a) - np.interp(tu - 0.01, t, a) for a in (x, y)]) / 0.01
        v_err = float(np.sqrt(np.mean(np.sum((s["v"][u] - v_true) ** 2, axis=1))))
        assert v_err < 5.0, f"sample velocities {v_err:.1f} mm/s rms off"


def test_a_fault_raised_from_a_poll_inside_the_work_keeps_what_arrived(small_config, tmp_path,
                                                                       monkeypatch) -> None:
    """On a rig the loop polls its drivers from inside its training steps and maps
    (`Plant.service`), and a driver fault is raised from there. Such a fault ends the run as one
    raised from `advance` does: the episodes before it are kept, and the interrupted episode's
    raw streams hold everything that arrived up to the fault, the streams of the work in
    progress included."""
    from hapctl.loop.plants import SimPlant

    out = tmp_path / "run"
    fault_at: list[float] = []

    def service(self: SimPlant) -> None:  # lockstep, but time passes while the loop works
        if not fault_at and (out / "metrics.jsonl").exists() and (out / "metrics.jsonl").read_text().strip():
            self.rig.advance(0.3)  # streams arrive meanwhile, as on a rig
            fault_at.append(self.now())
            raise RuntimeError("the gantry faulted")

    monkeypatch.setattr(SimPlant, "service", service)
    cfg = load_run_config(small_config("active", 1300.0, seed=1))
    with pytest.raises(RuntimeError, match="the gantry faulted"):
        run_sim("leaf", cfg, out, quiet=True)
    run = load(out)
    assert not run.complete and len(run.episodes) == 1
    raw, info = read_raw(run.raw_file(1), TOPICS)
    assert info.closed
    for topic in TOPICS:  # up to the fault, the 0.3 s that arrived during the work included
        assert raw[topic]["t_host_s"].max() > fault_at[0] - 0.1, topic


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
        assert ea.entropy is not None and eb.entropy is not None
        assert np.array_equal(ea.entropy, eb.entropy)


def test_a_run_with_a_moving_average_scores_and_stores_the_average(small_config, tmp_path) -> None:
    """With `[model] ema_decay` the average is what every episode is scored on and what its
    checkpoint serves (`model`); the trained weights ride along (`trained_model`) and score
    otherwise."""
    import io

    import torch

    from hapctl.loop.tare import Tare
    from hapctl.loop.testset import sim_testset
    from hapctl.model import conditional_mse
    from hapctl.model.train import model_from_state
    from sim.scenes import load_scene

    path = small_config("random", 600.0, seed=2)
    path.write_text(path.read_text().replace("[model]\n", "[model]\nema_decay = 0.9\n"))
    cfg = load_run_config(path)
    assert cfg.model.ema_decay == 0.9
    run_sim("leaf", cfg, tmp_path / "run", quiet=True)
    run = load(tmp_path / "run")
    lc = cfg.loop
    ts = sim_testset(load_scene("leaf"), cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s,
                     lc.feature_radius_mm, lc.test_axes)
    assert len(run.episodes) >= 2
    for ep in run.episodes:
        state = torch.load(io.BytesIO(ep.checkpoint or b""), map_location="cpu", weights_only=True)
        assert state["averaged_steps"] > 0
        x = ts.x(Tare.from_mapping(ep.alignment["tare"]).normalise)
        c = ts.conditions(cfg.model.motion_condition)
        served = float(conditional_mse(model_from_state(state, "served"), x, c))
        trained = float(conditional_mse(model_from_state(state | {"model": state["trained_model"]}, "trained"), x, c))
        assert served == pytest.approx(ep.metrics["test_cond_mse"], rel=1e-6)
        assert trained != pytest.approx(served, rel=1e-4)


def test_a_decaying_learning_rate_follows_the_data_of_every_episode(small_config, tmp_path) -> None:
    """`[model] learning_rate_half_life_s`: each episode's `learning_rate` is the schedule at the
    seconds of data its checkpoint credits, and it falls from episode to episode."""
    import io

    import torch

    path = small_config("random", 600.0, seed=2)
    path.write_text(path.read_text().replace(
        "[model]\n", "[model]\nlearning_rate_half_life_s = 4.0\nlearning_rate_min = 1e-5\n"))
    cfg = load_run_config(path)
    run_sim("leaf", cfg, tmp_path / "run", quiet=True)
    run = load(tmp_path / "run")
    assert len(run.episodes) >= 2
    rates = []
    for ep in run.episodes:
        state = torch.load(io.BytesIO(ep.checkpoint or b""), map_location="cpu", weights_only=True)
        assert state["data_s"] > 0
        assert ep.metrics["learning_rate"] == pytest.approx(cfg.model.learning_rate_at(state["data_s"]))
        assert state["optimizer"]["param_groups"][0]["lr"] == pytest.approx(ep.metrics["learning_rate"])
        rates.append(ep.metrics["learning_rate"])
    assert rates[0] < cfg.model.learning_rate
    assert bool(np.all(np.diff(rates) < 0.0))


def test_a_run_is_scored_on_the_test_pass_its_test_noise_names(small_config, tmp_path) -> None:
    """`[loop] test_noise`: every episode's figure is the model scored on the pass of that noise
    stream, "own" (the default, the pass's own stream) or "run" (the run's own stream, the runs
    before the setting), and the run stores which."""
    from hapctl.loop.tare import Tare
    from hapctl.loop.testset import TEST_NOISE_SEED, sim_testset, stored_noise_stream
    from hapctl.model import conditional_mse
    from hapctl.study.diagnostics import model_from_checkpoint
    from sim.scenes import load_scene

    scene = load_scene("leaf")
    for test_noise, stream in (("own", TEST_NOISE_SEED), ("run", None)):
        path = small_config("random", 300.0, seed=5)
        path.write_text(path.read_text().replace("[loop]\n", f'[loop]\ntest_noise = "{test_noise}"\n'))
        cfg = load_run_config(path)
        run_sim("leaf", cfg, tmp_path / test_noise, quiet=True)
        run = load(tmp_path / test_noise)
        assert stored_noise_stream(run.config) == stream
        lc = cfg.loop
        passes = {s: sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s,
                                 lc.feature_radius_mm, lc.test_axes, noise_seed=s)
                  for s in (TEST_NOISE_SEED, None)}
        ep = run.episodes[-1]
        model = model_from_checkpoint(ep.checkpoint or b"", "the last episode")
        scored = {s: float(conditional_mse(model, ts.x(Tare.from_mapping(ep.alignment["tare"]).normalise),
                                           ts.conditions(cfg.model.motion_condition)))
                  for s, ts in passes.items()}
        other = None if stream is not None else TEST_NOISE_SEED
        assert scored[stream] == pytest.approx(ep.metrics["test_cond_mse"], rel=1e-6)
        assert scored[other] != pytest.approx(ep.metrics["test_cond_mse"], rel=1e-4)


@pytest.mark.slow
def test_target_power_tempers_the_planned_target(small_config, tmp_path) -> None:
    """Two runs of one seed, the paper's target and a tempered one (power 3): episode 0 is the
    same (a uniform target), so episode 1 is planned on the same entropy map, and its tempered
    target is the paper's raised to the power (the shifted map is proportional to the paper's
    target, floor or not), as `target_from_entropy` makes it."""
    from hapctl.model.entropy import target_from_entropy
    from hapctl.study.diagnostics import top_share

    # two episodes: under the loop's speed floor its first 6 s plan alone covers about 600 mm
    base = small_config("active", 1000.0, seed=2)
    tempered = tmp_path / "tempered.toml"
    tempered.write_text(base.read_text().replace("[loop]\n", "[loop]\ntarget_power = 3.0\n", 1))
    run_sim("leaf", load_run_config(base), tmp_path / "a", quiet=True)
    run_sim("leaf", load_run_config(tempered), tmp_path / "b", quiet=True)
    ra, rb = load(tmp_path / "a"), load(tmp_path / "b")
    assert len(ra.episodes) >= 2 and len(rb.episodes) >= 2, (len(ra.episodes), len(rb.episodes))
    a, b = ra.episodes[1].target, rb.episodes[1].target
    assert a is not None and b is not None
    np.testing.assert_allclose(b, target_from_entropy(a, power=3.0), rtol=1e-6, atol=1e-12)
    assert top_share(b) > top_share(a)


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


def test_a_bad_target_power_is_named(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop]\ntarget_power = 0\n")
    code = main(["sim", "run", "--out", str(tmp_path / "r"), "--config", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "loop.target_power" in err[0] and "(0, 10]" in err[0], err


@pytest.mark.parametrize(("text", "needles"), [
    ('target_allocation = "sqrt"', ("loop.target_allocation", "not one of 'entropy', 'neyman'")),
    ('target_allocation = "neyman"\ntarget_power = 2', ("loop.target_power", "entropy target only")),
])
def test_a_bad_target_allocation_is_named(text, needles, tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(f"[loop]\n{text}\n")
    code = main(["sim", "run", "--out", str(tmp_path / "r"), "--config", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and all(n in err[0] for n in needles), err


@pytest.mark.parametrize("strategy", ["epistemic", "information"])
def test_a_dropout_free_model_is_refused_for_the_spread_strategies(strategy, tmp_path, capsys) -> None:
    """The two strategies that plan on the spread over dropout masks say so before the run
    starts, not after its first episode."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[model]\ndropout = 0.0\n")
    code = main(["sim", "run", "--out", str(tmp_path / "r"), "--no-report", "--config", str(bad),
                 "--strategy", strategy])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and strategy in err[0] and "dropout > 0" in err[0], err
    assert not (tmp_path / "r").exists()


def test_a_min_speed_beyond_the_plan_limits_is_named(small_config, tmp_path, capsys) -> None:
    """`[planner] min_speed_mm_s` is checked against the plans' limits (here `[loop]
    vmax_mm_s`), in one line, before the planner process starts."""
    path = small_config("active", 500.0)
    text = path.read_text().replace("[loop]\n", "[loop]\nvmax_mm_s = 60.0\n")
    path.write_text(text.replace("[planner]\n", "[planner]\nmin_speed_mm_s = 55.0\n"))
    code = main(["sim", "run", "--scene", "leaf", "--out", str(tmp_path / "r"), "--no-report",
                 "--config", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "planner.min_speed_mm_s" in err[0] and "0.8 x the speed limit (60 mm/s" in err[0], err


def test_the_camera_setting_is_refused_in_one_line(tmp_path, capsys) -> None:
    cfg = tmp_path / "camera.toml"
    cfg.write_text("[sim]\ncamera = true\n")
    code = main(["sim", "run", "--out", str(tmp_path / "r"), "--no-report", "--config", str(cfg)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: [sim] camera = true"), err
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_a_time_budget_ends_the_run_at_equal_time(small_config, tmp_path) -> None:
    """Equal time: with `budget_s` the run stops when its episodes have run that long (the
    last plan cut in time), whatever path that took; the path budget is not reached."""
    path = small_config("random", 50_000.0)
    path.write_text(path.read_text().replace("[loop]\n", "[loop]\nbudget_s = 14.0\n"))
    summary = run_sim("leaf", load_run_config(path), tmp_path / "t", quiet=True)
    run = load(tmp_path / "t")
    ran = [ep.metrics["duration_s"] for ep in run.episodes]
    last_plan = run.episodes[-1].plan["t_s"]
    assert len(ran) >= 3
    # the last plan is cut to the time left; the gantry then comes to rest
    assert float(last_plan[-1] - last_plan[0]) == pytest.approx(14.0 - sum(ran[:-1]), abs=0.02)
    assert summary["time_s_by_episode"][-1] == pytest.approx(14.0, abs=0.5)
    assert summary["path_mm"] < 0.1 * 50_000.0


def test_truncation_in_path_and_in_time() -> None:
    from hapctl.loop.planning import Plan, truncate, truncate_time
    from opt.trajectory import Trajectory

    t = np.linspace(0.0, 10.0, 101)
    x = 3.0 * t  # 3 mm/s along x: 30 mm in 10 s
    zeros = np.zeros_like(t)
    plan = Plan(Trajectory(t, x, zeros, np.full_like(t, 3.0), zeros, zeros, zeros), 0.0, 0, "", {})
    cut = truncate(plan, 12.34)
    assert cut.path_mm == pytest.approx(12.34, abs=1e-9)
    assert cut.traj.t[-1] == pytest.approx(12.34 / 3.0)
    cut = truncate_time(plan, 2.5)
    assert cut.traj.t[-1] == pytest.approx(2.5) and cut.path_mm == pytest.approx(7.5)
    assert truncate_time(plan, 20.0) is plan and truncate(plan, 31.0) is plan
    assert truncate_time(plan, math.inf) is plan


def test_plan_limits_are_configuration_and_capped_by_the_gantry(small_config, tmp_path) -> None:
    from hapctl.errors import ConfigError
    from hapctl.loop.run import _limits

    lc = load_run_config(small_config("random", 500.0)).loop
    from dataclasses import replace

    class Gantry:
        class limits:
            vmax_mm_s, amax_mm_s2 = (120.0, 150.0), (500.0, 600.0)

    ws = (0.0, 0.0, 145.0, 145.0)
    lim = _limits(ws, Gantry, lc)
    assert (lim.vmax_mm_s, lim.amax_mm_s2) == (120.0, 500.0)
    lim = _limits(ws, Gantry, replace(lc, vmax_mm_s=60.0))
    assert (lim.vmax_mm_s, lim.amax_mm_s2) == (60.0, 500.0)
    with pytest.raises(ConfigError, match="vmax_mm_s: 130 is above the gantry's 120"):
        _limits(ws, Gantry, replace(lc, vmax_mm_s=130.0))


class _CrashOnUnpickle:
    """Unpickling this in the planner process raises outside its request handler: the process
    dies with a traceback on its stderr."""

    def __reduce__(self):
        import operator

        return (operator.truediv, (1, 0))


def test_a_dying_planner_process_reports_its_traceback() -> None:
    from hapctl.loop.planning import ErgodicWorker

    with pytest.raises(RuntimeError, match=r"(?s)planner process died.*ZeroDivisionError"):
        ErgodicWorker(_CrashOnUnpickle(), None)
