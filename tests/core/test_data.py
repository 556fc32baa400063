"""tests/data holds exact copies of the shared benchmark targets and electrode table (digests of
../shared/bench/target_*.npy and ../shared/data/biotac_electrodes.csv; tests/data/README.md says
how to regenerate them)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
DIGESTS = {
    "bench/target_blobs.npy": "786070a1ada49604a77a0a5d71ddf9d5be2b30d6ab19cb86df6d715769949b7e",
    "bench/target_edges.npy": "8e9683a004d35be043f8ee50fb4d375caf0f769516192af247deaa78486f2aa0",
    "bench/target_ring.npy": "4ef67515710c3b81abf7ee8f957da9bf32b9bfb216059117287ccd170b9dc5ea",
    "biotac_electrodes.csv": "adeeed5288a7bd6e78fa75012322becf9618eaad8fc6a302f1f200f951524846",
}


@pytest.mark.parametrize("name", sorted(DIGESTS))
def test_shipped_data_is_the_shared_data(name: str) -> None:
    assert hashlib.sha256((DATA / name).read_bytes()).hexdigest() == DIGESTS[name]


def test_targets_are_the_standard_grids() -> None:
    for p in sorted((DATA / "bench").glob("target_*.npy")):
        g = np.load(p)
        assert g.shape == (100, 100) and np.all(g >= 0) and g.sum() > 0, p.name
