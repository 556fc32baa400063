"""The epistemic map (spread of the prediction over dropout masks) against the paper's entropy
(aleatoric): on a field whose left half is noisy and densely sampled and whose right half is
quiet and barely sampled, the entropy is high on the left (the noise is irreducible), the
epistemic spread high on the right (the model has seen little there). The information map
(the spread against the noise) is high on the right too, more sharply than the spread."""

from __future__ import annotations

import numpy as np
import pytest

from hapctl.errors import ConfigError, DataError
from hapctl.model.config import ModelConfig
from hapctl.model.entropy import (
    cell_centres,
    entropy_map,
    epistemic_map,
    gaussian_entropy,
    information_map,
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


def test_the_information_map_measures_the_spread_against_the_noise(trained) -> None:
    """On the field above the gain of a reading is higher on the quiet, barely sampled right
    than on the noisy, densely sampled left, by more than the spread alone says: the same
    spread is worth less where the model predicts more noise."""
    tr, x, c = trained
    left = GRID < 72.5
    z = latents_from_data(tr.model, x, c, 8, np.random.default_rng(0))
    h = entropy_map(tr.model, GRID, GRID, z)
    e = epistemic_map(tr.model, GRID, GRID, passes=16, seed=1)
    info = information_map(h, e, tr.model.config.data_dim)
    assert info.shape == h.shape and np.all(info >= 0)
    spread_ratio = np.median(e[:, ~left]) / np.median(e[:, left])
    info_ratio = np.median(info[:, ~left]) / np.median(info[:, left])
    assert info_ratio > 1.2 * spread_ratio  # 2.36 against 1.69 measured at 800 steps
    assert target_from_entropy(info)[:, ~left].sum() > target_from_entropy(e)[:, ~left].sum()


def test_the_information_map_has_the_gaussian_answer() -> None:
    """Known answers: a spread equal to the noise variance gains 0.5 log 2 nats per value, a
    spread of three times it 0.5 log 4, no spread nothing, whatever the noise's level."""
    dim = 57
    var = np.array([[1e-4, 1e-2], [2.5e-3, 4e-6]])
    h = gaussian_entropy(np.log(var), dim)
    np.testing.assert_allclose(information_map(h, var, dim), 0.5 * np.log(2.0), rtol=1e-9)
    np.testing.assert_allclose(information_map(h, 3 * var, dim), 0.5 * np.log(4.0), rtol=1e-9)
    assert np.all(information_map(h, np.zeros_like(var), dim) == 0.0)
    with pytest.raises(DataError, match="one shape"):
        information_map(h, var[:1], dim)
    with pytest.raises(DataError, match="negative"):
        information_map(h, -var, dim)
    with pytest.raises(DataError, match="NaN"):
        information_map(np.full_like(h, np.nan), var, dim)
    with pytest.raises(ConfigError, match="dim"):
        information_map(h, var, 0)
