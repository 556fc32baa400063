"""`hapctl plan` and `hapctl bench plan` through the CLI entry point: outputs and bad input."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from hapctl.cli import main


@pytest.fixture
def target_npy(tmp_path):
    n = 40
    c = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(c, c)
    v = 0.05 + np.exp(-((X - 0.3) ** 2 + (Y - 0.7) ** 2) / 0.02)
    p = tmp_path / "target.npy"
    np.save(p, v)
    return p


def _summary(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_plan_ergodic_writes_csv_plot_and_json(tmp_path, target_npy, capsys) -> None:
    out, png = tmp_path / "traj.csv", tmp_path / "plan.png"
    rc = main(["plan", "--target", str(target_npy), "--out", str(out), "--horizon-s", "6",
               "--knots", "60", "--start", "30,100", "--plot", str(png), "--json"])
    assert rc == 0
    s = _summary(capsys)
    for key in ("solve_s", "iterations", "status", "path_mm", "max_axis_speed", "max_axis_acc",
                "kl_sigma5", "erg_K10", "erg_K20"):
        assert key in s
    assert s["max_axis_speed"] <= 120 * 1.01 and s["max_axis_acc"] <= 500 * 1.01
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "x_mm", "y_mm", "vx_mm_s", "vy_mm_s"]
    assert len(rows) == 62
    assert float(rows[1][1]) == pytest.approx(30.0) and float(rows[1][2]) == pytest.approx(100.0)
    assert png.stat().st_size > 1000


@pytest.mark.parametrize("strategy", ["random", "raster"])
def test_plan_baselines_with_path_length(tmp_path, target_npy, capsys, strategy: str) -> None:
    out = tmp_path / "b.csv"
    rc = main(["plan", "--target", str(target_npy), "--out", str(out), "--strategy", strategy,
               "--path-mm", "800", "--workspace", "10,20,100,120", "--vmax", "90", "--amax", "300",
               "--json"])
    assert rc == 0
    s = _summary(capsys)
    assert s["path_mm"] == pytest.approx(800, rel=0.01)
    assert s["max_axis_speed"] <= 90 * 1.01 and s["max_axis_acc"] <= 300 * 1.01
    assert s["out_of_bounds"] == 0


def test_plan_reads_a_greyscale_png(tmp_path, capsys) -> None:
    import matplotlib.image as mpimg

    img = np.zeros((30, 30))
    img[:10, :] = 1.0  # the top rows of the image are the largest y
    png = tmp_path / "t.png"
    mpimg.imsave(png, img, cmap="gray", vmin=0, vmax=1)
    from hapctl.cli.plan import load_target_file

    v = load_target_file(png)
    assert v.shape == (30, 30)
    assert v[-1].mean() > 0.9 and v[0].mean() < 0.1
    rc = main(["plan", "--target", str(png), "--out", str(tmp_path / "x.csv"), "--strategy", "raster",
               "--path-mm", "300"])
    assert rc == 0


def _bad(tmp_path, capsys, args: list[str], word: str) -> None:
    rc = main(["plan", "--out", str(tmp_path / "x.csv"), *args])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("error:") and word in err, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_bad_input_is_one_clear_error(tmp_path, target_npy, capsys) -> None:
    t = ["--target", str(target_npy)]
    for name, values, word in (("nan", np.full((5, 5), np.nan), "NaN"), ("neg", -np.ones((5, 5)), "negative"),
                               ("zero", np.zeros((5, 5)), "all cells are zero")):
        p = tmp_path / f"{name}.npy"
        np.save(p, values)
        _bad(tmp_path, capsys, ["--target", str(p)], word)
    _bad(tmp_path, capsys, ["--target", str(tmp_path / "missing.npy")], "no such file")
    _bad(tmp_path, capsys, [*t, "--start", "200,10"], "outside the workspace")
    _bad(tmp_path, capsys, [*t, "--start", "5,5", "--workspace", "10,10,100,100"], "outside the workspace")
    _bad(tmp_path, capsys, [*t, "--vmax", "0"], "--vmax")
    _bad(tmp_path, capsys, [*t, "--amax", "-5"], "--amax")
    _bad(tmp_path, capsys, [*t, "--workspace", "10,10,5,50"], "workspace")
    _bad(tmp_path, capsys, [*t, "--workspace", "1,2,3"], "--workspace")
    _bad(tmp_path, capsys, [*t, "--strategy", "raster"], "--path-mm")
    _bad(tmp_path, capsys, [*t, "--strategy", "zigzag"], "--strategy")
    _bad(tmp_path, capsys, [*t, "--metric", "l2"], "--metric")
    _bad(tmp_path, capsys, [*t, "--horizon-s", "-1"], "--horizon-s")


@pytest.mark.slow
def test_bench_plan_json(test_data, tmp_path, capsys) -> None:
    rc = main(["bench", "plan", "--target", "ring", "--targets", str(test_data / "bench"), "--repeats", "1",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    s = _summary(capsys)
    ring = s["targets"]["ring"]
    for key in ("solve_s", "iterations", "kl_sigma5", "erg_K20", "random_walk", "raster", "checks"):
        assert key in ring
    assert ring["checks"]["limits"] and ring["checks"]["beats_random"] and ring["checks"]["beats_raster"]
    assert ring["checks"]["kl_vs_reference"] and ring["checks"]["erg_vs_reference"]
    assert (tmp_path / "plan_ring.csv").exists()
