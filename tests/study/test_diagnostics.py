"""hapctl.study.diagnostics: known answers for each figure, and a hand-made run store read back
through `diagnose_run` and `hapctl diagnose`."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from hapctl.cli import main
from hapctl.errors import DataError
from hapctl.model.config import ModelConfig
from hapctl.model.cvae import kl_to_standard_normal
from hapctl.model.train import OnlineTrainer
from hapctl.runs import RunStore
from hapctl.study import diagnostics as dg

EXTENT = (0.0, 0.0, 100.0, 100.0)


def test_top_share_known_answers() -> None:
    assert dg.top_share(np.ones((10, 10))) == pytest.approx(0.1)
    one = np.zeros((10, 10))
    one[3, 4] = 2.0
    assert dg.top_share(one) == pytest.approx(1.0)
    # a tenth of the cells nine times as dense as the rest: 0.9 / (0.9 + 0.9)
    d = np.ones(100)
    d[:10] = 9.0
    assert dg.top_share(d) == pytest.approx(0.5)
    for bad in (np.zeros(4), np.array([1.0, np.nan]), np.array([1.0, -1.0])):
        with pytest.raises(DataError, match="top_share"):
            dg.top_share(bad)


def test_enrichment_known_answers() -> None:
    mask = np.zeros((10, 10), bool)
    mask[:2] = True  # a fifth of the cells
    assert dg.enrichment(np.ones((10, 10)), mask) == pytest.approx(1.0)
    assert dg.enrichment(mask.astype(float), mask) == pytest.approx(5.0)
    assert dg.enrichment((~mask).astype(float), mask) == pytest.approx(0.0)
    with pytest.raises(DataError, match="both feature and flat"):
        dg.enrichment(np.ones((2, 2)), np.ones((2, 2), bool))


def test_occupancy_overlap_and_heading() -> None:
    t = np.linspace(0.0, 1.0, 200)
    left = (5 + 40 * t, 50 + 0 * t)
    right = (55 + 40 * t, 50 + 0 * t)
    p, q = dg.occupancy(*left, EXTENT), dg.occupancy(*right, EXTENT)
    assert p.shape == (10, 10) and p.sum() == pytest.approx(1.0)
    assert dg.overlap(p, p) == pytest.approx(1.0)
    assert dg.overlap(p, q) == 0.0
    # half of one path's time where the other path spends all of its time
    half = dg.occupancy(np.concatenate([left[0], right[0]]), np.concatenate([left[1], right[1]]), EXTENT)
    assert dg.overlap(half, p) == pytest.approx(0.5)
    assert dg.along_x_share(np.array([5.0, -5, 0, 0]), np.array([1.0, 1, 0, 0])) == 1.0
    assert dg.along_x_share(np.array([0.0, 1.0, 0.0]), np.array([-3.0, 4.0, 0.0])) == 1.0 - 1.0
    assert math.isnan(dg.along_x_share(np.zeros(3), np.zeros(3)))


def test_feature_mask_radius() -> None:
    fine = np.zeros((200, 200), bool)
    fine[100, 100] = True  # one 0.5 mm cell at (50.25, 50.25) mm
    mask = dg.feature_mask(fine, (0.0, 0.0), 0.5, EXTENT, (100, 100), radius_mm=5.0)
    ys, xs = np.nonzero(mask)
    centres = np.column_stack([xs + 0.5, ys + 0.5])  # 1 mm cells
    dist = np.hypot(centres[:, 0] - 50.25, centres[:, 1] - 50.25)
    assert dist.max() <= 5.0 + 0.5 and mask.sum() == pytest.approx(math.pi * 25, rel=0.1)


def small_trainer(seed: int = 0) -> OnlineTrainer:
    cfg = ModelConfig(first_width=32, depth=2, latent_dim=2, motion_condition=True,
                      workspace_mm=EXTENT)
    return OnlineTrainer(cfg, seed=seed)


def samples(rng: np.random.Generator, x0: float, x1: float, n: int = 300) -> dict[str, np.ndarray]:
    c = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(0, 100, n)])
    x = 0.5 + 0.05 * np.sin(c[:, :1] / 10.0) + 0.01 * rng.standard_normal((n, 57))
    v = np.column_stack([np.full(n, 30.0), np.zeros(n)])
    return {"x": x.astype(np.float32), "c": c, "v": v, "t_host_s": np.arange(n) * 0.01,
            "flags": np.zeros(n, np.uint8), "usable": np.ones(n, bool)}


def checkpoint(trainer: OnlineTrainer) -> bytes:
    buf = io.BytesIO()
    torch.save(trainer.state_dict(), buf)
    return buf.getvalue()


def test_latent_kl_agrees_with_the_models_loss() -> None:
    """Two implementations: the diagnostic against the model's own KL term (eval mode, no
    dropout, the KL is analytic so the reparameterisation draw does not enter)."""
    tr = small_trainer()
    s = samples(np.random.default_rng(0), 0, 100)
    c = np.column_stack([s["c"], s["v"]]).astype(np.float32)
    tr.add(s["x"], c)
    tr.train_steps(50)
    model = dg.model_from_checkpoint(checkpoint(tr), "test")
    kl = dg.latent_kl(model, s["x"], c)
    with torch.no_grad():
        _, _, mu, logvar_z = model(torch.as_tensor(s["x"]), torch.as_tensor(c))
        ref = float(kl_to_standard_normal(mu, logvar_z).mean())
    assert kl == pytest.approx(ref, rel=1e-6) and kl >= 0.0


def make_run(path: Path, strategy: str = "active") -> Path:
    """Three episodes: 0 and 1 on the left half with the same plan and the same model (overlap 1,
    retention exactly 1), 2 on the right half after training on it (overlap 0)."""
    rng = np.random.default_rng(1)
    fine = np.zeros((200, 200), bool)
    fine[:, 150:] = True  # features on the right quarter
    scene = {"features": fine, "height_mm": np.zeros((200, 200))}
    meta = {"name": "synthetic", "cell_mm": 0.5, "origin_mm": [0.0, 0.0], "workspace_mm": list(EXTENT)}
    cfg = {"loop": {"strategy": strategy, "feature_radius_mm": 0.0}}
    tr = small_trainer()
    t = np.linspace(0, 10, 101)
    left = {"t_s": t, "x_mm": 5 + 4 * t, "y_mm": 5 + 9 * t, "vx_mm_s": np.full(101, 4.0), "vy_mm_s": np.full(101, 9.0)}
    right = {"t_s": t, "x_mm": 55 + 4 * t, "y_mm": 5 + 9 * t, "vx_mm_s": np.full(101, 9.0), "vy_mm_s": np.full(101, 4.0)}
    targets = [np.ones((10, 10)), np.ones((10, 10)), np.ones((10, 10))]
    targets[2][:, 7:] = 9.0  # the three feature columns (30 % of the cells), 9 x as dense
    with RunStore.create(path, cfg, scene, meta, strategy=strategy, seed=1, scene_name="synthetic") as store:
        for k, (plan, lo, hi) in enumerate(((left, 0, 50), (left, 0, 50), (right, 50, 100))):
            s = samples(rng, lo, hi)
            if k != 1:
                tr.add(s["x"], np.column_stack([s["c"], s["v"]]))
                tr.train_steps(40)
            store.save_episode(k, plan=plan, target=targets[k], entropy=targets[k], samples=s,
                               checkpoint=checkpoint(tr), alignment={}, metrics={"episode": k},
                               grid_extent_mm=EXTENT)
    return path


def test_diagnose_run_known_answers(tmp_path: Path) -> None:
    rows = dg.diagnose_run(make_run(tmp_path / "run"))
    assert [r["episode"] for r in rows] == [0, 1, 2]
    assert rows[0]["target_top10_share"] == pytest.approx(0.1)
    assert rows[0]["target_feature_enrichment"] == pytest.approx(1.0)
    # episode 2: 30 cells at 9, 70 at 1 -> the top 10 cells hold 90 / 340
    assert rows[2]["target_top10_share"] == pytest.approx(90 / 340)
    # the feature cells: the three columns whose centres (75, 85, 95 mm) lie at x >= 75 mm
    assert rows[2]["target_feature_enrichment"] == pytest.approx((270 / 340) / 0.3)
    assert math.isnan(rows[0]["plan_overlap_with_previous"])
    assert rows[1]["plan_overlap_with_previous"] == pytest.approx(1.0)
    assert rows[2]["plan_overlap_with_previous"] == 0.0
    assert rows[0]["plan_along_x_share"] == 0.0 and rows[2]["plan_along_x_share"] == 1.0
    # episode 1 kept the model: its earlier samples fit exactly as before, and all of them lie
    # where episode 1 came (the same half)
    assert rows[1]["retention_visited"] == pytest.approx(1.0)
    assert math.isnan(rows[1]["retention_unvisited"]) and rows[1]["unvisited_share"] < 0.2
    # episode 2 went elsewhere: every earlier sample is unvisited
    assert rows[2]["unvisited_share"] == 1.0 and math.isnan(rows[2]["retention_visited"])
    assert rows[2]["retention_unvisited"] > 0.0
    assert all(r["latent_kl_nats"] >= 0.0 for r in rows)
    summary = dg.summarise(rows)
    assert summary["plan_overlap_with_previous"] == pytest.approx(0.5)  # median of 1 and 0
    assert summary["target_top10_share"] == pytest.approx(np.median([0.1, 90 / 340]))  # episode 0 left out


def test_non_planned_strategies_have_no_target_figures(tmp_path: Path) -> None:
    rows = dg.diagnose_run(make_run(tmp_path / "run", strategy="random"))
    assert not any(k.startswith("target_") for r in rows for k in r)


def test_cli_prints_a_table_and_json_and_refuses_a_file(tmp_path: Path, capsys) -> None:
    run = make_run(tmp_path / "run")
    assert main(["diagnose", str(run)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:3] == ["episode", "target", "top-10"] and len(out) == 4
    assert main(["diagnose", str(run), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]
    assert [r["episode"] for r in rows] == [0, 1, 2]
    assert main(["diagnose", str(run / "run.toml")]) != 0
    err = capsys.readouterr().err
    assert "not a directory" in err and "Traceback" not in err


@pytest.mark.parametrize("argv, match", [
    (["--converged", "--test-axis", "y"], "without --test-axis"),
    (["--converged", "--max-steps", "0"], "--max-steps must be at least 1"),
    (["--test-speed", "-5"], "--test-speed must be a positive"),
    (["--test-axis", "x"], "--test-axis must be y"),
    (["--model", '{"first_width": 600}'], "give it with --converged"),
    (["--converged", "--model", "first_width=600"], "--model must be a JSON object"),
    (["--converged", "--model", "[600]"], "--model must be a JSON object"),
    (["--converged", "--model", '{"first_wdth": 600}'], "unknown config field 'model.first_wdth'"),
    (["--converged", "--model", '{"dropout": 1.5}'], "dropout"),
])
def test_cli_refuses_bad_options_with_one_message(tmp_path: Path, capsys, argv, match) -> None:
    run = make_run(tmp_path / "run")
    assert main(["diagnose", str(run), *argv]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_changed_model_replaces_fields_and_refuses_what_model_has_not() -> None:
    from hapctl.errors import ConfigError

    base = ModelConfig()
    wide = dg.changed_model(base, {"first_width": 600, "learning_rate": 3e-4})
    assert (wide.first_width, wide.learning_rate) == (600, 3e-4) and wide.widths[0] == 600
    assert dg.changed_model(base, {}) == base and base.first_width == 300
    with pytest.raises(ConfigError, match=r"unknown config field 'model\.wd'"):
        dg.changed_model(base, {"wd": 1e-4, "width": 600})
    with pytest.raises(ConfigError, match="dropout"):
        dg.changed_model(base, {"dropout": 1.5})
    with pytest.raises(ConfigError, match="first_width"):
        dg.changed_model(base, {"first_width": "600"})


def truth_run(path: Path, seq0: int) -> Path:
    """Two episodes of 100 samples whose seqs run on from `seq0` (as a decoder unwraps them)."""
    rng = np.random.default_rng(3)
    scene = {"features": np.zeros((200, 200), bool), "height_mm": np.zeros((200, 200))}
    meta = {"name": "synthetic", "cell_mm": 0.5, "origin_mm": [0.0, 0.0], "workspace_mm": list(EXTENT)}
    tr = small_trainer()
    t = np.linspace(0, 1, 11)
    plan = {"t_s": t, "x_mm": 5 + t, "y_mm": 5 + t, "vx_mm_s": np.ones(11), "vy_mm_s": np.ones(11)}
    with RunStore.create(path, {"loop": {"strategy": "random"}}, scene, meta, strategy="random", seed=1,
                         scene_name="synthetic") as store:
        for k in range(2):
            s = samples(rng, 0, 100, n=100)
            s["seq"] = np.arange(seq0 + 100 * k, seq0 + 100 * (k + 1), dtype=np.int64)
            s["usable"][7] = False
            s["c"][7] = (500.0, 500.0)  # an unusable sample's position is not scored
            store.save_episode(k, plan=plan, target=np.ones((10, 10)), entropy=np.ones((10, 10)), samples=s,
                               checkpoint=checkpoint(tr), alignment={}, metrics={"episode": k},
                               grid_extent_mm=EXTENT)
    return path


def test_truth_labels_known_answers(tmp_path: Path) -> None:
    """Labels against a truth log matched by the frame's seq (wrapped at 2^32 in the log, run on
    in the samples): truth 0.5 mm off every label in episode 0, and in episode 1 0.5 mm off for
    half of the samples, 1.5 mm for the other half, a fifth of them missing from the log."""
    from hapctl.runs import load

    seq0 = 2**32 - 50  # the bridge's seq wraps inside episode 0
    run_dir = truth_run(tmp_path / "run", seq0)
    eps = load(run_dir).episodes
    rows = ["seq,t_sim_s,x_mm,y_mm,force_n"]
    for ep in eps:
        s = ep.samples
        for j, (q, (x, y)) in enumerate(zip(s["seq"], s["c"], strict=True)):
            if ep.index == 1 and j >= 80:
                continue  # not in the log
            off = 0.5 if ep.index == 0 or j % 2 == 0 else 1.5
            rows.append(f"{q % 2**32},{0.01 * j:.2f},{x + 0.6 * off:.6f},{y - 0.8 * off:.6f},1.0")
    truth = tmp_path / "truth.csv"
    truth.write_text("\n".join(rows) + "\n" + "123,0.5")  # a last row still being written
    got = dg.truth_labels(run_dir, truth)
    assert [r["episode"] for r in got] == [0, 1] and [r["samples"] for r in got] == [99, 99]
    assert got[0]["found_share"] == 1.0
    assert got[0]["label_error_rms_mm"] == pytest.approx(0.5, abs=1e-5)
    assert got[0]["label_error_median_mm"] == pytest.approx(0.5, abs=1e-5)
    assert got[1]["found_share"] == pytest.approx(79 / 99)  # 80 in the log, one of them unusable
    n_near = sum(1 for j in range(80) if j % 2 == 0 and j != 7)
    n_far = 79 - n_near
    assert got[1]["label_error_rms_mm"] == pytest.approx(math.sqrt((n_near * 0.25 + n_far * 2.25) / 79), abs=1e-5)
    assert got[1]["label_error_p95_mm"] == pytest.approx(1.5, abs=1e-5)
    assert main(["diagnose", str(run_dir), "--truth", str(truth), "--json"]) == 0


def test_truth_labels_bad_input(tmp_path: Path, capsys) -> None:
    run_dir = truth_run(tmp_path / "run", 0)
    other = tmp_path / "other.csv"
    other.write_text("seq,t_sim_s,x_mm,y_mm,force_n\n900000,0.0,1.0,1.0,1.0\n")
    with pytest.raises(DataError, match="none of the run's samples"):
        dg.truth_labels(run_dir, other)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,1,2\n")
    with pytest.raises(DataError, match="not a truth log"):
        dg.read_truth(bad)
    broken = tmp_path / "broken.csv"
    broken.write_text("seq,t_sim_s,x_mm,y_mm,force_n\n1,0.0,abc,1.0,1.0\n")
    with pytest.raises(DataError, match="not 5 numbers"):
        dg.read_truth(broken)
    assert main(["diagnose", str(run_dir), "--truth", str(tmp_path / "missing.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot read the truth log" in err
    assert main(["diagnose", str(run_dir), "--truth", str(other), "--converged"]) == 2
