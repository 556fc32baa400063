"""Held-out MSEs against hand computation; the model's mode is left as it was."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hapctl.errors import ConfigError, DataError
from hapctl.model.config import ModelConfig
from hapctl.model.cvae import CVAE
from hapctl.model.evaluate import conditional_mse, reconstruction_mse


@pytest.fixture
def model_and_data(rng):
    torch.manual_seed(0)
    m = CVAE(ModelConfig())
    x = rng.uniform(0, 1, (40, 57))
    c = rng.uniform(0, 145, (40, 2))
    return m, x, c


def test_conditional_mse_is_decoder_mean_at_prior_mean_latent(model_and_data) -> None:
    m, x, c = model_and_data
    m.eval()
    with torch.no_grad():
        mean, _ = m.decode(torch.zeros(40, 6), torch.tensor(c, dtype=torch.float32))
    per = ((mean.double().numpy() - x) ** 2).mean(axis=1)
    m.train()
    got = conditional_mse(m, x, c, reduction="none")
    np.testing.assert_allclose(got, per, rtol=1e-5)
    assert conditional_mse(m, x, c) == pytest.approx(per.mean(), rel=1e-5)
    assert m.training


def test_reconstruction_mse_decodes_the_posterior_mean(model_and_data) -> None:
    m, x, c = model_and_data
    m.eval()
    xt, ct = torch.tensor(x, dtype=torch.float32), torch.tensor(c, dtype=torch.float32)
    with torch.no_grad():
        mu, _ = m.encode(xt, ct)
        mean, _ = m.decode(mu, ct)
    ref = float(((mean.double().numpy() - x) ** 2).mean())
    assert reconstruction_mse(m, x, c) == pytest.approx(ref, rel=1e-5)
    assert not m.training  # left in eval mode, as it was


def test_perfect_prediction_gives_zero(model_and_data) -> None:
    m, _, c = model_and_data
    m.eval()
    with torch.no_grad():
        mean, _ = m.decode(torch.zeros(40, 6), torch.tensor(c, dtype=torch.float32))
    assert conditional_mse(m, mean.numpy(), c) == pytest.approx(0.0, abs=1e-12)


def test_bad_input(model_and_data) -> None:
    m, x, c = model_and_data
    with pytest.raises(DataError, match="empty"):
        conditional_mse(m, np.zeros((0, 57)), np.zeros((0, 2)))
    with pytest.raises(DataError, match="outside"):
        reconstruction_mse(m, x * 3, c)
    with pytest.raises(DataError, match="shape"):
        reconstruction_mse(m, x, c.T)
    with pytest.raises(ConfigError, match="reduction"):
        conditional_mse(m, x, c, reduction="sum")  # type: ignore[arg-type]


def test_no_dropout_in_train_mode_either(model_and_data) -> None:
    m, x, c = model_and_data
    m.eval()
    a = (conditional_mse(m, x, c), reconstruction_mse(m, x, c))
    m.train()
    b = (conditional_mse(m, x, c), reconstruction_mse(m, x, c))
    assert a == b and m.training
