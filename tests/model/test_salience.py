"""The entropy map depends on position the way the data does ("Done when" of issue 2).

- Heteroscedastic field: the trained variance, and so the entropy map, is higher where the
  noise is higher: Spearman rank correlation > 0.8 on the grid.
- Feature field (a triangle and a disc on a flat, quiet background), trained on uniformly
  covering data: the entropy map separates feature cells (within a footprint of a shape) from
  flat cells with ROC AUC >= 0.9 with the default encoding. The plain encoding's AUC is
  reported (test_plain_encoding_auc_is_reported, printed and recorded as a property).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from hapctl.loop.salience import roc_auc
from hapctl.model.config import ModelConfig
from hapctl.model.entropy import cell_centres, entropy_map, latents_from_data, target_from_entropy
from hapctl.model.synthetic import HeteroscedasticField, uniform_positions
from hapctl.model.train import OnlineTrainer

GRID = cell_centres(0.0, 145.0, 40)
FEATURE_STEPS = 300
HETERO_STEPS = 500


def _trained_map(config: ModelConfig, x: np.ndarray, c: np.ndarray, steps: int, seed: int) -> np.ndarray:
    tr = OnlineTrainer(config, seed=seed)
    tr.add(x, c)
    tr.train_steps(steps)
    z = latents_from_data(tr.model, x, c, 8, np.random.default_rng(seed))
    return entropy_map(tr.model, GRID, GRID, z)


def _feature_auc(config: ModelConfig, feature_data, steps: int = FEATURE_STEPS, seed: int = 0) -> float:
    field, x, c = feature_data
    h = _trained_map(config, x, c, steps, seed)
    return roc_auc(h, field.feature_mask(GRID, GRID))


def _hetero_rank_correlation(config: ModelConfig, seed: int = 0, steps: int = HETERO_STEPS) -> float:
    field = HeteroscedasticField()
    rng = np.random.default_rng(100 + seed)
    c = uniform_positions(field.workspace_mm, 20000, rng)
    x = field.sample(c, rng)
    h = _trained_map(config, x, c, steps, seed)
    xx, yy = np.meshgrid(GRID, GRID)
    truth = field.noise_std(np.stack((xx, yy), axis=-1))
    return float(spearmanr(h.ravel(), truth.ravel())[0])


def test_feature_field_auc_with_the_default_encoding(feature_data, record_property) -> None:
    auc = _feature_auc(ModelConfig(), feature_data)
    record_property("auc_" + ModelConfig().condition_encoding, auc)
    print(f"feature-field AUC, {ModelConfig().condition_encoding} (default): {auc:.3f}")
    assert auc >= 0.9


def test_heteroscedastic_entropy_follows_the_noise(record_property) -> None:
    rho = _hetero_rank_correlation(ModelConfig())
    record_property("spearman_" + ModelConfig().condition_encoding, rho)
    print(f"heteroscedastic rank correlation, default encoding: {rho:.3f}")
    assert rho > 0.8


@pytest.mark.slow
def test_plain_encoding_auc_is_reported(feature_data, record_property) -> None:
    """The paper's plain coordinates at the same budget: AUC and target mass on the features
    reported, both below the default's (the default is the encoding that passes the test)."""
    field, x, c = feature_data
    mask = field.feature_mask(GRID, GRID)
    figures = {}
    for encoding in ("plain", "fourier"):
        h = _trained_map(ModelConfig(condition_encoding=encoding), x, c, FEATURE_STEPS, 0)
        figures[encoding] = (roc_auc(h, mask), float(target_from_entropy(h)[mask].sum()), float(np.ptp(h)))
        record_property(f"auc_{encoding}", figures[encoding][0])
        record_property(f"target_feature_mass_{encoding}", figures[encoding][1])
    print(f"feature cells are {mask.mean():.1%} of the grid; at {FEATURE_STEPS} steps:")
    for encoding, (auc, mass, span) in figures.items():
        print(f"  {encoding:8s} AUC {auc:.3f}, target mass on features {mass:.1%}, H range {span:.1f} nats")
    assert figures["fourier"][0] > figures["plain"][0]
    assert figures["fourier"][1] > figures["plain"][1]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_default_encoding_passes_on_other_seeds(feature_data, seed: int) -> None:
    assert _feature_auc(ModelConfig(), feature_data, seed=seed) >= 0.9
    assert _hetero_rank_correlation(ModelConfig(), seed=seed) > 0.8
