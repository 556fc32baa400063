from __future__ import annotations

import numpy as np
import pytest

from hapctl.errors import DataError
from hapctl.loop.salience import resample_mask, roc_auc, salience_auc


def _auc_by_pairs(scores: np.ndarray, positive: np.ndarray) -> float:
    pos, neg = scores[positive], scores[~positive]
    diff = pos[:, None] - neg[None, :]
    return float(((diff > 0) + 0.5 * (diff == 0)).mean())


def test_auc_matches_pairwise_definition(rng) -> None:
    scores = rng.integers(0, 5, 300).astype(float)  # many ties
    positive = rng.random(300) < 0.3
    assert roc_auc(scores, positive) == pytest.approx(_auc_by_pairs(scores, positive), abs=1e-12)


def test_auc_known_answers() -> None:
    y = np.array([False, False, True, True])
    assert roc_auc(np.array([0.0, 1, 2, 3]), y) == 1.0
    assert roc_auc(np.array([3.0, 2, 1, 0]), y) == 0.0
    assert roc_auc(np.ones(4), y) == 0.5


def test_resample_mask_keeps_any_feature() -> None:
    fine = np.zeros((10, 10), dtype=bool)
    fine[0, 9] = True  # bottom-right fine cell
    coarse = resample_mask(fine, (5, 5))
    assert coarse.sum() == 1 and coarse[0, 4]


def test_salience_of_a_map_that_is_the_mask() -> None:
    fine = np.zeros((20, 20), dtype=bool)
    fine[5:10, 5:10] = True
    assert salience_auc(fine.astype(float) + 1.0, fine) == 1.0


def test_bad_input() -> None:
    with pytest.raises(DataError, match="both feature and flat"):
        roc_auc(np.ones(3), np.ones(3, dtype=bool))
    with pytest.raises(DataError, match="NaN"):
        roc_auc(np.array([np.nan, 1.0]), np.array([True, False]))
