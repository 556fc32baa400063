"""The loop's normalisation of BioTac counts (`Tare`): a per-electrode baseline and range, pure
numpy. It belongs to the loop, not to a driver: the simulated loop uses it without `rig`."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wire.bridge import COUNTS_MAX, N_ELECTRODES


@dataclass
class Tare:
    """Per-electrode baseline and range: x = (counts - lo) / (hi - lo), clipped to [0, 1].

    `baseline` is the rest value (median of a capture at rest); `lo`/`hi` the range scaled to
    [0, 1]. Values outside it are clipped and counted per electrode (`clipped_low/high`).
    Contact lowers BioTac electrode impedance counts, so `from_rest` puts rest near the top of
    the range and `span_counts` below it."""

    baseline: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    noise: np.ndarray
    created_unix_s: float = 0.0
    clipped_low: np.ndarray = field(default_factory=lambda: np.zeros(N_ELECTRODES, np.int64))
    clipped_high: np.ndarray = field(default_factory=lambda: np.zeros(N_ELECTRODES, np.int64))
    n_samples: int = 0

    def __post_init__(self) -> None:
        for name in ("baseline", "lo", "hi", "noise"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (N_ELECTRODES,) or not np.all(np.isfinite(v)):
                raise ValueError(f"Tare.{name} must be {N_ELECTRODES} finite numbers")
            setattr(self, name, v)
        if not np.all(self.hi > self.lo):
            bad = int(np.argmax(~(self.hi > self.lo)))
            raise ValueError(f"Tare: electrode {bad} has an empty range lo={self.lo[bad]} hi={self.hi[bad]}")

    @classmethod
    def from_rest(
        cls,
        rest_counts: np.ndarray,
        *,
        span_counts: float | np.ndarray = 1000.0,
        headroom_sigma: float = 4.0,
        created_unix_s: float | None = None,
    ) -> Tare:
        """Baseline from a capture at rest; range [baseline - span, baseline + headroom]."""
        rest = _capture(rest_counts)
        base = np.median(rest, axis=0)
        noise = _robust_std(rest)
        head = np.maximum(headroom_sigma * noise, 1.0)
        span = np.broadcast_to(np.asarray(span_counts, dtype=float), (N_ELECTRODES,))
        if not np.all(span > 0):
            raise ValueError("Tare.from_rest: span_counts must be positive")
        lo = np.clip(base - span, 0, COUNTS_MAX)
        hi = np.clip(base + head, 0, COUNTS_MAX)
        return cls(base, lo, hi, noise, time.time() if created_unix_s is None else created_unix_s)

    @classmethod
    def from_range(
        cls,
        rest_counts: np.ndarray,
        samples: np.ndarray,
        *,
        percentiles: tuple[float, float] = (0.5, 99.5),
        created_unix_s: float | None = None,
    ) -> Tare:
        """Baseline from a rest capture; range from percentiles of an exploration capture."""
        rest = _capture(rest_counts)
        s = _capture(samples)
        base = np.median(rest, axis=0)
        noise = _robust_std(rest)
        lo = np.percentile(np.vstack([s, rest]), percentiles[0], axis=0)
        hi = np.percentile(np.vstack([s, rest]), percentiles[1], axis=0)
        hi = np.maximum(hi, lo + 1.0)
        return cls(base, lo, hi, noise, time.time() if created_unix_s is None else created_unix_s)

    def normalise(self, counts: np.ndarray) -> np.ndarray:
        """Scale (..., 19) counts to [0, 1]; clipped values are counted."""
        c = np.asarray(counts, dtype=float)
        if c.shape[-1] != N_ELECTRODES:
            raise ValueError(f"last axis must be {N_ELECTRODES} electrodes, got shape {c.shape}")
        x = (c - self.lo) / (self.hi - self.lo)
        flat = x.reshape(-1, N_ELECTRODES)
        self.clipped_low += (flat < 0).sum(axis=0)
        self.clipped_high += (flat > 1).sum(axis=0)
        self.n_samples += flat.shape[0]
        return np.clip(x, 0.0, 1.0)

    def denormalise(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) * (self.hi - self.lo) + self.lo

    @property
    def clipped_fraction(self) -> float:
        total = self.n_samples * N_ELECTRODES
        return float((self.clipped_low.sum() + self.clipped_high.sum()) / total) if total else 0.0

    def to_mapping(self) -> dict[str, Any]:
        return {
            "created_unix_s": float(self.created_unix_s),
            "baseline": [float(v) for v in self.baseline],
            "lo": [float(v) for v in self.lo],
            "hi": [float(v) for v in self.hi],
            "noise": [float(v) for v in self.noise],
            "clipped_low": [int(v) for v in self.clipped_low],
            "clipped_high": [int(v) for v in self.clipped_high],
            "n_samples": int(self.n_samples),
        }

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> Tare:
        known = {"created_unix_s", "baseline", "lo", "hi", "noise", "clipped_low", "clipped_high", "n_samples"}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"Tare: unknown field {sorted(unknown)[0]!r}")
        for k in ("baseline", "lo", "hi", "noise"):
            if k not in data:
                raise ValueError(f"Tare: missing field {k!r}")
        t = cls(
            np.asarray(data["baseline"], float), np.asarray(data["lo"], float),
            np.asarray(data["hi"], float), np.asarray(data["noise"], float),
            float(data.get("created_unix_s", 0.0)),
        )
        if "clipped_low" in data:
            t.clipped_low = np.asarray(data["clipped_low"], np.int64)
            t.clipped_high = np.asarray(data["clipped_high"], np.int64)
            t.n_samples = int(data.get("n_samples", 0))
        return t


def _capture(counts: np.ndarray) -> np.ndarray:
    c = np.asarray(counts, dtype=float)
    if c.ndim != 2 or c.shape[1] != N_ELECTRODES or c.shape[0] < 2:
        raise ValueError(f"need an (n >= 2, 19) capture of counts, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("capture contains NaN or infinite counts")
    return c


def _robust_std(c: np.ndarray) -> np.ndarray:
    """Standard deviation from the median absolute deviation (ignores one-sample glitches)."""
    mad = np.median(np.abs(c - np.median(c, axis=0)), axis=0)
    return 1.4826 * mad
