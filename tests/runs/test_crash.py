"""SIGKILL for real: a separate process writes a run at a real-time pace through the store API and
is killed at random moments, several times; after each kill the run must load, with only the
episodes the writer had saved (at most one more, killed between saving and reporting it), and the
raw file of the episode in progress readable with at most the last second of data missing. Each
next process resumes the run; the last one finishes it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hapctl.runs import load, read_raw

WRITER = Path(__file__).with_name("_crash_writer.py")
EPISODE_S = 2.0
MAX_LOSS_S = 1.0  # the bar: at most the last second of raw data missing


class _Child:
    def __init__(self, run_dir: Path, n_episodes: int) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(WRITER), str(run_dir), str(n_episodes), str(EPISODE_S)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def kill_after(self, delay_s: float, after_start_line: bool) -> float:
        """SIGKILL the child `delay_s` after it was spawned, or after it printed `start` (created or
        resumed the run), or when it ends first; return the kill time (monotonic clock)."""
        if after_start_line:
            deadline = time.monotonic() + 60
            while not self.lines and self.proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
        try:
            self.proc.wait(timeout=delay_s)
        except subprocess.TimeoutExpired:
            pass
        t_kill = time.monotonic()
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)
        self._thread.join(timeout=10)
        return t_kill

    def finish(self, timeout_s: float = 120) -> None:
        self.proc.wait(timeout=timeout_s)
        self._thread.join(timeout=10)
        assert self.proc.returncode == 0, self.proc.stderr.read() if self.proc.stderr else ""


LOSSES: list[float] = []  # seconds of raw data lost per mid-episode kill (printed by the tests)


def _check_after_kill(run_dir: Path, child: _Child, t_kill: float, saved: set[int]) -> str:
    """Check the run after a kill; say what was checked."""
    if not (run_dir / "run.toml").is_file():
        # killed while creating: no run directory yet (built under a hidden name, renamed last)
        assert not run_dir.exists() or not any(run_dir.iterdir())
        return "before create"
    run = load(run_dir)
    indices = [ep.index for ep in run.episodes]
    assert indices == list(range(len(indices)))
    assert saved <= set(indices), f"episodes reported saved {saved} but loaded {indices}"
    assert len(indices) <= (max(saved) + 2 if saved else 1)
    for ep in run.episodes:
        assert ep.metrics["episode"] == ep.index
        assert len(ep.checkpoint or b"") == 1 << 20
        assert ep.samples["x"].shape == (200, 57)
        assert ep.entropy is not None and ep.entropy.shape == (16, 16)
    writes = [line.split() for line in child.lines if line.startswith("w ")]
    if not writes:
        return "before the first episode"
    k = int(writes[-1][1])
    if k < len(run.episodes):
        return "between episodes"  # killed after the episode in progress was saved
    raw_file = run_dir / "raw" / f"episode_{k:03d}.mcap"
    assert raw_file.is_file()
    cols, _ = read_raw(raw_file)
    seq = cols.get("/biotac/frame", {}).get("seq", np.zeros(0, np.int64))
    np.testing.assert_array_equal(seq, np.arange(len(seq)))  # a prefix, in order, no gap
    must_have = [int(s) for ep, s, t in ((int(a), b, float(c)) for _, a, b, c in writes)
                 if ep == k and t <= t_kill - MAX_LOSS_S]
    if must_have:
        t_on_disk = float(cols["/biotac/frame"]["t_host_s"].max())
        LOSSES.append(t_kill - t_on_disk)
        assert t_kill - t_on_disk <= MAX_LOSS_S
        assert len(seq) > max(must_have), (
            f"episode {k}: {len(seq)} frames on disk, but frame {max(must_have)} was written more "
            f"than {MAX_LOSS_S} s before the kill"
        )
        return "mid-episode, raw data checked"
    return "mid-episode"


def _kill_cycles(run_dir: Path, delays: list[tuple[float, bool]], n_episodes: int) -> dict[str, int]:
    LOSSES.clear()
    saved: set[int] = set()
    stats: dict[str, int] = {"kills": 0}
    for delay, after_start_line in delays:
        child = _Child(run_dir, n_episodes)
        t_kill = child.kill_after(delay, after_start_line)
        stats["kills"] += child.proc.returncode == -signal.SIGKILL
        saved |= {int(line.split()[1]) for line in child.lines if line.startswith("saved ")}
        what = _check_after_kill(run_dir, child, t_kill, saved)
        stats[what] = stats.get(what, 0) + 1
    child = _Child(run_dir, n_episodes)
    child.finish()
    run = load(run_dir)
    assert run.complete and run.problems == []
    assert [ep.index for ep in run.episodes] == list(range(n_episodes))
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(line)["episode"] for line in lines] == list(range(n_episodes))
    for ep in run.episodes:
        info = run.raw_info(ep.index)
        assert info.closed and not info.truncated and info.counts["/biotac/frame"] > 0
    for partial in run.partial_raw:
        assert ".partial" in partial.name
        cols, _ = read_raw(partial)
        seq = cols.get("/biotac/frame", {}).get("seq", np.zeros(0, np.int64))
        np.testing.assert_array_equal(seq, np.arange(len(seq)))
    return stats


def test_sigkill_at_random_moments_then_resume(tmp_path: Path, rng: np.random.Generator) -> None:
    # the first kill well into episode 0 (so the raw-data bound is checked), two at random
    delays = [(1.6, True)] + [(float(d), True) for d in rng.uniform(0.2, 3.5, size=2)]
    stats = _kill_cycles(tmp_path / "run", delays, n_episodes=4)
    print(stats, "raw data lost at the kills (s):", [round(x, 3) for x in LOSSES])
    assert stats["kills"] == 3 and stats.get("mid-episode, raw data checked", 0) >= 1, stats


@pytest.mark.slow
def test_sigkill_many_times(tmp_path: Path) -> None:
    rng = np.random.default_rng(99)
    # most kills while writing; every fourth soon after the spawn (while resuming)
    delays = [(float(d), i % 4 != 3) for i, d in enumerate(rng.uniform(0.2, 3.5, size=12))]
    stats = _kill_cycles(tmp_path / "run", delays, n_episodes=10)
    print(stats, "raw data lost at the kills (s):", [round(x, 3) for x in LOSSES])
    assert stats["kills"] >= 10 and stats.get("mid-episode, raw data checked", 0) >= 3, stats
