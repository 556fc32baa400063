"""Shared fixtures: fixed seeds, one torch thread, a temporary working directory."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
TEST_DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture
def rng() -> np.random.Generator:
    """A numpy generator with a fixed seed; tests that need randomness take this."""
    return np.random.default_rng(20261212)


@pytest.fixture(autouse=True)
def _seed_everything():
    """Fix the global seeds too, for code under test that uses them."""
    np.random.seed(1234)  # noqa: NPY002 - legacy global state some libraries read
    try:
        import torch
    except ImportError:  # pragma: no cover
        yield
        return
    torch.manual_seed(1234)
    torch.set_num_threads(1)
    yield


@pytest.fixture
def shared_dir() -> Path:
    """../shared beside the project, for the one test that runs its yardstick program (which the
    project does not copy); skip when absent. Everything else the tests need is in tests/data."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED


@pytest.fixture
def test_data() -> Path:
    """tests/data: the benchmark targets and the electrode table, shipped with the project."""
    return TEST_DATA
