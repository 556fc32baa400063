"""Where the sensor goes next: the strategies' plans, under the gantry's limits.

- `active` and `uniform` plan with opt's CasADi ergodic planner, built once in a worker process
  (IPOPT holds the GIL for a whole solve; a process keeps the drivers' threads and the trainer
  running meanwhile, and uses the second core). Each plan continues the coverage of the path
  already run (the planner's history parameter) and starts from the end state of the plan
  before it.
- `random` and `raster` are opt's baselines, planned in process (milliseconds).
"""

from __future__ import annotations

import math
import os
import pickle
import struct
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from hapctl.errors import ConfigError


@dataclass(frozen=True)
class Plan:
    """One episode's path: what the gantry is asked to follow."""

    traj: Any  # opt.trajectory.Trajectory (t, x, y, vx, vy, ax, ay)
    solve_s: float  # wall time the planner took
    iterations: int
    status: str
    metrics: dict[str, float]

    @property
    def path_mm(self) -> float:
        return float(self.traj.path_mm)

    def arrays(self) -> dict[str, np.ndarray]:
        tr = self.traj
        return {"t_s": tr.t, "x_mm": tr.x, "y_mm": tr.y, "vx_mm_s": tr.vx, "vy_mm_s": tr.vy,
                "ax_mm_s2": tr.ax, "ay_mm_s2": tr.ay}


def _cut(plan: Plan, along: np.ndarray, at: float) -> Plan:
    """The plan cut where the non-decreasing `along` (one value per sample) reaches `at`, the
    last sample interpolated on its segment."""
    tr = plan.traj
    if not along[-1] > at:
        return plan
    i = max(1, int(np.searchsorted(along, at, side="left")))  # along[i-1] < at <= along[i]
    f = (at - along[i - 1]) / max(along[i] - along[i - 1], 1e-12)
    cols = [np.append(a[:i], a[i - 1] + f * (a[i] - a[i - 1]))
            for a in (tr.t, tr.x, tr.y, tr.vx, tr.vy, tr.ax, tr.ay)]
    return Plan(type(tr)(*cols), plan.solve_s, plan.iterations, plan.status, dict(plan.metrics))


def truncate(plan: Plan, length_mm: float) -> Plan:
    """The plan cut where its path reaches `length_mm` (the last episode of a path budget), so
    that the cut path is exactly that long."""
    tr = plan.traj
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(tr.x), np.diff(tr.y)))])
    return _cut(plan, cum, length_mm)


def truncate_time(plan: Plan, duration_s: float) -> Plan:
    """The plan cut `duration_s` after its start (the last episode of a time budget)."""
    if not math.isfinite(duration_s):
        return plan
    return _cut(plan, plan.traj.t - plan.traj.t[0], duration_s)


def baseline_plan(kind: str, path_mm: float, limits: Any, start_mm: tuple[float, float],
                  rng: np.random.Generator, dt_s: float) -> Plan:
    """A random walk or a raster of `path_mm` from rest at `start_mm` under `limits`."""
    from opt.baselines import random_walk, raster

    t0 = time.perf_counter()
    if kind == "random":
        traj = random_walk(path_mm, limits, start_mm, rng, dt=dt_s)
    elif kind == "raster":
        traj = raster(path_mm, limits, start_mm, dt=dt_s)
    else:  # pragma: no cover - validated by LoopConfig
        raise ConfigError(f"not a baseline strategy: {kind!r}")
    return Plan(traj, time.perf_counter() - t0, 0, "baseline", {})


class _WorkerState:
    """The planner of a worker process and the statistics of the paths it has been told of."""

    def __init__(self, limits: Any, config: Any) -> None:
        from opt.planner import Planner

        self.planner = Planner(limits, config)
        self.history: Any = None

    def solve(self, target: np.ndarray, extent: tuple[float, float, float, float],
              start: tuple[float, float], start_velocity: tuple[float, float],
              new_history: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
              lanes_axis: str = "x") -> Plan:
        from opt.grid import TargetGrid

        for t, x, y in new_history:
            cov = self.planner.coverage(t, x, y)
            self.history = cov if self.history is None else self.history + cov
        res = self.planner.solve(TargetGrid(target, extent), start, start_velocity,
                                 history=self.history, lanes_axis=lanes_axis)
        metrics = {"kl": float(res.kl), "erg": float(res.erg), "objective": float(res.objective),
                   "solve_cpu_s": float(res.solve_cpu_s), "converged": float(res.converged)}
        return Plan(res.trajectory, float(res.solve_s), int(res.iterations), str(res.status),
                    {k: v for k, v in metrics.items() if math.isfinite(v)})


def _send(stream: Any, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _recv(stream: Any) -> Any:
    head = stream.read(8)
    if len(head) < 8:
        raise EOFError("the planner process closed its pipe")
    (n,) = struct.unpack("<Q", head)
    return pickle.loads(stream.read(n))


def worker_main() -> None:
    """The planner process: requests on stdin, plans on stdout (pickled, length-prefixed)."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # background work: on a rig host the drivers and the simulated or real devices come first
    # (a niceness raised by a user cannot be lowered again without privileges, so only +5)
    os.nice(5)
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # IPOPT and prints must not corrupt the pipe
    state: _WorkerState | None = None
    while True:
        try:
            kind, payload = _recv(inp)
        except EOFError:
            return
        try:
            if kind == "init":
                state = _WorkerState(*payload)
                _send(out, ("ok", None))
            elif kind == "solve" and state is not None:
                _send(out, ("ok", state.solve(*payload)))
            else:
                _send(out, ("error", RuntimeError(f"planner process: unexpected {kind!r}")))
        except Exception as exc:  # returned to the caller, who raises it
            _send(out, ("error", exc))


class ErgodicWorker:
    """opt's ergodic planner built once in a separate process; `submit` returns a Future[Plan].

    The process is a plain Python child running `worker_main`, talking pickle over pipes (not
    multiprocessing's spawn, which re-imports the caller's main module)."""

    def __init__(self, limits: Any, config: Any) -> None:
        # its stderr (solver chatter, a crash's traceback) goes to a file: quiet while it works,
        # quoted in the error when it dies
        self._stderr = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(
            [sys.executable, "-c", "from hapctl.loop.planning import worker_main; worker_main()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
        )
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner")
        self._sent = 0  # history paths the process has
        try:
            self._pool.submit(self._call, "init", (limits, config)).result()
        except BaseException:
            self.close()
            raise

    def _call(self, kind: str, payload: Any) -> Any:
        with self._lock:
            try:
                _send(self._proc.stdin, (kind, payload))
                status, value = _recv(self._proc.stdout)
            except (EOFError, OSError) as exc:
                raise RuntimeError(f"the planner process died ({self._proc.poll()}):\n"
                                   f"{self.stderr_tail()}") from exc
        if status == "error":
            raise value
        return value

    def submit(self, target: np.ndarray, extent: tuple[float, float, float, float],
               start: tuple[float, float], start_velocity: tuple[float, float],
               history: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
               lanes_axis: str = "x") -> Future[Plan]:
        """Plan on `target` from `start`; `history` is every path run so far (the process keeps
        their statistics and is sent only the new ones); the lawnmower guess's lanes run along
        `lanes_axis`."""
        new = list(history[self._sent:])
        self._sent = len(history)
        payload = (np.asarray(target, float), extent, start, start_velocity, new, lanes_axis)
        return self._pool.submit(self._call, "solve", payload)

    def stderr_tail(self, n_bytes: int = 4000) -> str:
        """The end of what the process wrote to stderr."""
        f = self._stderr
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - n_bytes))
        return f.read().decode("utf-8", "replace")

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self._proc.poll() is None:
            try:
                self._proc.stdin.close()  # type: ignore[union-attr]
                self._proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait()
        self._stderr.close()

    def __enter__(self) -> ErgodicWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

