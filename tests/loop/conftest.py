"""Small, fast loop settings shared by the loop tests: 6 s episodes, a coarse test raster."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SMALL_TOML = """
[loop]
budget_mm = {budget}
strategy = "{strategy}"
seed = {seed}
test_lane_mm = 24.0
test_speed_mm_s = 100.0
entropy_cells = 24
latents = 4
reference_levels = false

[planner]
horizon_s = 6.0
knots = 60
control_intervals = 30
max_iter = 40

[model]
steps_per_data_s = 10.0
"""


@pytest.fixture(scope="session")
def loop_cache(tmp_path_factory) -> Path:
    """One test-set cache for the whole session, shared by pytest-xdist's workers (`make test`
    runs two): the cache writes each file under a temporary name and renames it into place, so
    two workers that build the same test set at once leave one whole file."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return tmp_path_factory.mktemp("hapctl-cache")
    shared = tmp_path_factory.getbasetemp().parent / "hapctl-cache"  # the workers' common folder
    shared.mkdir(exist_ok=True)
    return shared


@pytest.fixture
def small_config(tmp_path: Path, loop_cache: Path, monkeypatch):
    """Write a small run config; returns a function (strategy, budget_mm, seed) -> path."""
    monkeypatch.setenv("HAPCTL_CACHE", str(loop_cache))

    def make(strategy: str = "active", budget_mm: float = 900.0, seed: int = 0) -> Path:
        path = tmp_path / f"{strategy}-{seed}.toml"
        path.write_text(SMALL_TOML.format(strategy=strategy, budget=budget_mm, seed=seed))
        return path

    return make
