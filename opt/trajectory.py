"""A time-parameterised 2-D trajectory: what the planner and the baselines return."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opt.errors import TrajectoryFileError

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
    """Read a trajectory CSV with at least ``t_s,x_mm,y_mm`` (as `write_csv` and `hapctl plan`
    write it; `#` lines are comments). Velocities by finite differences when absent,
    accelerations always. TrajectoryFileError names the file and line: missing, unreadable,
    empty, a missing column, a non-number, NaN/inf, fewer than two rows, times not increasing."""
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise TrajectoryFileError(f"trajectory file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryFileError(f"{p}: cannot read: {exc}") from None
    numbered = [(k, r) for k, r in enumerate(rows, start=1) if r and not r[0].lstrip().startswith("#")]
    if not numbered:
        raise TrajectoryFileError(f"{p}: empty file")
    header = [h.strip() for h in numbered[0][1]]
    missing = [c for c in CSV_HEADER[:3] if c not in header]
    if missing:
        raise TrajectoryFileError(f"{p}: header lacks column(s) {', '.join(missing)} (got {','.join(header)})")
    cols = [c for c in CSV_HEADER if c in header]
    if len(cols) == 4:  # one velocity without the other: differences for both
        cols = cols[:3]
    idx = [header.index(c) for c in cols]
    data = []
    for k, r in numbered[1:]:
        try:
            vals = [float(r[i]) for i in idx]
        except (ValueError, IndexError):
            raise TrajectoryFileError(f"{p}: line {k}: expected numbers in {','.join(cols)}") from None
        if not all(math.isfinite(v) for v in vals):
            raise TrajectoryFileError(f"{p}: line {k}: NaN or infinite value")
        data.append(vals)
    if len(data) < 2:
        raise TrajectoryFileError(f"{p}: a trajectory needs at least two rows")
    a = np.array(data)
    t, x, y = a[:, 0], a[:, 1], a[:, 2]
    dt = np.diff(t)
    if not np.all(dt > 0):
        k = numbered[int(np.argmax(~(dt > 0))) + 2][0]
        raise TrajectoryFileError(f"{p}: line {k}: t_s does not increase")
    if a.shape[1] == 5:
        vx, vy = a[:, 3], a[:, 4]
    else:
        vx, vy = np.gradient(x, t), np.gradient(y, t)
    return Trajectory(t, x, y, vx, vy, np.gradient(vx, t), np.gradient(vy, t))
