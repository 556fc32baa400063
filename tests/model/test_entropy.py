"""Entropy maps against scipy and a naive pass; the target's shift, normalisation and floor."""

from __future__ import annotations

import math
import threading
from typing import Literal

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.stats import multivariate_normal

from hapctl.errors import ConfigError, DataError
from hapctl.model.config import ModelConfig
from hapctl.model.cvae import CVAE
from hapctl.model.entropy import (
    cell_centres,
    entropy_map,
    gaussian_entropy,
    grid_conditions,
    latents_from_data,
    low_entropy_mask,
    map_conditions,
    neyman_target,
    prior_latents,
    target_from_entropy,
    uniform_target,
)


@pytest.mark.parametrize("sigma2", [1e-5, 0.003, 0.5, 1.0, 7.0])
def test_entropy_formula_against_scipy(sigma2: float) -> None:
    d = 57
    ref = multivariate_normal(mean=np.zeros(d), cov=sigma2 * np.eye(d)).entropy()
    assert gaussian_entropy(math.log(sigma2), d) == pytest.approx(ref, rel=1e-12, abs=1e-9)
    # H = D/2 (1 + log 2 pi) + D/2 log sigma^2, and negative for small variances
    assert gaussian_entropy(math.log(sigma2), d) == pytest.approx(
        d / 2 * (1 + math.log(2 * math.pi)) + d / 2 * math.log(sigma2))
    assert (gaussian_entropy(math.log(sigma2), d) < 0) == (sigma2 < 1 / (2 * math.pi * math.e))


def _naive_map(model: CVAE, xs: np.ndarray, ys: np.ndarray, z: np.ndarray) -> np.ndarray:
    """One full forward per latent and cell: the slow way, to check the batched pass."""
    model.eval()
    out = np.empty((len(ys), len(xs)))
    with torch.no_grad():
        for i, y in enumerate(ys):
            for j, x in enumerate(xs):
                c = torch.tensor([[x, y]], dtype=torch.float32).expand(len(z), 2)
                _, logvar = model.decode(torch.from_numpy(z), c)
                hs = [multivariate_normal(cov=math.exp(float(lv)) * np.eye(57)).entropy() for lv in logvar[:, 0]]
                out[i, j] = float(np.mean(hs))
    return out


@pytest.mark.parametrize("encoding", ["plain", "fourier"])
def test_batched_map_equals_naive_per_cell_forward(encoding: Literal["plain", "fourier"], rng) -> None:
    torch.manual_seed(2)
    model = CVAE(ModelConfig(condition_encoding=encoding))
    with torch.no_grad():  # make the variance head depend visibly on position
        model.dec_logvar.weight.mul_(30.0)
    xs = np.linspace(3.0, 140.0, 7)
    ys = np.linspace(0.0, 145.0, 5)  # ny != nx: rows are y
    z = rng.standard_normal((3, 6)).astype(np.float32)
    fast = entropy_map(model, xs, ys, z, chunk_rows=4)  # chunks smaller than the grid
    slow = _naive_map(model, xs, ys, z)
    assert fast.shape == (5, 7)
    assert slow.std() > 1.0
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-3)
    model.train()  # no dropout in the map whatever the mode, and the mode is left alone
    np.testing.assert_array_equal(entropy_map(model, xs, ys, z, chunk_rows=4), fast)
    assert model.training


def test_workers_do_not_change_the_map(rng) -> None:
    torch.manual_seed(1)
    model = CVAE(ModelConfig())
    xs, ys = cell_centres(0, 145, 30), cell_centres(0, 145, 20)
    z = rng.standard_normal((5, 6)).astype(np.float32)
    one = entropy_map(model, xs, ys, z, chunk_rows=64, workers=1)
    three = entropy_map(model, xs, ys, z, chunk_rows=64, workers=3)
    np.testing.assert_array_equal(one, three)
    with pytest.raises(ConfigError, match="workers"):
        entropy_map(model, xs, ys, z, workers=0)


@pytest.mark.parametrize("workers", [1, 3])
def test_the_tick_comes_after_every_block_and_changes_nothing(workers: int, rng) -> None:
    """A real-time loop polls its drivers from the tick: once per (latent, chunk of rows) block,
    in the calling thread; the map is the same, and a fault raised there ends the map."""
    torch.manual_seed(1)
    model = CVAE(ModelConfig())
    xs, ys = cell_centres(0, 145, 30), cell_centres(0, 145, 20)
    z = rng.standard_normal((5, 6)).astype(np.float32)
    rows = map_conditions(model.config, xs, ys)[0].shape[0]  # the cells times the map's headings
    calls: list[int] = []
    caller = threading.get_ident()
    ticked = entropy_map(model, xs, ys, z, chunk_rows=64, workers=workers,
                         tick=lambda: calls.append(threading.get_ident()))
    assert len(calls) == len(z) * math.ceil(rows / 64) and set(calls) == {caller}
    np.testing.assert_array_equal(ticked, entropy_map(model, xs, ys, z, chunk_rows=64, workers=workers))

    def fault() -> None:
        calls.append(0)
        if len(calls) > 3:
            raise RuntimeError("the gantry faulted")

    calls.clear()
    with pytest.raises(RuntimeError, match="the gantry faulted"):
        entropy_map(model, xs, ys, z, chunk_rows=64, workers=workers, tick=fault)
    assert len(calls) == 4


def test_map_is_mean_over_latents(rng) -> None:
    torch.manual_seed(0)
    model = CVAE(ModelConfig())
    xs, ys = cell_centres(0, 145, 6), cell_centres(0, 145, 4)
    z = rng.standard_normal((4, 6)).astype(np.float32)
    each = [entropy_map(model, xs, ys, z[k:k + 1]) for k in range(4)]
    np.testing.assert_allclose(entropy_map(model, xs, ys, z), np.mean(each, axis=0), atol=1e-4)


def test_grid_conditions_rows_are_y() -> None:
    cond = grid_conditions(np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0]))
    assert cond.tolist() == [[1, 10], [2, 10], [3, 10], [1, 20], [2, 20], [3, 20]]
    np.testing.assert_allclose(cell_centres(0, 10, 4), [1.25, 3.75, 6.25, 8.75])


def test_entropy_map_bad_input() -> None:
    model = CVAE(ModelConfig())
    xs = np.linspace(0, 145, 4)
    z = np.zeros((2, 6), dtype=np.float32)
    with pytest.raises(DataError, match="latents must have shape"):
        entropy_map(model, xs, xs, np.zeros((2, 5)))
    with pytest.raises(DataError, match="latents"):
        entropy_map(model, xs, xs, np.zeros((0, 6)))
    with pytest.raises(DataError, match="latents contain NaN"):
        entropy_map(model, xs, xs, np.full((1, 6), np.nan))
    with pytest.raises(DataError, match="ys_mm"):
        entropy_map(model, xs, np.array([[1.0]]), z)
    with pytest.raises(DataError, match="xs_mm contains NaN"):
        entropy_map(model, np.array([1.0, np.nan]), xs, z)


def test_latents_from_data_and_prior(rng) -> None:
    torch.manual_seed(0)
    model = CVAE(ModelConfig())
    x = rng.uniform(0, 1, (50, 57))
    c = rng.uniform(0, 145, (50, 2))
    z = latents_from_data(model, x, c, 8, np.random.default_rng(5))
    assert z.shape == (8, 6) and z.dtype == np.float32
    idx = np.random.default_rng(5).choice(50, size=8, replace=False)
    model.eval()
    with torch.no_grad():
        mu, _ = model.encode(torch.tensor(x[idx], dtype=torch.float32), torch.tensor(c[idx], dtype=torch.float32))
    np.testing.assert_allclose(z, mu.numpy(), atol=1e-6)  # posterior means of drawn samples
    zs = latents_from_data(model, x, c, 8, np.random.default_rng(5), mode="sample")
    assert not np.allclose(zs, z)
    # no data yet: the prior
    zp = latents_from_data(model, None, None, 5, np.random.default_rng(1))
    np.testing.assert_array_equal(zp, prior_latents(5, 6, np.random.default_rng(1)))
    np.testing.assert_array_equal(latents_from_data(model, np.zeros((0, 57)), np.zeros((0, 2)), 5,
                                                    np.random.default_rng(1)), zp)
    with pytest.raises(DataError, match="outside"):
        latents_from_data(model, x + 2.0, c, 4, rng)
    with pytest.raises(ConfigError, match="mode"):
        latents_from_data(model, x, c, 4, rng, mode="median")  # type: ignore[arg-type]


def test_first_round_target_is_uniform() -> None:
    t = uniform_target((4, 5))
    assert t.shape == (4, 5) and t.sum() == pytest.approx(1.0) and np.ptp(t) == 0
    np.testing.assert_allclose(target_from_entropy(np.full((3, 3), -40.0)), uniform_target((3, 3)))


def test_target_shift_and_normalise_when_floor_not_binding() -> None:
    h = np.array([[-50.0, -40.0], [-30.0, -20.0]])
    # low part: the cells at or below the median, -50 and -40; after the shift they hold
    # (0 + 10) / 60 = 1/6 of the mass, above a 5 % floor: the target is the shifted map, normalised.
    np.testing.assert_allclose(target_from_entropy(h, floor=0.05), (h + 50.0) / 60.0)


def test_tempered_target_raises_the_shifted_map_to_the_power() -> None:
    h = np.array([[-50.0, -49.0], [-48.0, -47.0]])
    # shifted 0, 1, 2, 3; squared 0, 1, 4, 9: the low part (0 and 1) keeps 1/14 > 5 %, so the
    # floor does not bind and the target is the squared map, normalised
    np.testing.assert_allclose(target_from_entropy(h, power=2.0), np.array([[0, 1], [4, 9]]) / 14.0)
    np.testing.assert_array_equal(target_from_entropy(h, power=1.0), target_from_entropy(h))
    rng = np.random.default_rng(3)
    m = rng.normal(size=(20, 20))
    high = m > np.median(m)
    shares = [target_from_entropy(m, power=g)[high].sum() for g in (0.5, 1.0, 2.0, 4.0)]
    assert np.all(np.diff(shares) > 0)  # tempering concentrates
    for bad in (0.0, -1.0, math.inf, 11.0):
        with pytest.raises(ConfigError, match="power must be in"):
            target_from_entropy(m, power=bad)


def test_neyman_target_is_in_proportion_to_the_predicted_sd(rng) -> None:
    """H = dim / 2 log(2 pi e sigma^2): cells whose sigma is 1, 2, 3 and 4 times the least get
    mass 1 : 2 : 3 : 4 (the low half holds 3/10 > 5 %: no floor); the same sigmas from the
    Gaussian entropy of known variances give the same target."""
    dim = 57
    sigma = np.array([[1.0, 2.0], [3.0, 4.0]])
    h = gaussian_entropy(np.log(0.01 * sigma**2), dim)
    np.testing.assert_allclose(neyman_target(h, dim), sigma / 10.0, rtol=1e-12)
    np.testing.assert_allclose(neyman_target(np.full((3, 3), -40.0), dim), uniform_target((3, 3)))
    # the floor of the paper's target applies alike: a sharp map keeps 5 % on its low half
    m = np.zeros((10, 10))
    m[:3] = 2000.0
    t = neyman_target(m, dim)
    assert t.sum() == pytest.approx(1.0) and t[low_entropy_mask(m)].sum() == pytest.approx(0.05)
    # flatter than the paper's target on a map with a few sharp features
    h = rng.normal(scale=5.0, size=(30, 30))
    h[10:13] += 80.0
    top = h > np.quantile(h, 0.9)
    assert neyman_target(h, dim)[top].sum() < target_from_entropy(h)[top].sum()
    with pytest.raises(ConfigError, match="dim must be a positive integer"):
        neyman_target(h, 0)
    with pytest.raises(DataError, match="NaN"):
        neyman_target(np.array([[1.0, np.nan]]), dim)


def test_target_floor_is_met_exactly_when_binding() -> None:
    h = np.zeros((10, 10))
    h[:3] = 100.0  # a sharp map: the low part holds no mass after the shift
    t = target_from_entropy(h, floor=0.05)
    low = low_entropy_mask(h)
    assert t.sum() == pytest.approx(1.0)
    assert t[low].sum() == pytest.approx(0.05)
    assert t.min() > 0
    order = np.argsort(h.ravel(), kind="stable")  # the target ranks cells as the entropy does
    assert np.all(np.diff(t.ravel()[order]) >= 0)
    # known answer: 70 low cells share 5 %, 30 high cells 95 %
    np.testing.assert_allclose(t[3:], 0.05 / 70)
    np.testing.assert_allclose(t[:3], 0.95 / 30)


@settings(max_examples=60, deadline=None)
@given(
    h=arrays(np.float64, st.tuples(st.integers(2, 12), st.integers(2, 12)),
             elements=st.floats(-300, 100, allow_nan=False)),
    floor=st.floats(0.0, 0.4),
)
def test_target_properties(h: np.ndarray, floor: float) -> None:
    t = target_from_entropy(h, floor=floor)
    assert t.shape == h.shape
    assert np.all(t >= 0)
    assert t.sum() == pytest.approx(1.0)
    low = low_entropy_mask(h)
    if np.ptp(h) > 0:
        assert t[low].sum() >= floor - 1e-9
        # monotone in H: a higher-entropy cell never gets less mass
        order = np.argsort(h.ravel(), kind="stable")
        assert np.all(np.diff(t.ravel()[order]) >= -1e-12)


def test_target_bad_input() -> None:
    with pytest.raises(DataError, match="NaN"):
        target_from_entropy(np.array([[1.0, np.nan]]))
    with pytest.raises(DataError, match="2-d"):
        target_from_entropy(np.ones(4))
    with pytest.raises(ConfigError, match="floor"):
        target_from_entropy(np.ones((2, 2)), floor=1.0)
    h = np.arange(16.0).reshape(4, 4)
    with pytest.raises(ConfigError, match="cannot be met"):
        target_from_entropy(h, floor=0.6)  # the low half cannot hold 60 %
