"""The report on runs written through the store API: complete, incomplete, killed, rig-like with
metrics missing, empty; the HTML page is self-contained and holds the PNG figures it names."""

from __future__ import annotations

import base64
import json
import os
import signal
import subprocess
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from hapctl.cli import main
from hapctl.report import FIGURES, figure_episodes, make_report, trajectory
from hapctl.runs import RunStore, load
from tests.runs.conftest import CONFIG, episode_arrays, make_run, synthetic_scene, write_raw

PNG = b"\x89PNG\r\n\x1a\n"


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.external: list[str] = []
        self.rows = 0
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src") or "")
        for key in ("src", "href"):
            if a.get(key) and not str(a[key]).startswith("data:"):
                self.external.append(str(a[key]))
        if tag == "link" or tag == "script":
            self.external.append(tag)
        if tag == "tr":
            self.rows += 1

    def handle_data(self, data):
        self.text.append(data)


def _parse(page: Path) -> _Page:
    p = _Page()
    p.feed(page.read_text(encoding="utf-8"))
    return p


def test_report_of_a_ten_episode_run(tmp_path: Path, rng: np.random.Generator) -> None:
    run_dir = make_run(tmp_path / "run", rng, 10, raw=False)
    page = make_report(run_dir, tmp_path / "out")
    assert page == tmp_path / "out" / "report.html"
    parsed = _parse(page)
    assert parsed.external == []  # self-contained: nothing fetched from anywhere
    assert len(parsed.images) == len(FIGURES)
    for src, name in zip(parsed.images, FIGURES, strict=True):
        png = (tmp_path / "out" / f"{name}.png").read_bytes()
        assert png.startswith(PNG)
        assert base64.b64decode(src.removeprefix("data:image/png;base64,")) == png
    text = " ".join(parsed.text)
    assert "complete" in text and "incomplete" not in text
    assert "executed path" in text  # where the trajectories came from
    for key in ("test_recon_mse", "test_cond_mse", "salience_auc", "plan_solve_s", "duty_cycle"):
        assert key in text


def test_report_of_an_incomplete_run(tmp_path: Path, rng: np.random.Generator) -> None:
    run_dir = make_run(tmp_path / "run", rng, 2, summary=False)
    store, last = RunStore.resume(run_dir)
    writer = store.raw_writer(last + 1)
    writer.write("/gantry/status", 90.0, {"state": "Jog", "x_mm": 1.0, "y_mm": 2.0, "z_mm": 0.0, "feed_mm_min": 10.0})
    writer.flush()
    half = run_dir / "episodes" / ".tmp-002-1"
    half.mkdir()
    page = make_report(run_dir)  # while the store is still open: a live run
    store.close()
    assert page == run_dir / "report" / "report.html"
    text = " ".join(_parse(page).text)
    assert "incomplete: 2 episode(s) complete" in text
    assert "episode_002.mcap" in text and ".tmp-002-1" in text


def test_report_when_metrics_and_ground_truth_are_missing(tmp_path: Path, rng: np.random.Generator) -> None:
    """A rig-like run: no ground-truth scene, no salience, no test set, episode 0 without a target,
    no executed path and no raw data, so the trajectories come from the aligned samples."""
    store = RunStore.create(tmp_path / "run", {"run": {"strategy": "random"}}, {}, {"workspace_mm": [0, 0, 145, 145]})
    for k in range(2):
        arrays = episode_arrays(k, rng)
        arrays.pop("path")
        arrays["target"] = None
        arrays["metrics"] = {"path_mm": 1000.0, "plan_solve_s": None, "wall_s": 60.0, "n_samples": 300}
        store.save_episode(k, **arrays)
    store.close()
    run = load(tmp_path / "run")
    _, sources = figure_episodes(run, tmp_path / "e.png")
    assert sources == ["aligned samples", "aligned samples"]
    page = make_report(tmp_path / "run")
    text = " ".join(_parse(page).text)
    assert "aligned samples" in text and "random" in text


def test_report_of_a_run_without_episodes(tmp_path: Path) -> None:
    scene, meta = synthetic_scene()
    RunStore.create(tmp_path / "run", CONFIG, scene, meta).close()
    page = make_report(tmp_path / "run")
    assert len(_parse(page).images) == len(FIGURES)
    assert "incomplete: 0 episode(s) complete" in " ".join(_parse(page).text)


def test_trajectory_from_the_gantry_status_stream(tmp_path: Path, rng: np.random.Generator) -> None:
    scene, meta = synthetic_scene()
    with RunStore.create(tmp_path / "run", CONFIG, scene, meta) as store:
        write_raw(store, 0, rng, seconds=1.0)
        arrays = episode_arrays(0, rng)
        arrays.pop("path")
        store.save_episode(0, **arrays)
    run = load(tmp_path / "run")
    traj = trajectory(run, run.episodes[0])
    assert traj is not None and traj.source == "gantry status"
    np.testing.assert_allclose(traj.x_mm, 50.0 + np.arange(0, 100, 10) * 0.9)  # write_raw's status
    np.testing.assert_allclose(traj.y_mm, 60.0)


def test_report_of_a_killed_run(tmp_path: Path) -> None:
    writer = Path(__file__).with_name("_crash_writer.py")
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, str(writer), str(run_dir), "5", "0.6"], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    for line in proc.stdout:
        if line.startswith("saved 0") or time.monotonic() > deadline:
            break
    time.sleep(0.3)  # into episode 1
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    page = make_report(run_dir)
    text = " ".join(_parse(page).text)
    assert "incomplete" in text and "gantry status" in text
    assert len(load(run_dir).episodes) >= 1


def test_cli_report(tmp_path: Path, rng: np.random.Generator, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir = make_run(tmp_path / "run", rng, 2, raw=False)
    assert main(["report", str(run_dir), "--out", str(tmp_path / "r"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["html"] == str(tmp_path / "r" / "report.html") and summary["episodes"] == 2 and summary["complete"]
    assert all(Path(f).is_file() for f in summary["figures"])
    assert main(["report", str(run_dir)]) == 0
    assert capsys.readouterr().out.strip() == f"report: {run_dir / 'report' / 'report.html'}"
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {tmp_path} is not a run directory (no run.toml)"]
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err.startswith("error: run directory not found")
