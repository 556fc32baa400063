"""Running a study's runs: one lockstep simulation each, on a local process pool or as Ray tasks.

`run_task` is the unit of work: plain data in (the run's key, the base config, where its run
store goes), plain data out (the result row, the final entropy map and the scene's feature
map), so the same function serves a local worker process and a Ray worker on another machine.
The study's driver writes what comes back into its own directory; a run is finished when its
`result.json` is there, and a run interrupted half way continues from its last episode.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import ConfigError, HapctlError

RESULT = "result.json"
ENTROPY = "entropy.npy"
FEATURES = "features.npy"


@dataclass(frozen=True)
class Task:
    run_id: str
    scene: str
    strategy: str
    arm: str
    overrides: tuple[tuple[str, Any], ...]
    seed: int
    protocol: str
    budget: float
    loop: dict[str, Any]  # the [loop] fields the run sets (strategy, seed, budget)
    base_config: dict[str, Any]
    store_dir: str  # the run store, on the machine that runs the task


def run_task(task: Task) -> dict[str, Any]:
    """One run through the loop in lockstep simulation; returns its row and maps."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)  # one run per core: a pool of runs, not a pool of threads

    from dataclasses import replace

    from hapctl.loop.run import run_sim
    from hapctl.runs import load
    from hapctl.study.spec import config_with

    cfg = config_with(task.base_config, task.overrides)
    cfg = replace(cfg, loop=replace(cfg.loop, **task.loop))
    store = Path(task.store_dir)
    t0 = time.perf_counter()
    summary = None
    if (store / "run.toml").is_file():
        try:
            done = load(store)
            # finished (the study stopped before writing its row), or continued from its last
            # whole episode
            summary = (dict(done.summary) if done.complete and done.summary
                       else run_sim(task.scene, cfg, store, resume=True, quiet=True))
        except HapctlError:  # not resumable (e.g. killed before its first episode): afresh
            summary = None
    if summary is None:
        summary = run_sim(task.scene, cfg, store, overwrite=True, quiet=True)
    wall = time.perf_counter() - t0
    run = load(store)
    last = run.episodes[-1] if run.episodes else None
    meta = run.scene_meta
    row = result_row(task, summary, wall)
    row["entropy_extent_mm"] = list(last.grid_extent_mm or ()) if last is not None else None
    feats = run.scene.get("features")
    if feats is not None:  # scene grids start at the scene frame's origin (docs/run-format.md)
        cell = float(meta.get("cell_mm", 1.0))
        row["features_extent_mm"] = [0.0, 0.0, cell * feats.shape[1], cell * feats.shape[0]]
    return {"row": row, "entropy": last.entropy if last is not None else None,
            "features": feats}


def result_row(task: Task, s: dict[str, Any], wall_s: float) -> dict[str, Any]:
    """The CSV row of a run from its summary."""
    return {
        "run_id": task.run_id, "scene": s.get("scene", task.scene), "strategy": task.strategy,
        "arm": task.arm, "seed": task.seed, "protocol": task.protocol,
        "budget_mm": task.budget if task.protocol == "path" else None,
        "budget_s": task.budget if task.protocol == "time" else None,
        "test_mse": s.get("test_mse"), "feature_mse": s.get("test_cond_mse_features"),
        "explained": s.get("explained"), "explained_features": s.get("explained_features"),
        "salience_auc": s.get("salience_auc"), "path_mm": s.get("path_mm"),
        "time_s": (s.get("time_s_by_episode") or [None])[-1],
        "mean_speed_mm_s": s.get("mean_speed_mm_s"), "episodes": s.get("episodes"),
        "wall_s": wall_s,
        "test_mse_by_episode": s.get("test_mse_by_episode") or [],
        "feature_mse_by_episode": s.get("feature_mse_by_episode") or [],
        "path_mm_by_episode": s.get("path_mm_by_episode") or [],
        "time_s_by_episode": s.get("time_s_by_episode") or [],
        "references": s.get("references"),  # the scene's levels for this seed (or None)
    }


def save_result(run_dir: Path, result: dict[str, Any]) -> None:
    """What a task returned, written into the study's own directory (the result last: it marks
    the run finished)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    for name, key in ((ENTROPY, "entropy"), (FEATURES, "features")):
        if result.get(key) is not None:
            np.save(run_dir / name, np.asarray(result[key]))
    tmp = run_dir / (RESULT + ".tmp")
    tmp.write_text(json.dumps(_jsonable(result["row"]), indent=1))
    os.replace(tmp, run_dir / RESULT)


def load_result(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / RESULT
    return json.loads(path.read_text()) if path.exists() else None


class LocalExecutor:
    """A pool of worker processes on this machine (spawned: no state shared with the caller)."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        import multiprocessing as mp

        self.workers = workers or os.cpu_count() or 1
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))

    def map_unordered(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any] | BaseException]]:
        """Yield (task, result or exception) as runs finish; at most `workers` run at once."""
        pending = list(tasks)
        running: dict[Future[Any], Task] = {}
        while pending or running:
            while pending and len(running) < self.workers:
                t = pending.pop(0)
                running[self._pool.submit(run_task, t)] = t
                self.on_start(t)
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for fut in done:
                t = running.pop(fut)
                exc = fut.exception()
                yield t, (exc if exc is not None else fut.result())

    def on_start(self, task: Task) -> None:  # replaced by the study's progress display
        pass

    def close(self, stop_running: bool = False) -> None:
        """Shut the pool down; with `stop_running`, terminate the workers' runs first (the
        study was interrupted) instead of waiting for them."""
        if stop_running:
            # ProcessPoolExecutor has no public way to stop running work before Python 3.14
            for proc in list(getattr(self._pool, "_processes", {}).values()):
                if proc.is_alive():
                    proc.terminate()
        self._pool.shutdown(wait=not stop_running, cancel_futures=True)


class RayExecutor:
    """Each run a Ray task on a running cluster (`address`: "auto" or host:port)."""

    name = "ray"

    def __init__(self, address: str, workers: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray needs Ray: pip install 'hapctl[cluster]'") from None
        self._ray = ray
        try:
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False,
                     include_dashboard=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"--address {address}: cannot connect to a Ray cluster: {exc}") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers or max(cpus, 1)
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_task)
        self._running: dict[Any, Task] = {}

    def map_unordered(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any] | BaseException]]:
        ray = self._ray
        pending = list(tasks)
        running = self._running = {}  # what close(stop_running=True) cancels
        while pending or running:
            while pending and len(running) < self.workers:
                t = pending.pop(0)
                running[self._remote.remote(t)] = t
                self.on_start(t)
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                t = running.pop(ref)
                try:
                    yield t, ray.get(ref)
                except Exception as exc:  # the task's own error, re-raised by Ray
                    yield t, getattr(exc, "cause", None) or exc

    def on_start(self, task: Task) -> None:
        pass

    def close(self, stop_running: bool = False) -> None:
        """Disconnect from the cluster; with `stop_running`, cancel the tasks still running."""
        if stop_running:
            for ref in list(self._running):
                self._ray.cancel(ref, force=True)
        self._ray.shutdown()


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and v != v:
        return None
    return v
