"""The device clocks of the simulation and the virtual rig's wall lead."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.clocks import ClockConfig, DeviceClock, WallLead
from sim.materials import SimConfigError


def test_device_clock_reads_offset_drift_and_resolution() -> None:
    clock = DeviceClock(ClockConfig(offset_s=3.0, drift_ppm=50.0, resolution_s=1e-6), np.random.default_rng(0))
    assert clock.read(100.0) == pytest.approx(3.0 + 100.005, abs=1e-9)  # 50 ppm of 100 s: 5 ms
    assert clock.to_true(clock.ideal(42.0)) == pytest.approx(42.0, abs=1e-12)


def _feed(lead: WallLead, t: np.ndarray, lost: np.ndarray) -> np.ndarray:
    return np.array([lead.update(float(a), float(b)) for a, b in zip(t, lost, strict=True)])


def test_wall_lead_is_zero_while_the_physics_keeps_up() -> None:
    """Passes every 5 ms that leave 1-3 ms behind, and one pass 40 ms late: no lead, ever."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 3.0, 0.005)
    lost = rng.uniform(0.001, 0.003, len(t))
    lost[300] = 0.040
    assert np.all(_feed(WallLead(), t, lost) == 0.0)


def test_wall_lead_follows_a_sustained_shortfall() -> None:
    """Known answer: from 1 s on the physics runs at 0.6x the wall clock, so 0.4 s is lost per
    wall second; the lead is the backlog of half a second earlier, less the best backlog seen
    (1 ms) and the 2 ms dead band."""
    t = np.arange(0.0, 4.0, 0.005)
    lost = 0.001 + 0.4 * np.clip(t - 1.0, 0.0, None)
    lead = _feed(WallLead(window_s=0.5, deadband_s=0.002), t, lost)
    late = t >= 1.6
    want = np.clip(0.4 * (t[late] - 0.5 - 1.0) - 0.002, 0.0, None)
    np.testing.assert_allclose(lead[late], want, atol=0.4 * 0.005 + 1e-9)  # to one pass
    assert np.all(np.diff(lead) >= 0)  # it never steps back while the shortfall lasts
    assert np.all(lead[t < 1.5] == 0.0)


def test_wall_lead_refuses_bad_settings() -> None:
    for window, band in [(0.0, 0.002), (math.nan, 0.002), (0.5, -1.0)]:
        with pytest.raises(SimConfigError, match="wall lead"):
            WallLead(window, band)
