"""Device clocks: every simulated stream is stamped by its own clock, as on the rig.

A device clock reads `offset_s + (1 + drift_ppm * 1e-6) * t_true_s`, plus optional white jitter
of the stamp and quantisation to the clock's resolution. The host's clock in lockstep simulation
is the simulated time itself (`World.time_s`). Nothing downstream may assume the clocks agree:
`hapctl.align` has to estimate offset and drift, as it must on the rig.

Defaults (in `sim.world.WorldConfig`) follow the hardware: the BioTac bridge stamps samples with
a microcontroller's `micros()` (quartz, tens of ppm, 1 us resolution, counting since its own
boot); the camera stamps exposures with its own clock (UVC device time, an unrelated offset,
a different drift, sub-millisecond jitter from the driver).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from sim.materials import SimConfigError


@dataclass(frozen=True)
class ClockConfig:
    """One device clock against true (host) time."""

    offset_s: float = 0.0  # device reading at true time 0 (s)
    drift_ppm: float = 0.0  # rate error (parts per million; +50 runs 50 us/s fast)
    jitter_s: float = 0.0  # standard deviation of white jitter on each stamp (s)
    resolution_s: float = 0.0  # stamps are multiples of this (s); 0 for none

    def __post_init__(self) -> None:
        if not math.isfinite(self.offset_s):
            raise SimConfigError(f"clock.offset_s: must be finite, got {self.offset_s}")
        if not (math.isfinite(self.drift_ppm) and abs(self.drift_ppm) <= 1e4):
            raise SimConfigError(f"clock.drift_ppm: must be within +-10000 ppm, got {self.drift_ppm}")
        if not (math.isfinite(self.jitter_s) and 0.0 <= self.jitter_s <= 0.1):
            raise SimConfigError(f"clock.jitter_s: must be within 0..0.1 s, got {self.jitter_s}")
        if not (math.isfinite(self.resolution_s) and 0.0 <= self.resolution_s <= 1.0):
            raise SimConfigError(f"clock.resolution_s: must be within 0..1 s, got {self.resolution_s}")


class DeviceClock:
    """Reads a device clock at true times; the jitter draws come from the generator given."""

    def __init__(self, config: ClockConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._rate = 1.0 + config.drift_ppm * 1e-6

    def ideal(self, t_true_s: float) -> float:
        """The clock reading without jitter or quantisation."""
        return self.config.offset_s + self._rate * t_true_s

    def read(self, t_true_s: float) -> float:
        """The stamp the device would write at true time `t_true_s`."""
        t = self.ideal(t_true_s)
        if self.config.jitter_s > 0:
            t += float(self._rng.normal(0.0, self.config.jitter_s))
        res = self.config.resolution_s
        if res > 0:
            t = math.floor(t / res + 0.5) * res
        return t

    def to_true(self, t_device_s: float) -> float:
        """Invert the ideal reading (for tests and ground truth)."""
        return (t_device_s - self.config.offset_s) / self._rate


class WallLead:
    """How far a real-time rig's device clocks must run ahead of simulated time to keep the
    wall clock's pace when the physics falls behind it.

    The crystals of a BioTac bridge and a camera keep real time whatever the host does. On the
    virtual rig the devices stamp in simulated time, which lags the wall clock by the physics's
    backlog: with stamps in simulated time a backlog that grows during a run reads on the host as
    a drifting device clock. `update(t_wall_s, lost_s)` is called after each physics pass with
    the wall time elapsed minus the simulated time elapsed (the backlog, and any time the loop
    gave up); the lead is the least backlog over the last `window_s` of wall time (a single late
    pass does not move it, a sustained shortfall does), less the least backlog seen since the
    start (the loop's own delay while it keeps up) and a dead band. While the physics keeps up
    the lead is exactly 0, so the stamps are those of the device clock itself.
    """

    def __init__(self, window_s: float = 0.5, deadband_s: float = 0.002) -> None:
        if not (math.isfinite(window_s) and window_s > 0 and math.isfinite(deadband_s) and deadband_s >= 0):
            raise SimConfigError(f"wall lead: window_s > 0 and deadband_s >= 0 expected, got {window_s}, {deadband_s}")
        self.window_s = window_s
        self.deadband_s = deadband_s
        self.lead_s = 0.0
        self.last_lost_s = 0.0
        self._best = math.inf
        self._since: float | None = None
        self._window: deque[tuple[float, float]] = deque()  # (t_wall, lost), lost increasing

    def update(self, t_wall_s: float, lost_s: float) -> float:
        """The lead after a physics pass at wall time `t_wall_s` that left `lost_s` behind."""
        self.last_lost_s = lost_s
        self._best = min(self._best, lost_s)
        if self._since is None:
            self._since = t_wall_s
        w = self._window
        while w and w[-1][1] >= lost_s:  # the sliding window's minimum: a monotone queue
            w.pop()
        w.append((t_wall_s, lost_s))
        while w[0][0] < t_wall_s - self.window_s:
            w.popleft()
        if t_wall_s - self._since >= self.window_s:  # a whole window seen
            self.lead_s = max(0.0, w[0][1] - self._best - self.deadband_s)
        return self.lead_s
