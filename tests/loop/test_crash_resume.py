"""A run killed with SIGKILL mid-episode loads, and --resume finishes it within the budget."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hapctl.runs import load


@pytest.mark.slow
def test_sigkill_mid_episode_then_resume(small_config, tmp_path: Path) -> None:
    cfg = small_config("active", 1600.0, seed=1)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hapctl.cli", "sim", "run", "--scene", "leaf", "--config",
           str(cfg), "--out", str(out), "--no-report", "--json"]
    env = dict(os.environ)
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    metrics = out / "metrics.jsonl"
    deadline = time.monotonic() + 240
    try:  # wait for the first completed episode, then a little into the next one
        while time.monotonic() < deadline and proc.poll() is None:
            if metrics.exists() and metrics.read_text().strip():
                break
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    run = load(out)
    assert not run.complete
    done = len(run.episodes)
    assert done >= 1 and run.last_complete_episode == done - 1
    spent = run.episodes[-1].metrics["cum_path_mm"]
    assert spent < 1600.0

    res = subprocess.run([*cmd, "--resume"], env=env, capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    run = load(out)
    assert run.complete
    assert len(run.episodes) > done
    assert summary["path_mm"] == pytest.approx(1600.0, rel=1e-3)
    assert [e.metrics["episode"] for e in run.episodes] == list(range(len(run.episodes)))
