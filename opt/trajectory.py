"""A time-parameterised 2-D trajectory: what the planner and the baselines return."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CSV_HEADER = ("t_s", "x_mm", "y_mm", "vx_mm_s", "vy_mm_s")


@dataclass(frozen=True)
class Trajectory:
    """Samples of a trajectory (all arrays of the same length): times t (s), positions x, y (mm),
    velocities vx, vy (mm/s) and accelerations ax, ay (mm/s^2) at those times."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ax: np.ndarray
    ay: np.ndarray

    def __post_init__(self) -> None:
        n = None
        for name in ("t", "x", "y", "vx", "vy", "ax", "ay"):
            a = np.ravel(np.asarray(getattr(self, name), dtype=float)).copy()
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            if n is None:
                n = a.size
            elif a.size != n:
                raise ValueError(f"trajectory field {name} has {a.size} samples, expected {n}")

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def path_mm(self) -> float:
        """Length of the polyline through the samples (mm)."""
        return float(np.sum(np.hypot(np.diff(self.x), np.diff(self.y))))

    def end_state(self) -> tuple[float, float, float, float]:
        """(x, y, vx, vy) at the last sample: the start state of the next plan."""
        return (float(self.x[-1]), float(self.y[-1]), float(self.vx[-1]), float(self.vy[-1]))

    def write_csv(self, path: str | Path) -> None:
        """Write ``t_s,x_mm,y_mm,vx_mm_s,vy_mm_s`` rows (the benchmark yardstick reads t, x, y)."""
        with Path(path).open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_HEADER)
            for row in zip(self.t, self.x, self.y, self.vx, self.vy, strict=True):
                w.writerow([f"{v:.6f}" for v in row])


def read_csv(path: str | Path) -> Trajectory:
    """Read a trajectory CSV with at least ``t_s,x_mm,y_mm`` (velocities by finite differences
    when absent; accelerations always by finite differences)."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no rows")
    try:
        t = np.array([float(r["t_s"]) for r in rows])
        x = np.array([float(r["x_mm"]) for r in rows])
        y = np.array([float(r["y_mm"]) for r in rows])
    except KeyError as exc:
        raise ValueError(f"{path}: missing column {exc}") from exc
    if "vx_mm_s" in rows[0] and "vy_mm_s" in rows[0]:
        vx = np.array([float(r["vx_mm_s"]) for r in rows])
        vy = np.array([float(r["vy_mm_s"]) for r in rows])
    else:
        vx, vy = np.gradient(x, t), np.gradient(y, t)
    return Trajectory(t, x, y, vx, vy, np.gradient(vx, t), np.gradient(vy, t))
