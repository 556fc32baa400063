"""The consolidation after the last episode (`[loop] consolidate_max_steps`): what it trains on,
what it reports and stores, and that `hapctl diagnose --converged` trains the same model from
the stored samples."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hapctl.cli import main
from hapctl.loop.run import load_run_config, run_sim
from hapctl.runs import load

STEPS = 1500


@pytest.fixture(scope="module")
def consolidated_run(loop_cache, tmp_path_factory):
    """A short random walk on the leaf, consolidated (seed 1, 900 mm); tests that change the
    run work on a copy of it."""
    from tests.loop.conftest import SMALL_TOML

    tmp = tmp_path_factory.mktemp("consolidated")
    path = tmp / "run.toml"
    path.write_text(SMALL_TOML.format(strategy="random", budget=900.0, seed=1).replace(
        "[loop]\n", f"[loop]\nconsolidate_max_steps = {STEPS}\n"))
    cfg = load_run_config(path)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HAPCTL_CACHE", str(loop_cache))
        summary = run_sim("leaf", cfg, tmp / "run", quiet=True)
    return cfg, tmp / "run", summary


def _consolidated(out: Path) -> dict:
    """The metrics of the run's consolidated model (the run must have one)."""
    con = load(out).consolidated
    assert con is not None, out
    return con.metrics


def _copy(run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "copy"
    shutil.copytree(run, out, ignore=shutil.ignore_patterns(".lock"))
    return out


def test_the_summary_reports_the_consolidated_model_and_the_online_one(consolidated_run) -> None:
    from hapctl.loop.tare import Tare
    from hapctl.loop.testset import sim_testset
    from hapctl.model import conditional_mse
    from hapctl.study.diagnostics import model_from_checkpoint
    from sim.scenes import load_scene

    cfg, out, summary = consolidated_run
    run = load(out)
    con = run.consolidated
    assert con is not None and not run.problems
    m, last = con.metrics, run.episodes[-1].metrics
    # every usable sample of every episode, trained at the consolidation's own rate
    usable = sum(int(np.count_nonzero(ep.samples["usable"])) for ep in run.episodes)
    assert m["n_samples"] == usable == last["n_samples"]
    assert m["learning_rate"] == 3e-4 and 0 < m["steps"] <= STEPS
    # the headline figures are the consolidated model's; the online model's stay beside them
    for key, name in (("test_mse", "test_cond_mse"), ("test_cond_mse_features",) * 2,
                      ("salience_auc",) * 2):
        assert summary[key] == m[name], key
        assert summary["online"][name] == last[name], key
    assert summary["feature_mse_by_episode"][-1] == last["test_cond_mse_features"]
    assert summary["consolidated"]["steps"] == m["steps"]
    assert m["test_cond_mse"] != pytest.approx(last["test_cond_mse"], rel=1e-3)
    # the stored checkpoint is the model that was scored, and its map is stored beside it
    model = model_from_checkpoint(con.checkpoint or b"", "consolidated")
    lc = cfg.loop
    ts = sim_testset(load_scene("leaf"), cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s,
                     lc.feature_radius_mm, lc.test_axes)
    x = ts.x(Tare.from_mapping(run.episodes[-1].alignment["tare"]).normalise)
    c = ts.conditions(cfg.model.motion_condition)
    assert float(conditional_mse(model, x, c)) == pytest.approx(m["test_cond_mse"], rel=1e-6)
    last_map = run.episodes[-1].entropy
    assert con.entropy is not None and last_map is not None and con.entropy.shape == last_map.shape


def test_diagnose_converged_trains_the_same_model_from_the_stored_samples(consolidated_run) -> None:
    """Two routes to one model: the loop's, from the trainer's samples as they came in, and
    `converged_test`'s, from the samples the store kept; a sample lost, added or reordered on
    either route changes the figure."""
    from hapctl.study.diagnostics import converged_test

    _, out, _ = consolidated_run
    m = _consolidated(out)
    d = converged_test(out, max_steps=STEPS, model_changes={"learning_rate": 3e-4})
    assert d["samples"] == m["n_samples"] and d["converged_steps"] == m["steps"]
    assert d["model_changes"] == {"learning_rate": 3e-4} and d["max_steps"] == STEPS  # what it trained
    assert d["feature_mse_converged"] == pytest.approx(m["test_cond_mse_features"], rel=1e-6)
    assert d["test_mse_converged"] == pytest.approx(m["test_cond_mse"], rel=1e-6)


def _reconsolidated(run: Path, tmp_path: Path, cfg, **loop_changes) -> tuple[Path, dict, dict]:
    """A copy of `run` as killed while consolidating (no `consolidated/`, no summary), resumed
    with `cfg` and those `[loop]` changes: (the copy, the first consolidation's metrics, the
    resumed run's summary)."""
    from dataclasses import replace

    cfg = replace(cfg, loop=replace(cfg.loop, **loop_changes))
    out = _copy(run, tmp_path)
    first = _consolidated(out)
    shutil.rmtree(out / "consolidated")
    (out / "summary.json").unlink()
    return out, first, run_sim("leaf", cfg, out, resume=True, quiet=True)


def test_a_run_killed_while_consolidating_consolidates_on_resume(consolidated_run, tmp_path,
                                                                  monkeypatch, loop_cache) -> None:
    cfg, run, summary = consolidated_run
    monkeypatch.setenv("HAPCTL_CACHE", str(loop_cache))
    out, first, again = _reconsolidated(run, tmp_path, cfg)
    assert again["episodes_this_session"] == 0
    assert again["test_cond_mse_features"] == summary["test_cond_mse_features"]
    assert _consolidated(out)["steps"] == first["steps"]


@pytest.mark.slow  # a second consolidation (about 26 s); the weights' own tests are fast
def test_a_consolidation_weighted_as_the_online_draws_is_another_model(consolidated_run, tmp_path,
                                                                       monkeypatch, loop_cache) -> None:
    """`consolidate_weighting = "online"` trains on the same samples, drawn as the online
    trainer drew them: the metrics say so, and the model is not the uniform one."""
    cfg, run, _ = consolidated_run
    monkeypatch.setenv("HAPCTL_CACHE", str(loop_cache))
    out, uniform, _ = _reconsolidated(run, tmp_path, cfg, consolidate_weighting="online")
    weighted = _consolidated(out)
    assert uniform["weighting"] == "uniform" and weighted["weighting"] == "online"
    assert weighted["n_samples"] == uniform["n_samples"] and 0 < weighted["steps"] <= STEPS
    assert weighted["test_cond_mse"] != pytest.approx(uniform["test_cond_mse"], rel=1e-4)


@pytest.mark.slow  # a second consolidation, as the weighted one above
def test_a_consolidation_from_the_online_model_records_it_and_is_another_model(consolidated_run, tmp_path,
                                                                                monkeypatch, loop_cache) -> None:
    """`consolidate_start = "online"` fine-tunes the online model on the same samples: the
    metrics say so, the model is neither the fresh consolidation's nor (when it took steps) the
    online one, and with no step it is the online model itself."""
    cfg, run, _ = consolidated_run
    monkeypatch.setenv("HAPCTL_CACHE", str(loop_cache))
    out, fresh, again = _reconsolidated(run, tmp_path, cfg, consolidate_start="online")
    tuned = _consolidated(out)
    assert fresh["start"] == "fresh" and tuned["start"] == "online"
    assert tuned["n_samples"] == fresh["n_samples"] and 0 <= tuned["steps"] <= STEPS
    assert tuned["test_cond_mse"] != pytest.approx(fresh["test_cond_mse"], rel=1e-4)
    last = again["online"]["test_cond_mse"]
    if tuned["steps"] == 0:
        assert tuned["test_cond_mse"] == pytest.approx(last, rel=1e-6)
    else:
        assert tuned["test_cond_mse"] != pytest.approx(last, rel=1e-4)


def test_the_consolidation_refuses_an_unknown_weighting_and_misfit_weights() -> None:
    from hapctl.errors import DataError
    from hapctl.loop.references import consolidate, train_to_convergence
    from hapctl.model.config import ModelConfig

    x, c = np.full((400, 57), 0.5), np.zeros((400, 2))
    with pytest.raises(DataError, match="weighting 'late'"):
        consolidate(ModelConfig(), x, c, seed=0, max_steps=10, weighting="late")
    with pytest.raises(DataError, match="399"):
        train_to_convergence(ModelConfig(), x, c, seed=0, max_steps=10, weights=np.ones(399))


def _smooth_field(n: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Windows of a smooth field with noise, at random positions over the scene (x in [0, 1])."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(0.0, 145.0, (n, 2))
    k = np.arange(57)
    x = 0.5 + 0.2 * np.sin(c[:, :1] / 9.0 + k) * np.cos(c[:, 1:] / 13.0 - 0.5 * k)
    return (x + 0.02 * rng.standard_normal(x.shape)).astype(np.float32), c


def test_a_consolidation_from_a_model_starts_at_its_weights_and_ends_no_worse_on_the_held_out_blocks() -> None:
    """`start` (`consolidate_start = "online"`): with no steps the start model comes back as it
    was; trained on, the result scores no worse than the start on the held-out blocks (it is
    scored before the first step), and here, from a model 300 steps in, better."""
    import torch

    from hapctl.loop.references import block_split, train_to_convergence
    from hapctl.model import conditional_mse
    from hapctl.model.config import ModelConfig
    from hapctl.model.train import OnlineTrainer

    cfg = ModelConfig(first_width=64, depth=2, batch_size=64)  # small: the rule, not the model
    x, c = _smooth_field()
    early = OnlineTrainer(cfg, seed=3)
    early.add(x, c)
    early.train_steps(300)
    start = early.model_copy()
    kept, steps = train_to_convergence(cfg, x, c, seed=0, max_steps=0, block=50, start=start)
    assert steps == 0
    assert all(torch.equal(a, b) for a, b in zip(kept.state_dict().values(),
                                                 start.state_dict().values(), strict=True))
    tuned, steps = train_to_convergence(cfg, x, c, seed=0, max_steps=1000, block=50, start=start)
    _, val = block_split(len(x), 50)
    before = float(conditional_mse(start, x[val], c[val]))
    after = float(conditional_mse(tuned, x[val], c[val]))
    assert steps > 0 and after < 0.95 * before, (steps, before, after)
    # batches of 20 windows only (their draw weight; the held-out blocks keep equal weights)
    # spoil the fit everywhere else: the start, scored before the first step, is kept
    few = np.full(len(x), 1e-9)
    few[:20] = 1.0
    kept, steps = train_to_convergence(cfg, x, c, seed=0, max_steps=1000, block=50, start=start,
                                       weights=few)
    assert steps == 0 and float(conditional_mse(kept, x[val], c[val])) == pytest.approx(before, rel=1e-6)


def test_a_consolidation_refuses_a_start_of_another_architecture() -> None:
    from dataclasses import replace

    from hapctl.errors import CheckpointError
    from hapctl.loop.references import consolidate
    from hapctl.model.config import ModelConfig
    from hapctl.model.cvae import CVAE

    x, c = _smooth_field(400)
    with pytest.raises(CheckpointError, match=r"another architecture.*depth"):
        consolidate(ModelConfig(), x, c, seed=0, max_steps=10, start=CVAE(replace(ModelConfig(), depth=3)))


def test_a_consolidation_that_does_not_follow_the_last_episode_is_ignored(consolidated_run,
                                                                          tmp_path) -> None:
    out = _copy(consolidated_run[1], tmp_path)
    done = out / "consolidated" / "DONE"
    manifest = json.loads(done.read_text())
    done.write_text(json.dumps({**manifest, "after_episode": manifest["after_episode"] - 1}))
    run = load(out)
    assert run.consolidated is None
    assert any("consolidated/ follows episode" in p for p in run.problems), run.problems


@pytest.mark.parametrize("line, needle", [("consolidate_max_steps = -1", "loop.consolidate_max_steps"),
                                          ("consolidate_learning_rate = 0", "loop.consolidate_learning_rate"),
                                          ('consolidate_weighting = "late"', "loop.consolidate_weighting"),
                                          ('consolidate_start = "late"', "loop.consolidate_start")])
def test_a_bad_consolidation_setting_is_named(line, needle, tmp_path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(f"[loop]\n{line}\n")
    code = main(["sim", "run", "--out", str(tmp_path / "r"), "--config", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0], err


def test_the_table_shows_the_consolidated_model_as_the_last_row(consolidated_run, capsys) -> None:
    from hapctl.cli.sim_cmd import _print_summary

    _, _, summary = consolidated_run
    _print_summary(summary, False)
    rows = [r for r in capsys.readouterr().out.splitlines() if "cons." in r]
    assert len(rows) == 2, rows  # the table's row and the legend
    assert f"{summary['test_cond_mse_features'] * 1e4:.3f}" in rows[0]
    assert f"{summary['consolidated']['steps']} steps" in rows[1]


def test_the_report_of_a_consolidated_run_draws_it(consolidated_run, tmp_path, monkeypatch) -> None:
    """The learning curve marks the consolidated model's figures at the run's end."""
    import matplotlib.axes

    from hapctl.report import make_report

    out = _copy(consolidated_run[1], tmp_path)
    marked: list[float] = []
    plot = matplotlib.axes.Axes.plot

    def spy(self, *args, **kwargs):
        if str(kwargs.get("label") or "").startswith("consolidated"):
            marked.append(float(args[1][0]))
        return plot(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    assert make_report(out).is_file()
    m = _consolidated(out)
    assert marked[:3] == [m["test_cond_mse"], m["test_cond_mse_features"], m["salience_auc"]]
