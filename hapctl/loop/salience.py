"""How well an entropy map picks out a scene's features: ROC AUC of entropy, feature vs flat cells."""

from __future__ import annotations

import numpy as np

from hapctl.errors import DataError


def resample_mask(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Resample a boolean feature mask to `shape` (rows = y): a cell is a feature cell when any
    fine cell inside it is. Both grids cover the same rectangle."""
    mask = np.asarray(mask, dtype=bool)
    ny, nx = shape
    rows = (np.arange(mask.shape[0]) * ny) // mask.shape[0]
    cols = (np.arange(mask.shape[1]) * nx) // mask.shape[1]
    out = np.zeros(shape, dtype=bool)
    r, c = np.nonzero(mask)
    out[rows[r], cols[c]] = True
    return out


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of `scores` for the boolean labels `positive` (ties count half).

    Equals the probability that a random positive cell scores above a random negative one
    (the Mann-Whitney U statistic divided by n_pos * n_neg)."""
    from scipy.stats import rankdata

    s = np.asarray(scores, dtype=float).ravel()
    y = np.asarray(positive, dtype=bool).ravel()
    if s.shape != y.shape:
        raise DataError(f"scores has {s.size} cells but the mask has {y.size}")
    if not np.all(np.isfinite(s)):
        raise DataError("scores contain NaN or infinity")
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        raise DataError("the mask needs both feature and flat cells for an AUC")
    ranks = rankdata(s)
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def salience_auc(entropy: np.ndarray, features: np.ndarray) -> float:
    """ROC AUC of an entropy map (rows = y) against a feature-or-edge mask over the same area."""
    entropy = np.asarray(entropy, dtype=float)
    mask = resample_mask(features, entropy.shape) if features.shape != entropy.shape else features
    return roc_auc(entropy, mask)
