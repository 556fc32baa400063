"""AlignConfig: the settings of time alignment, one frozen dataclass with a unit per field.

Noise values are physical guesses documented in docs/alignment.md ("Noise values and why"); they
are standard deviations unless the name says otherwise (`*_psd_*` is a power spectral density).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

from hapctl.config import check


@dataclass(frozen=True)
class AlignConfig:
    """Settings of the Kalman fusion, clock estimation and windowing (mm, s)."""

    # --- motion model -----------------------------------------------------------------------
    motion_model: Literal["ca", "cv"] = "ca"
    """Per-axis state: "ca" = position, velocity, acceleration (white jerk); "cv" = position,
    velocity (white acceleration)."""
    jerk_psd_mm2_s5: float = 2.0e6
    """Power spectral density of the white jerk of the "ca" model (mm^2/s^5)."""
    accel_psd_mm2_s3: float = 2.0e4
    """Power spectral density of the white acceleration of the "cv" model (mm^2/s^3)."""
    initial_position_sd_mm: float = 50.0
    """Prior s.d. of the position around the first measurement (mm)."""
    initial_velocity_sd_mm_s: float = 150.0
    """Prior s.d. of the velocity around 0 (mm/s)."""
    initial_accel_sd_mm_s2: float = 600.0
    """Prior s.d. of the acceleration around 0 ("ca" only) (mm/s^2)."""

    # --- status bias: machine position -> scene frame calibration error ----------------------
    status_bias_sd_mm: float = 0.5
    """Prior s.d. of the constant offset between the gantry's reported position (and its
    commands) and the camera's scene frame (mm); 0 disables the bias state."""
    status_bias_walk_mm2_s: float = 1.0e-4
    """Random-walk rate of that offset (belt creep) (mm^2/s)."""

    # --- measurement noise ---------------------------------------------------------------------
    camera_sigma_mm: float = 0.3
    """White noise of one tag position, per axis (mm)."""
    camera_time: Literal["device", "arrival"] = "device"
    """How a tag observation is timed. "device": by the camera's own stamp (the exposure on its
    clock), through a camera clock fitted to the stamps and arrivals (`camera_quantile`), so that
    a host that delivers frames late (its reader starved by the training) does not move them.
    "arrival": by the host's arrival time (the only rule before 2026-12-24). A tag without a stamp
    (a capture backend that gives none) is timed by its arrival either way, and so is every tag
    until the camera clock has been fitted."""
    camera_quantile: float = 0.5
    """Quantile of the camera's arrival delays its clock line is fitted to: the median, so that
    the camera latency keeps its meaning (exposure to a typical arrival) and its nominal value
    holds whichever rule times the tags. A starved host lengthens the tail of the delays, which
    moves a median line little (0.2 ms on the virtual rig with both cores busy besides), and the
    simulated camera's delivery jitter is symmetric, which would put a low quantile's line
    1.6 standard deviations early."""
    camera_timing_sd_s: float = 0.001
    """Jitter of the camera's exposure-to-arrival latency (s); adds (sd * velocity)^2."""
    status_time: Literal["query", "arrival"] = "query"
    """How a status report is timed. "query": by the host's `?` that asked for it plus the run's
    median round trip (`ClockEstimates.status_rtt_s`), so that a host that reads the reports late
    (its reader starved by the training) does not move them: GRBL samples a report within
    milliseconds of the `?` reaching it (grbl/serial.c, grbl/protocol.c), whenever the host reads
    it. "arrival": by the host's arrival time (the rule before the driver paired reports with
    their queries). A report without a query time (the simulator's, a driver that does not pair
    them) is timed by its arrival either way, and so is every report until the round trip has been
    measured."""
    status_sigma_mm: float = 0.02
    """Noise of one status position (step quantisation, report rounding) (mm)."""
    status_timing_sd_s: float = 0.002
    """Jitter of the status lag (s); adds (sd * velocity)^2 along the motion."""
    command_sigma_mm: float = 0.4
    """Deviation of the carriage from a jog target at its due time (chord error) (mm)."""
    command_timing_sd_s: float = 0.003
    """Deviation of the machine's execution timing from the plan's due times (s)."""
    command_velocity_sigma_mm_s: float = 15.0
    """Deviation of the true velocity from a jog segment's mean velocity (mm/s)."""
    use_commands: bool = True
    """Fuse the jog commands as pseudo-measurements (position at due time, segment velocity)."""

    # --- latencies (nominal values, used when they cannot be estimated) ----------------------
    camera_latency_s: float = 0.05
    """Nominal camera latency, exposure to arrival (s)."""
    status_lag_s: float = 0.04
    """Nominal status lag, machine sample to arrival (s)."""
    max_latency_s: float = 0.3
    """Latencies are searched in [0, max_latency_s] (s)."""
    latency_step_s: float = 0.002
    """Lag step of the cross-correlation before the sub-step peak fit (s)."""
    xcorr_baseline_s: float = 0.4
    """Velocities for the latency cross-correlation are mean velocities over about this long
    (s): longer averages out more noise, shorter keeps more of the motion's detail."""
    min_correlation: float = 0.8
    """A latency whose normalised cross-correlation peak is below this is not trusted and the
    nominal value is used (reported in ClockEstimates.warnings)."""
    min_motion_mm: float = 50.0
    """Below this much commanded travel, latencies are not estimated (mm)."""

    # --- tactile clock -------------------------------------------------------------------------
    tactile_period_s: float = 0.01
    """Nominal BioTac sample period (s)."""
    tactile_quantile: float = 0.05
    """Quantile of the receive delays the clock line is fitted to (robust lower envelope)."""
    tactile_min_delay_s: float = 0.0
    """Known minimum transport delay subtracted from the fit (s); 0 = unknown."""
    max_drift_ppm: float = 2000.0
    """Device clock drifts beyond this are rejected as implausible (ppm)."""
    clock_jump_s: float = 0.1
    """A change of device-minus-host time larger than this between two frames is a clock jump."""

    # --- online filter -------------------------------------------------------------------------
    lag_s: float = 0.3
    """Age at which the online (fixed-lag) estimate of a sample is taken (s)."""
    history_s: float = 120.0
    """How much history the online filter keeps for queries and late measurements (s)."""

    # --- windows -------------------------------------------------------------------------------
    window_stride: int = 1
    """One training sample every `window_stride` readings."""
    max_position_sd_mm: float = 0.5
    """Samples whose position s.d. (sqrt of the largest eigenvalue) exceeds this are flagged."""
    glitch_counts: float = 60.0
    """A reading that jumps away from both neighbours by more than this is a glitch (counts)."""
    gap_factor: float = 1.5
    """A time step above gap_factor * tactile_period_s inside a window is a gap."""

    def __post_init__(self) -> None:
        positive = (
            "jerk_psd_mm2_s5", "accel_psd_mm2_s3", "initial_position_sd_mm",
            "initial_velocity_sd_mm_s", "initial_accel_sd_mm_s2", "camera_sigma_mm",
            "status_sigma_mm", "command_sigma_mm", "command_velocity_sigma_mm_s",
            "max_latency_s", "latency_step_s", "xcorr_baseline_s", "tactile_period_s", "max_drift_ppm",
            "clock_jump_s", "lag_s", "history_s", "max_position_sd_mm", "glitch_counts",
        )
        nonneg = (
            "status_bias_sd_mm", "status_bias_walk_mm2_s", "camera_timing_sd_s",
            "status_timing_sd_s", "command_timing_sd_s", "camera_latency_s", "status_lag_s",
            "min_motion_mm", "tactile_min_delay_s",
        )
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float):
                check(math.isfinite(v), f.name, f"must be finite, got {v!r}")
        for name in positive:
            check(getattr(self, name) > 0, name, f"must be positive, got {getattr(self, name)!r}")
        for name in nonneg:
            check(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)!r}")
        check(self.motion_model in ("ca", "cv"), "motion_model", "must be 'ca' or 'cv'")
        check(0 < self.tactile_quantile < 0.5, "tactile_quantile", "must be in (0, 0.5)")
        check(self.camera_time in ("device", "arrival"), "camera_time", "must be 'device' or 'arrival'")
        check(self.status_time in ("query", "arrival"), "status_time", "must be 'query' or 'arrival'")
        check(0 < self.camera_quantile < 1, "camera_quantile", "must be in (0, 1)")
        check(0 <= self.min_correlation < 1, "min_correlation", "must be in [0, 1)")
        check(self.camera_latency_s <= self.max_latency_s, "camera_latency_s",
              "must not exceed max_latency_s")
        check(self.status_lag_s <= self.max_latency_s, "status_lag_s",
              "must not exceed max_latency_s")
        check(self.latency_step_s < self.max_latency_s / 4, "latency_step_s",
              "must be below max_latency_s / 4")
        check(isinstance(self.window_stride, int) and self.window_stride >= 1, "window_stride",
              "must be an integer >= 1")
        check(self.gap_factor > 1, "gap_factor", "must be > 1")
        check(self.history_s > self.lag_s, "history_s", "must exceed lag_s")
