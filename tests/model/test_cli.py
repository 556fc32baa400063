"""`hapctl bench model` and `hapctl model-demo` through the CLI entry point (small sizes)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from hapctl.cli import main
from hapctl.model.train import load_model


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_bench_model_json(capsys) -> None:
    code = main(["bench", "model", "--json", "--grid", "20", "--latents", "2", "--repeats", "1",
                 "--train-steps", "3", "--threads", "1"])
    out = capsys.readouterr().out
    assert code == 0
    r = _last_json(out)
    for key in ("entropy_map_ms", "grid", "latents", "train_steps_per_s", "torch_threads"):
        assert key in r
    assert r["grid"] == [20, 20] and r["latents"] == 2 and r["torch_threads"] == 1
    assert r["entropy_map_ms"] > 0 and r["train_steps_per_s"] > 0
    assert r["entropy_map_max_abs_diff_nats"] < 1e-3  # the batched pass equals the plain one
    # with a moving average of the weights, updated after every timed step
    assert main(["bench", "model", "--json", "--grid", "20", "--latents", "2", "--repeats", "1",
                 "--train-steps", "3", "--threads", "1", "--ema-decay", "0.995"]) == 0
    out = capsys.readouterr().out
    assert "ema_decay 0.995" in out and _last_json(out)["train_steps_per_s"] > 0


def test_demo_writes_png_and_checkpoint(tmp_path, capsys) -> None:
    out_dir = tmp_path / "demo"
    code = main(["model-demo", "--json", "--data-s", "2", "--grid", "24", "--out", str(out_dir)])
    out = capsys.readouterr().out
    assert code == 0
    r = _last_json(out)
    png = out_dir / "entropy_map.png"
    assert r["png"] == str(png) and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert r["samples"] == 200 and r["steps"] == 40  # 2 s at 100 Hz, 20 steps per second of data
    assert 0.0 <= r["auc"] <= 1.0
    assert "salience ROC AUC" in out
    model = load_model(r["checkpoint"])
    assert model.config.condition_encoding == r["encoding"] == "fourier"
    assert np.isfinite(r["conditional_mse"])


def test_bad_cli_input_is_one_line_exit_2(capsys) -> None:
    assert main(["model-demo", "--encoding", "cosine", "--data-s", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "condition_encoding" in err[0]
    assert main(["bench", "model", "--grid", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--grid" in err[0]
    assert main(["bench", "model", "--ema-decay", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "ema_decay" in err[0]


def test_import_hapctl_model_is_light() -> None:
    code = "import sys, hapctl.model; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
