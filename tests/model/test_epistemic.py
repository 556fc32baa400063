"""The epistemic map (spread of the prediction over dropout masks) against the paper's entropy
(aleatoric): on a field whose left half is noisy and densely sampled and whose right half is
quiet and barely sampled, the entropy is high on the left (the noise is irreducible), the
epistemic spread high on the right (the model has seen little there)."""

from __future__ import annotations

import numpy as np
import pytest

from hapctl.errors import ConfigError
from hapctl.model.config import ModelConfig
from hapctl.model.entropy import (
    cell_centres,
    entropy_map,
    epistemic_map,
    latents_from_data,
    target_from_entropy,
)
from hapctl.model.train import OnlineTrainer

GRID = cell_centres(0.0, 145.0, 30)


def _data(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    left = np.column_stack((rng.uniform(0, 72.5, 20000), rng.uniform(0, 145, 20000)))
    right = np.column_stack((rng.uniform(72.5, 145, 150), rng.uniform(0, 145, 150)))
    c = np.concatenate([left, right])
    k = np.arange(57)
    mean = 0.5 + 0.1 * np.sin(c[:, :1] / 20.0 + k) * np.cos(c[:, 1:] / 25.0 - k)
    sd = np.where(c[:, :1] < 72.5, 0.08, 0.005)
    return np.clip(mean + sd * rng.standard_normal(mean.shape), 0, 1), c


@pytest.fixture(scope="module")
def trained() -> tuple[OnlineTrainer, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    x, c = _data(rng)
    tr = OnlineTrainer(ModelConfig(), seed=0)
    tr.add(x, c)
    tr.train_steps(800)
    return tr, x, c


def test_epistemic_and_aleatoric_maps_disagree_where_they_must(trained) -> None:
    tr, x, c = trained
    left = GRID < 72.5
    z = latents_from_data(tr.model, x, c, 8, np.random.default_rng(0))
    h = entropy_map(tr.model, GRID, GRID, z)
    e = epistemic_map(tr.model, GRID, GRID, passes=16, seed=1)
    assert e.shape == (30, 30) and np.all(e >= 0)
    # aleatoric: high over the noise, however many samples
    assert np.median(h[:, left]) > np.median(h[:, ~left]) + 5.0
    # epistemic: low where data pinned the model down, high where it saw little
    assert np.median(e[:, ~left]) > 1.4 * np.median(e[:, left])  # 1.7 measured at 800 steps
    # so their targets put their mass on opposite halves
    assert target_from_entropy(h)[:, left].sum() > 0.55
    assert target_from_entropy(e)[:, ~left].sum() > 0.55


def test_epistemic_map_is_repeatable_and_leaves_the_model_alone(trained) -> None:
    tr, _, _ = trained
    tr.model.train()
    a = epistemic_map(tr.model, GRID, GRID, passes=4, seed=7)
    b = epistemic_map(tr.model, GRID, GRID, passes=4, seed=7)
    assert np.array_equal(a, b) and tr.model.training
    assert not np.array_equal(a, epistemic_map(tr.model, GRID, GRID, passes=4, seed=8))
    with pytest.raises(ConfigError, match="passes"):
        epistemic_map(tr.model, GRID, GRID, passes=1)
