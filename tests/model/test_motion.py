"""The motion-conditioned CVAE: the velocity joins the position in the condition.

A BioTac's readings depend on the direction it slides in; on a field whose readings flip with
the direction of travel, a position-only model can only learn the average of the two, while the
motion-conditioned one predicts each direction to the noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hapctl.errors import DataError
from hapctl.model.config import ModelConfig
from hapctl.model.cvae import CVAE
from hapctl.model.entropy import MAP_HEADINGS, cell_centres, entropy_map, map_conditions
from hapctl.model.evaluate import conditional_mse
from hapctl.model.train import OnlineTrainer

NOISE = 0.01


def _field(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Lanes along x run both ways; a direction-dependent offset (shear) on every value."""
    c = np.column_stack((rng.uniform(0, 145, n), rng.uniform(0, 145, n)))
    vx = rng.choice((-60.0, 60.0), n)
    v = np.column_stack((vx, rng.normal(0.0, 3.0, n)))
    k = np.arange(57)
    x = 0.5 + 0.05 * np.sin(c[:, :1] / 15.0 + k) + 0.06 * np.sign(vx)[:, None] * np.cos(k)
    x = np.clip(x + NOISE * rng.standard_normal(x.shape), 0, 1)
    return x, np.column_stack((c, v))


def test_condition_width_and_features() -> None:
    cfg = ModelConfig(motion_condition=True, fourier_features=16)
    assert cfg.cond_width == 4 and cfg.cond_features == 34
    assert ModelConfig().cond_width == 2
    m = CVAE(cfg)
    c = torch.tensor([[10.0, 20.0, 60.0, -30.0]])
    f = m.encode_condition(c)
    assert f.shape == (1, 34)
    assert torch.allclose(f[0, -2:], torch.tensor([1.0, -0.5]))  # velocity / motion_scale_mm_s
    tr = OnlineTrainer(cfg, seed=0)
    with pytest.raises(DataError, match=r"\(N, 4\) \(x_mm, y_mm, vx_mm_s, vy_mm_s\)"):
        tr.add(np.full((3, 57), 0.5), np.zeros((3, 2)))


def test_motion_condition_learns_what_position_alone_cannot() -> None:
    rng = np.random.default_rng(4)
    x, c = _field(rng, 12000)
    xt, ct = _field(rng, 3000)
    mse = {}
    for motion in (False, True):
        cfg = ModelConfig(motion_condition=motion, first_width=128, fourier_bandwidth_mm=12.0)
        tr = OnlineTrainer(cfg, seed=0)
        tr.add(x, c if motion else c[:, :2])
        tr.train_steps(1500)
        mse[motion] = float(conditional_mse(tr.model_copy(), xt, ct if motion else ct[:, :2]))
    # the direction's part (0.06^2 * mean cos^2 = 1.8e-3) is what position alone cannot explain
    assert mse[False] > 1.5e-3
    assert mse[True] < 0.25 * mse[False]


def test_maps_average_over_headings() -> None:
    cfg = ModelConfig(motion_condition=True, motion_scale_mm_s=50.0)
    xs = cell_centres(0.0, 145.0, 5)
    cond, k = map_conditions(cfg, xs, xs)
    assert k == MAP_HEADINGS and cond.shape == (MAP_HEADINGS * 25, 4)
    assert np.allclose(np.hypot(cond[:, 2], cond[:, 3]), 50.0)
    assert np.allclose(cond[:25, :2], cond[25:50, :2])  # block k: heading k at every cell
    assert map_conditions(ModelConfig(), xs, xs)[1] == 1
    m = CVAE(cfg).eval()
    h = entropy_map(m, xs, xs, np.zeros((2, cfg.latent_dim)))
    assert h.shape == (5, 5) and np.all(np.isfinite(h))
