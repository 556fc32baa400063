"""Shared episodes for the alignment tests (simulated once per module, fixed seeds)."""

from __future__ import annotations

import pytest

from hapctl.align import kinsim


@pytest.fixture(scope="package")
def episode() -> kinsim.Episode:
    """A 20 s kinematic episode with the benchmark's stream parameters."""
    return kinsim.simulate(kinsim.KinSimParams(duration_s=20.0), seed=7)


@pytest.fixture(scope="package")
def episode_far() -> kinsim.Episode:
    """A 20 s episode whose host clock starts at 5000 s (monotonic clocks are not near zero)."""
    return kinsim.simulate(kinsim.KinSimParams(duration_s=20.0, host_t0_s=5000.0), seed=8)
