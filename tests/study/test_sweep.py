"""`hapctl study` end to end: a small sweep on the local pool, resumed, and the same sweep on a
Ray head started here, with identical results for identical seeds."""

from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hapctl.cli import main

SMALL = """
[loop]
test_lane_mm = 24.0
test_speed_mm_s = 100.0
entropy_cells = 24
latents = 4
ceiling_max_steps = 0

[planner]
horizon_s = 6.0
knots = 60
control_intervals = 30
max_iter = 40

[model]
steps_per_data_s = 10.0
"""
ARGS = ["--scenes", "leaf", "--strategies", "random,raster", "--seeds", "2", "--budget-mm", "400"]
# what a run's result may not differ in between two executions of the same seed
VOLATILE = {"wall_s", "run_id"}


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("study-cache")


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("study-config") / "small.toml"
    path.write_text(SMALL)
    return path


def rows(out: Path) -> list[dict]:
    with (out / "results.csv").open() as f:
        return list(csv.DictReader(f))


def study(out: Path, config: Path, *extra: str, capsys) -> dict:
    code = main(["study", *ARGS, "--config", str(config), "--out", str(out), "--json", *extra])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    return json.loads(cap.out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def local_study(tmp_path_factory, config, cache):
    """The small sweep on the local pool, once for the module: (directory, summary)."""
    out = tmp_path_factory.mktemp("local") / "study"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HAPCTL_CACHE", str(cache))
        code = main(["study", *ARGS, "--config", str(config), "--out", str(out), "--workers", "2"])
    assert code == 0
    return out, json.loads((out / "summary.json").read_text())


def stable(rs: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in rs]


@pytest.mark.slow
def test_local_sweep_writes_results_and_resumes(local_study, config, cache, monkeypatch, capsys) -> None:
    monkeypatch.setenv("HAPCTL_CACHE", str(cache))
    out, s = local_study
    rs = rows(out)
    assert len(rs) == 4 and {(r["strategy"], r["seed"]) for r in rs} == {
        ("random", "1"), ("random", "2"), ("raster", "1"), ("raster", "2")}
    for r in rs:
        assert float(r["path_mm"]) == pytest.approx(400.0, rel=1e-6)  # equal path
        assert float(r["feature_mse"]) > 0 and 0 <= float(r["salience_auc"]) <= 1
        assert len(r["feature_mse_by_episode"].split()) == int(r["episodes"]) >= 1
        assert float(r["explained_features"]) < 1  # the noise floor bounds it
    assert s["default_strategy"] == "random" and s["runs"] == 4  # sim run's active is not swept
    leaf = s["scenes"]["leaf"]
    assert set(leaf["median_feature_mse"]) == {"random", "raster"} and "ratio_default_vs_raster" in leaf
    for name in ("bars_path.png", "curves_path.png", "maps_path.png", "summary.json", "results.csv"):
        assert (out / name).stat().st_size > 0, name
    # resumed: nothing is recomputed, the results are the same
    marks = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")}
    s2 = study(out, config, capsys=capsys)
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/result.json")} == marks
    assert rows(out) == rs and s2["scenes"] == s["scenes"]
    # a run whose row was lost (the study killed after the run) is read back from its store
    victim = next(out.glob("runs/*/result.json"))
    victim.unlink()
    study(out, config, capsys=capsys)
    assert stable(rows(out)) == stable(rs)


def children(pid: int) -> set[int]:
    """The processes whose parent is `pid` (Linux /proc)."""
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigterm_stops_the_workers_and_the_study_resumes(tmp_path, config, cache, capsys) -> None:
    """`kill` of a study's driver stops its workers too (they used to run on without it and
    keep their run stores locked, so the study run again failed those runs); run again, the
    study finishes every run."""
    import time

    out = tmp_path / "study"
    env = {**os.environ, "HAPCTL_CACHE": str(cache)}
    proc = subprocess.Popen([sys.executable, "-m", "hapctl.cli", "study", *ARGS, "--config", str(config),
                             "--out", str(out), "--workers", "2"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        while len(list(out.glob("runs/*/store/run.toml"))) < 2:  # both workers inside a run
            assert proc.poll() is None and time.monotonic() < deadline, "the study did not start"
            time.sleep(0.2)
        workers = children(proc.pid)
        workers |= {g for w in workers for g in children(w)}  # the runs' planner processes
        assert workers
        proc.terminate()
        assert proc.wait(timeout=60) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 30
    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(alive(p) for p in workers), "workers ran on after the study was stopped"
    assert not list(out.glob("runs/*/result.json"))  # stopped before any run finished
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HAPCTL_CACHE", str(cache))
        summary = study(out, config, capsys=capsys)
    assert summary["runs"] == 4 and not (out / "failures.txt").exists()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ray_head(cache):
    ray = Path(sys.executable).parent / "ray"
    port = free_port()
    # a head on the loopback only, for this test: without a token (Ray 2.61 asks for one unless
    # told so; a new machine has none in ~/.ray), and the driver told the same in the test below
    env = {**os.environ, "HAPCTL_CACHE": str(cache), "RAY_USAGE_STATS_ENABLED": "0",
           "RAY_AUTH_MODE": "disabled"}
    subprocess.run([str(ray), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
                    "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats"],
                   check=True, env=env, capture_output=True, timeout=180)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([str(ray), "stop", "--force"], env=env, capture_output=True, timeout=120)


@pytest.mark.slow
def test_ray_sweep_matches_the_local_one(tmp_path, local_study, config, cache, ray_head, monkeypatch,
                                        capsys) -> None:
    monkeypatch.setenv("HAPCTL_CACHE", str(cache))
    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")  # as the head was started
    local, _ = local_study
    on_ray = tmp_path / "ray"
    s = study(on_ray, config, "--executor", "ray", "--address", ray_head, capsys=capsys)
    assert s["runs"] == 4
    assert stable(rows(on_ray)) == stable(rows(local))


def test_bad_options_are_one_line(tmp_path, capsys) -> None:
    for argv, match in (
        (["--scenes", "nowhere"], "neither a built-in scene"),
        (["--protocol", "both"], "needs --budget-s"),
        (["--executor", "ray"], "needs --address"),
        (["--strategies", "random", "--default-strategy", "raster"], "not among --strategies"),
        (["--protocol", "sideways"], "path, time or both"),
    ):
        code = main(["study", "--budget-mm", "400", "--seeds", "1", "--out", str(tmp_path / "x"), *argv])
        err = capsys.readouterr().err
        assert code == 2 and match in err and "Traceback" not in err, (argv, err)


@pytest.mark.slow
def test_diagnose_a_study_and_score_it_on_a_crossed_raster(local_study, cache, monkeypatch, capsys) -> None:
    monkeypatch.setenv("HAPCTL_CACHE", str(cache))
    out, _ = local_study
    assert main(["diagnose", str(out), "--json"]) == 0
    diag = {r["arm"]: r for r in json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]}
    assert set(diag) == {"random", "raster"} and all(r["seeds"] == 2 for r in diag.values())
    assert not any(k.startswith("target_") for r in diag.values() for k in r)  # neither plans on a target
    assert diag["raster"]["plan_along_x_share"] > 0.8 > diag["random"]["plan_along_x_share"]
    assert all(r["latent_kl_nats"] >= 0 for r in diag.values())

    assert main(["diagnose", str(out), "--test-axis", "y", "--json"]) == 0
    crossed = {r["arm"]: r for r in json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]}
    # the score on the axes the runs were scored on (xy, the default), recomputed from the
    # stored model and tare, is the run's own figure
    assert all(r["largest_disagreement_with_reported"] < 1e-6 for r in crossed.values())
    fm = {(r["strategy"], r["seed"]): float(r["feature_mse"]) for r in rows(out)}
    expected = np.median([fm[("random", s)] / fm[("raster", s)] for s in ("1", "2")])
    assert crossed["raster"]["ratio_xy"] == pytest.approx(expected, rel=1e-6)  # runs score on xy
    assert crossed["random"]["ratio_xy"] is None  # the default arm against itself (NaN, null in JSON)
    assert all(r["feature_mse_y"] > 0 for r in crossed.values())
    # one run of it: its own figure is its score on both rasters joined
    run_dir = next(p.parent for p in out.glob("runs/*/result.json"))
    assert main(["diagnose", str(run_dir), "--test-axis", "y", "--json"]) == 0
    one = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"][0]
    assert one["reported_axes"] == "xy" and one["feature_mse_xy"] == pytest.approx(one["reported"], rel=1e-6)
    assert min(one["feature_mse_x"], one["feature_mse_y"]) <= one["feature_mse_xy"] <= max(one["feature_mse_x"], one["feature_mse_y"])
    # the same rasters at another speed than the run's own (100 mm/s): other data, other figures
    assert main(["diagnose", str(run_dir), "--test-speed", "50", "--json"]) == 0
    slow = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"][0]
    assert slow["test_speed_mm_s"] == 50.0 and one["test_speed_mm_s"] == 100.0
    assert slow["feature_mse_xy"] > 0 and slow["feature_mse_xy"] != pytest.approx(one["feature_mse_xy"], rel=1e-3)


@pytest.mark.slow
def test_diagnose_converged_scores_the_online_model_as_the_run_did(local_study, cache, monkeypatch, capsys) -> None:
    from hapctl.runs import load

    monkeypatch.setenv("HAPCTL_CACHE", str(cache))
    out, _ = local_study
    run_dir = next(p.parent for p in out.glob("runs/*/result.json"))
    assert main(["diagnose", str(run_dir), "--converged", "--max-steps", "400", "--json"]) == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"][0]
    assert row["feature_mse_online"] == pytest.approx(row["reported"], rel=1e-6)
    store = load(run_dir / "store")
    assert row["samples"] == sum(int(ep.samples["usable"].sum()) for ep in store.episodes)
    assert 0 < row["converged_steps"] <= 400 and row["feature_mse_converged"] > 0
    # --model trains the offline model only with the fields changed: the online figure is the run's
    wide = '{"first_width": 64, "taper": 1.0}'
    assert main(["diagnose", str(run_dir), "--converged", "--max-steps", "400", "--model", wide, "--json"]) == 0
    other = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"][0]
    assert other["feature_mse_online"] == row["feature_mse_online"] and other["samples"] == row["samples"]
    assert other["feature_mse_converged"] > 0 and other["feature_mse_converged"] != row["feature_mse_converged"]
    assert main(["diagnose", str(out), "--converged", "--max-steps", "400", "--json"]) == 0
    arms = {r["arm"]: r for r in json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]}
    assert set(arms) == {"random", "raster"} and all(r["largest_disagreement_with_reported"] < 1e-6 for r in arms.values())
    assert arms["random"]["ratio_converged"] is None and arms["raster"]["ratio_converged"] > 0
    # seed by seed too: the medians are of these, and each ratio pairs the two arms' figures by seed
    raster, random = arms["raster"], arms["random"]
    assert set(raster["feature_mse_converged_by_seed"]) == {"1", "2"} and random["ratio_converged_by_seed"] == {}
    assert raster["ratio_converged"] == pytest.approx(np.median(list(raster["ratio_converged_by_seed"].values())))
    for seed, ratio in raster["ratio_converged_by_seed"].items():
        assert ratio == pytest.approx(random["feature_mse_converged_by_seed"][seed]
                                      / raster["feature_mse_converged_by_seed"][seed], rel=1e-9)
