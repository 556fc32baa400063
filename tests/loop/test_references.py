"""Reference levels on a synthetic field with known noise: test variance, noise floor, ceiling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hapctl.align import range_normaliser
from hapctl.errors import DataError
from hapctl.loop import testset
from hapctl.loop.references import compute_levels, data_variance, explained, noise_floor, paired
from hapctl.model.config import ModelConfig

LO, HI = 1200.0, 2800.0  # the tare's range: 1600 counts map to [0, 1]
SIGMA = 12.0  # sensor noise (counts), independent in every reading and pass


def field_counts(c: np.ndarray) -> np.ndarray:
    """A smooth noiseless field: 19 electrodes, each a different mix of two waves (counts)."""
    k = np.arange(19)
    wave = np.sin(c[:, :1] / 9.0 + k) * np.cos(c[:, 1:] / 13.0 - 0.5 * k)
    return 2000.0 + 300.0 * wave


def raster(lane_mm: float, offset_mm: float = 0.0, step_mm: float = 0.6) -> np.ndarray:
    ys = np.arange(1.0 + offset_mm, 144.0, lane_mm)
    xs = np.arange(1.0, 144.0, step_mm)
    return np.array([(x, y) for y in ys for x in xs])


def pass_over(c: np.ndarray, rng: np.random.Generator, feature: np.ndarray | None = None) -> testset.TestSet:
    clean = field_counts(c)
    win = np.stack([np.rint(clean + SIGMA * rng.standard_normal(clean.shape)) for _ in range(3)],
                   axis=1).astype(np.int16)
    feat = feature if feature is not None else (c[:, 0] < 40.0)
    return testset.TestSet(win, c, feat)


def test_levels_on_a_synthetic_field_with_known_noise() -> None:
    rng = np.random.default_rng(5)
    c = raster(6.0)
    test, repeat = pass_over(c, rng), pass_over(c, rng)
    normalise = range_normaliser(LO, HI)
    x = test.x(normalise)
    # known answers: the noise (with the rounding to whole counts) in normalised units, and the
    # variance of the noiseless field plus that noise
    want_floor = (SIGMA**2 + 1 / 12) / (HI - LO) ** 2
    assert noise_floor(x, repeat.x(normalise)) == pytest.approx(want_floor, rel=0.05)
    clean = np.tile((field_counts(c) - LO) / (HI - LO), 3)
    want_var = float(np.mean(np.var(clean, axis=0))) + want_floor
    assert data_variance(x) == pytest.approx(want_var, rel=0.02)
    assert explained(want_var, want_var, want_floor) == 0.0
    assert explained(want_floor, want_var, want_floor) == 1.0
    assert math.isnan(explained(0.1, 0.01, 0.02))  # no explainable variance: no answer

    # the ceiling: a small CVAE trained to convergence on a dense independent raster comes
    # near the floor on this smooth field, and far below the variance
    dense = pass_over(raster(1.5, 0.75), rng)
    model = ModelConfig(first_width=96, depth=3, fourier_features=32, fourier_bandwidth_mm=12.0,
                        workspace_mm=(0.0, 0.0, 145.0, 145.0))
    lv = compute_levels(test, repeat, dense, normalise, model, seed=0, max_steps=6000)
    assert lv.noise_floor == pytest.approx(want_floor, rel=0.05)
    assert lv.test_var == pytest.approx(want_var, rel=0.02)
    assert 0.9 * lv.noise_floor < lv.ceiling_mse < 0.1 * lv.test_var
    assert lv.explained(lv.ceiling_mse) > 0.9
    assert lv.test_var_features == pytest.approx(data_variance(x[test.feature]))
    assert 0 < lv.ceiling_steps <= 6000 and lv.ceiling_samples == len(dense)


def test_passes_that_did_not_follow_one_path_are_refused() -> None:
    rng = np.random.default_rng(6)
    c = raster(8.0)
    a = pass_over(c, rng)
    b = pass_over(c + np.array([0.5, 0.0]), rng)
    with pytest.raises(DataError, match="same path"):
        paired(a, b)
    with pytest.raises(DataError, match="shape"):
        noise_floor(np.zeros((3, 57)), np.zeros((4, 57)))


def test_the_ceiling_validates_on_stretches_that_share_no_reading_with_its_fit() -> None:
    from hapctl.loop.references import block_split

    fit, val = block_split(5000)
    assert len(set(fit) & set(val)) == 0
    assert 0.07 < len(val) / 5000 < 0.11
    # a window shares readings with the two before and after it: none of those is fitted
    near_val = set(np.concatenate([val + d for d in (-2, -1, 1, 2)]).tolist()) - set(val.tolist())
    assert not near_val & set(fit.tolist())
