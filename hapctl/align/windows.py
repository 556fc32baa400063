"""Training samples: three consecutive BioTac readings and the position at the last one.

A sample (the paper: one position and the three preceding readings) is x = the 57 normalised
values of readings i-2, i-1, i (oldest first, 19 electrodes each) and c = the aligned position at
the host time of reading i (its device stamp mapped through the fitted BioTac clock). Every
sample is kept; those whose window is suspect carry flags and are left out of training by default
(`usable`):

| flag         | bit | when                                                                 |
|--------------|-----|----------------------------------------------------------------------|
| GAP          | 1   | a sequence number is missing (not explained by a CRC drop) or a step |
|              |     | of device time is above gap_factor * tactile_period_s                |
| GLITCH       | 2   | a reading of the window jumps away from both its neighbours by more   |
|              |     | than glitch_counts on some electrode (a one-sample glitch)            |
| CRC          | 4   | a frame inside the window was lost to a bad CRC (`crc_dropped` of the |
|              |     | next frame) or kept although its CRC failed (`crc_ok` False)          |
| COVARIANCE   | 8   | the position s.d. (largest eigenvalue) is above max_position_sd_mm    |
| EXTRAPOLATED | 16  | the time lies outside the span of the camera/status measurements      |

The normalisation is a callable counts (N, 19) -> values in [0, 1] (N, 19), so that the rig's tare
class, a fixed range or anything else can be used.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from hapctl.align import streams
from hapctl.align.clocks import ClockEstimates
from hapctl.align.config import AlignConfig
from hapctl.devices import COUNTS_MAX, N_ELECTRODES
from hapctl.errors import DataError

GAP = 1
GLITCH = 2
CRC = 4
COVARIANCE = 8
EXTRAPOLATED = 16
FLAG_NAMES = {GAP: "gap", GLITCH: "glitch", CRC: "crc", COVARIANCE: "covariance",
              EXTRAPOLATED: "extrapolated"}
ALL_FLAGS = GAP | GLITCH | CRC | COVARIANCE | EXTRAPOLATED
READINGS = 3


class PositionEstimator(Protocol):
    def position_at(self, t_host_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class Samples:
    """Training samples as numpy arrays (N rows)."""

    x: np.ndarray  # (N, 57) normalised readings i-2, i-1, i
    c: np.ndarray  # (N, 2) position at reading i (mm, scene frame)
    cov: np.ndarray  # (N, 2, 2) its covariance (mm^2)
    t_host_s: np.ndarray  # (N,) host time of reading i
    seq: np.ndarray  # (N,) sequence number of reading i
    flags: np.ndarray  # (N,) bit field, see FLAG_NAMES
    usable: np.ndarray  # (N,) bool: no excluded flag set
    v: np.ndarray | None = None  # (N, 2) velocity over reading i (mm/s), from the same estimate

    def __len__(self) -> int:
        return len(self.t_host_s)

    def training(self, motion: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(x, c) of the usable samples; with `motion`, c holds the velocity after the position
        (x_mm, y_mm, vx_mm_s, vy_mm_s)."""
        if motion:
            if self.v is None:
                raise DataError("these samples carry no velocity")
            return self.x[self.usable], np.column_stack([self.c, self.v])[self.usable]
        return self.x[self.usable], self.c[self.usable]

    def flag_counts(self) -> dict[str, int]:
        return {name: int(np.count_nonzero(self.flags & bit)) for bit, name in FLAG_NAMES.items()}

    @staticmethod
    def flag_names(flags: int) -> list[str]:
        return [name for bit, name in FLAG_NAMES.items() if flags & bit]


def range_normaliser(lo_counts: float = 0.0, hi_counts: float = COUNTS_MAX
                     ) -> Callable[[np.ndarray], np.ndarray]:
    """A normalisation by a fixed range of counts, clipped to [0, 1]."""
    if not hi_counts > lo_counts:
        raise DataError(f"normalisation range is empty: {lo_counts}..{hi_counts}")

    def normalise(counts: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(counts, dtype=float) - lo_counts) / (hi_counts - lo_counts),
                       0.0, 1.0)

    return normalise


def glitch_readings(counts: np.ndarray, seq: np.ndarray, threshold: float) -> np.ndarray:
    """(N,) bool: readings that jump away from both their (consecutive) neighbours by more than
    `threshold` counts in the same direction on some electrode. End readings and readings next
    to a missing frame are not judged."""
    n = len(counts)
    out = np.zeros(n, dtype=bool)
    if n < 3:
        return out
    c = counts.astype(float)
    up = c[1:-1] - c[:-2]
    down = c[1:-1] - c[2:]
    spike = (np.abs(up) > threshold) & (np.abs(down) > threshold) & (np.sign(up) == np.sign(down))
    consecutive = (seq[1:-1] - seq[:-2] == 1) & (seq[2:] - seq[1:-1] == 1)
    out[1:-1] = spike.any(axis=1) & consecutive
    return out


def make_windows(frames: Iterable[Any] | streams.TactileColumns, estimator: PositionEstimator,
                 clocks: ClockEstimates, normalise: Callable[[np.ndarray], np.ndarray],
                 config: AlignConfig | None = None, exclude: int = ALL_FLAGS) -> Samples:
    """Turn BioTac frames into training samples with aligned positions and flags.

    `estimator` is anything with `position_at` (a Track from `smooth`, or an `Aligner`);
    `exclude` is the set of flags that make a sample unusable for training (default: all)."""
    cfg = config or AlignConfig()
    tac = frames if isinstance(frames, streams.TactileColumns) \
        else streams.tactile_columns(frames, cfg.clock_jump_s)
    n = len(tac)
    if n < READINGS:
        raise DataError(f"need at least {READINGS} tactile frames for a window, got {n}")
    t_host = clocks.tactile_to_host(tac.t_device_s)
    values = np.asarray(normalise(tac.counts))
    if values.shape != (n, N_ELECTRODES):
        raise DataError(f"normalise returned shape {values.shape}, expected ({n}, 19)")
    if not np.all(np.isfinite(values)):
        raise DataError("normalise returned NaN or infinite values")
    if values.min() < -1e-9 or values.max() > 1 + 1e-9:
        raise DataError(f"normalise returned values outside [0, 1] "
                        f"({values.min():.3g}..{values.max():.3g})")
    last = np.arange(READINGS - 1, n, cfg.window_stride)
    idx = last[:, None] + np.arange(-(READINGS - 1), 1)[None, :]  # (N, 3), oldest first
    x = values[idx].reshape(len(last), READINGS * N_ELECTRODES)

    flags = np.zeros(len(last), dtype=np.int64)
    # steps inside the window: between idx[:, j] and idx[:, j+1]
    a, b = idx[:, :-1], idx[:, 1:]
    missing = tac.seq[b] - tac.seq[a] - 1
    crc = tac.crc_dropped[b]
    slow = (tac.t_device_s[b] - tac.t_device_s[a]) > cfg.gap_factor * cfg.tactile_period_s
    flags[np.any((missing > crc) | ((missing == 0) & slow), axis=1)] |= GAP
    flags[np.any(crc > 0, axis=1) | np.any(tac.crc_bad[idx], axis=1)] |= CRC
    glitch = glitch_readings(tac.counts, tac.seq, cfg.glitch_counts)
    flags[np.any(glitch[idx], axis=1)] |= GLITCH

    t = t_host[last]
    c, cov = estimator.position_at(t)
    c = np.asarray(c, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if c.shape != (len(t), 2) or cov.shape != (len(t), 2, 2):
        raise DataError("the estimator returned positions of the wrong shape")
    # the velocity over the last reading, as the test passes measure it (one period back)
    period = cfg.tactile_period_s
    c_before = np.asarray(estimator.position_at(t - period)[0], dtype=float)
    v = (c - c_before) / period
    sd = np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))
    flags[~(sd <= cfg.max_position_sd_mm)] |= COVARIANCE
    span = getattr(estimator, "span_s", None)
    if span is not None and all(math.isfinite(s) for s in span):
        flags[(t < span[0]) | (t > span[1])] |= EXTRAPOLATED
    usable = (flags & exclude) == 0
    return Samples(x=x, c=c, cov=cov, t_host_s=t, seq=tac.seq[last].copy(), flags=flags,
                   usable=usable, v=v)
