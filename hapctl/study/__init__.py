"""Studies: scenes x strategies x seeds through the loop in lockstep simulation, on this
machine's cores or on a Ray cluster, turned into a table with intervals and figures.

    spec = StudySpec(scenes=("leaf",), strategies=("active", "random"), seeds=(1, 2, 3),
                     budget_mm=6000)
    summary = run_study(spec, "studies/leaf")

The study directory holds `runs/<run_id>/` (each run's store, its `result.json` row and its
final entropy map), `results.csv` (one row per finished run, every run the directory holds),
`summary.json` (`hapctl.study.stats.summarise`, by protocol) and the figures. A finished run is
never recomputed, and an interrupted study resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import csv
import json
import shlex
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hapctl.errors import ConfigError, HapctlError
from hapctl.study.spec import Arm, RunKey, StudySpec, parse_scenes, parse_seeds, parse_vary

__all__ = ["Arm", "RunKey", "StudyError", "StudySpec", "load_rows", "parse_scenes",
           "parse_seeds", "parse_vary", "run_study", "write_outputs"]

CSV_COLUMNS = ("scene", "strategy", "arm", "seed", "protocol", "budget_mm", "budget_s",
               "test_mse", "feature_mse", "explained", "explained_features", "salience_auc",
               "path_mm", "time_s", "mean_speed_mm_s", "episodes", "wall_s",
               "test_mse_by_episode", "feature_mse_by_episode", "path_mm_by_episode",
               "time_s_by_episode", "run_id")


class StudyError(HapctlError, RuntimeError):
    """Some runs of a study failed (the others are kept; run the study again to retry them)."""


def run_study(spec: StudySpec, out: str | Path, *, executor: str = "local",
              address: str | None = None, workers: int | None = None,
              command: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Run every run of `spec` not yet finished in `out`, then write the outputs; returns the
    summary (summary.json)."""
    from hapctl.study.execute import LocalExecutor, RayExecutor, Task, load_result, save_result

    t0 = time.perf_counter()
    out = Path(out)
    runs_dir = out / "runs"
    try:
        runs_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot create the study directory: {exc.strerror or exc}") from None
    command = command or " ".join(shlex.quote(a) for a in ["hapctl", *sys.argv[1:]])
    _record_command(out, command)

    tasks, done = [], 0
    for key in spec.keys():
        rid = key.run_id(spec.base_config)
        if load_result(runs_dir / rid) is not None:
            done += 1
            continue
        tasks.append(Task(rid, key.scene, key.arm.strategy, key.arm.name, key.arm.overrides,
                          key.seed, key.protocol, key.budget, key.loop_overrides(),
                          spec.base_config, str((runs_dir / rid / "store").absolute())))
    failures: list[str] = []
    if tasks:
        if executor == "local":
            ex: Any = LocalExecutor(workers)
        elif executor == "ray":
            if not address:
                raise ConfigError("--executor ray needs --address (auto, or the head's host:port)")
            ex = RayExecutor(address, workers)
        else:
            raise ConfigError(f"--executor must be local or ray, got {executor!r}")
        display = StudyProgress(total=done + len(tasks), done=done, workers=ex.workers,
                                enabled=progress)
        ex.on_start = display.started
        stopped = True
        try:
            with display, sigterm_as_interrupt():
                for task, result in ex.map_unordered(tasks):
                    if isinstance(result, BaseException):
                        failures.append(f"{task.run_id}: {type(result).__name__}: {result}")
                        display.finished(task, None)
                    else:
                        save_result(runs_dir / task.run_id, result)
                        display.finished(task, float(result["row"]["wall_s"]))
            stopped = False
        finally:
            # interrupted: the workers stop too (their runs resume from their last whole
            # episode when the study is run again), instead of running on without a driver
            # and holding their run stores' locks
            ex.close(stop_running=stopped)
    summary = write_outputs(out, spec.default_arm, command=command, wall_s=time.perf_counter() - t0)
    (out / "failures.txt").unlink(missing_ok=True)
    if failures:
        (out / "failures.txt").write_text("\n".join(failures) + "\n")
        raise StudyError(f"{len(failures)} of {done + len(tasks)} runs failed (kept the rest; "
                         f"see {out / 'failures.txt'}); first: {failures[0]}")
    return summary


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (a scheduler, `timeout`, `kill`) stops the study as Ctrl-C does: a
    KeyboardInterrupt in the main thread. Elsewhere (a study run from a thread) nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def load_rows(out: str | Path) -> list[dict[str, Any]]:
    """The rows of every finished run in a study directory, in a stable order."""
    from hapctl.study.execute import load_result

    rows = []
    for d in sorted((Path(out) / "runs").glob("*/")):
        row = load_result(d)
        if row is not None:
            rows.append(row)
    rows.sort(key=lambda r: (r["protocol"], r["scene"], r["arm"], r["seed"]))
    return rows


def write_outputs(out: str | Path, default_arm: str, *, command: str, wall_s: float) -> dict[str, Any]:
    """results.csv, summary.json and the figures from every finished run in `out`."""
    from hapctl.study import figures
    from hapctl.study.stats import summarise

    out = Path(out)
    rows = load_rows(out)
    with (out / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (" ".join(_num(x) for x in v) if isinstance(v, list) else _num(v))
                        for k, v in r.items() if k in CSV_COLUMNS})
    by_protocol = summarise(rows, default_arm)
    study = json.loads((out / "study.json").read_text()) if (out / "study.json").exists() else {}
    primary = "path" if "path" in by_protocol else next(iter(by_protocol), None)
    summary = {
        "command": command, "commands": study.get("commands", [command]), "wall_s": wall_s,
        "run_wall_s_total": float(sum(r["wall_s"] for r in rows)),
        "default_strategy": default_arm, "runs": len(rows), "primary_protocol": primary,
        "scenes": by_protocol.get(primary, {}) if primary else {},
        "protocols": by_protocol,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    run_dirs = {r["run_id"]: out / "runs" / r["run_id"] for r in rows}
    for protocol, scenes in by_protocol.items():
        prs = [r for r in rows if r["protocol"] == protocol]
        budget = {r.get("budget_mm") or r.get("budget_s") for r in prs}
        unit = "mm" if protocol == "path" else "s"
        label = ", ".join(f"{b:g} {unit}" for b in sorted(b for b in budget if b))
        figures.bar_chart(scenes, default_arm, out / f"bars_{protocol}.png",
                          f"median feature-cell MSE, equal {protocol} ({label}); bars: 95 % bootstrap CI")
        figures.curves(prs, default_arm, out / f"curves_{protocol}.png", protocol)
        figures.maps(prs, run_dirs, default_arm, out / f"maps_{protocol}.png")
    return summary


def _record_command(out: Path, command: str) -> None:
    path = out / "study.json"
    study = json.loads(path.read_text()) if path.exists() else {}
    cmds = study.setdefault("commands", [])
    if command not in cmds:
        cmds.append(command)
    path.write_text(json.dumps(study, indent=1))


def _num(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


class StudyProgress:
    """Runs done, running and left with the time left: a live line on a terminal, one log
    line per finished run elsewhere (stderr, so stdout keeps the JSON summary)."""

    def __init__(self, total: int, done: int, workers: int, enabled: bool = True) -> None:
        self.total, self.done, self.workers, self.enabled = total, done, workers, enabled
        self.skipped = done
        self.running: dict[str, float] = {}
        self.walls: list[float] = []
        self.failed = 0
        self.t0 = time.monotonic()
        self._live: Any = None

    def __enter__(self) -> StudyProgress:
        if self.enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.live import Live

            self._live = Live(self.line(), console=Console(file=sys.stderr), refresh_per_second=2)
            self._live.__enter__()
        elif self.enabled:
            print(self.line(), file=sys.stderr, flush=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.update(self.line())
            self._live.__exit__(None, None, None)

    def started(self, task: Any) -> None:
        self.running[task.run_id] = time.monotonic()
        self._refresh()

    def finished(self, task: Any, wall_s: float | None) -> None:
        self.running.pop(task.run_id, None)
        self.done += 1
        if wall_s is None:
            self.failed += 1
        else:
            self.walls.append(wall_s)
        if self._live is None and self.enabled:
            status = "failed" if wall_s is None else f"{wall_s:.0f} s"
            print(f"{self.line()}  [{task.arm} {task.scene} seed {task.seed} {task.protocol}: {status}]",
                  file=sys.stderr, flush=True)
        self._refresh()

    def eta_s(self) -> float | None:
        """Time left: the mean wall time of the runs finished here, over the workers."""
        if not self.walls:
            return None
        left = self.total - self.done
        return sum(self.walls) / len(self.walls) * left / max(self.workers, 1)

    def line(self) -> str:
        eta = self.eta_s()
        left = self.total - self.done - len(self.running)
        text = (f"study: {self.done}/{self.total} done ({self.skipped} already), "
                f"{len(self.running)} running, {left} left")
        if self.failed:
            text += f", {self.failed} failed"
        if eta is not None:
            text += f", about {eta / 60:.0f} min left"
        return text

    def _refresh(self) -> None:
        if self._live is not None:
            self._live.update(self.line())
