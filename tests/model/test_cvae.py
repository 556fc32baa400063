"""The network against the paper's numbers; the loss against torch.distributions."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from scipy import stats
from torch import nn
from torch.distributions import Normal, kl_divergence

from hapctl.model.config import ModelConfig
from hapctl.model.cvae import (
    CVAE,
    beta_weighted,
    dropout_mask,
    gaussian_nll,
    keep_probability,
    kl_to_standard_normal,
    soft_bound,
)


def _shapes(layers: list[Any]) -> list[tuple[int, int]]:
    return [(layer.in_features, layer.out_features) for layer in layers]


def test_architecture_is_the_papers_plain() -> None:
    m = CVAE(ModelConfig(condition_encoding="plain"))
    # encoder: 57 data + 2 condition -> 300 -> 240 -> 192 -> 154 -> (mu, logvar) in R^6
    assert _shapes(list(m.encoder)) == [(59, 300), (300, 240), (240, 192), (192, 154)]
    assert _shapes([m.enc_mu, m.enc_logvar]) == [(154, 6), (154, 6)]
    # decoder mirrored: 6 latent + 2 condition -> 154 -> 192 -> 240 -> 300 -> mean (57), logvar (1)
    assert _shapes(list(m.decoder)) == [(8, 154), (154, 192), (192, 240), (240, 300)]
    assert _shapes([m.dec_mean, m.dec_logvar]) == [(300, 57), (300, 1)]


def test_architecture_fourier_widens_only_the_condition_input() -> None:
    cfg = ModelConfig(condition_encoding="fourier", fourier_features=32)
    m = CVAE(cfg)
    assert m.encoder[0].in_features == 57 + 64
    assert m.decoder[0].in_features == 6 + 64
    assert [layer.out_features for layer in m.encoder] == [300, 240, 192, 154]
    assert m.omega.shape == (2, 32)


def test_leaky_relu_hidden_sigmoid_mean_scalar_variance(rng) -> None:
    cfg = ModelConfig(condition_encoding="plain")
    m = CVAE(cfg).eval()
    # Leaky ReLU on the hidden layers: feed the decoder by hand and compare.
    z = torch.from_numpy(rng.standard_normal((5, 6)).astype(np.float32))
    c = torch.from_numpy(rng.uniform(0, 145, (5, 2)).astype(np.float32))
    h = torch.cat((z, (c - 72.5) / 72.5), dim=1)
    for layer in m.decoder:
        pre = layer(h)
        h = torch.where(pre > 0, pre, cfg.leaky_slope * pre)
    mean, logvar = m.decode(z, c)
    torch.testing.assert_close(mean, torch.sigmoid(m.dec_mean(h)))
    torch.testing.assert_close(logvar, soft_bound(m.dec_logvar(h), cfg.logvar_min, cfg.logvar_max))
    assert logvar.shape == (5, 1)  # one scalar variance per output
    assert bool(((mean > 0) & (mean < 1)).all())


def test_torch_linear_default_init_is_kaiming_uniform_a_sqrt5() -> None:
    # The paper's init is torch's default for nn.Linear: the same draws from the same seed.
    torch.manual_seed(5)
    layer = nn.Linear(300, 240)
    torch.manual_seed(5)
    w = torch.empty(240, 300)
    nn.init.kaiming_uniform_(w, a=math.sqrt(5.0))
    torch.testing.assert_close(layer.weight.detach(), w, rtol=0, atol=0)


def test_model_init_is_kaiming_uniform_with_the_configured_a() -> None:
    torch.manual_seed(0)
    m = CVAE(ModelConfig())
    for layer in m.linears():
        fan_in = layer.in_features
        # gain sqrt(2 / (1 + a^2)) with a = sqrt(5): bound = gain * sqrt(3 / fan_in) = 1 / sqrt(fan_in)
        bound = 1.0 / math.sqrt(fan_in)
        w = layer.weight.detach().numpy().ravel()
        assert np.abs(w).max() <= bound + 1e-7
        if w.size > 5000:  # uniform on [-bound, bound]
            assert stats.kstest(w, stats.uniform(-bound, 2 * bound).cdf).pvalue > 1e-3
        b = layer.bias.detach().numpy()
        assert np.abs(b).max() <= bound + 1e-7
    # The field is used: a = 0 gives bound sqrt(6 / fan_in), well above 1 / sqrt(fan_in).
    m0 = CVAE(ModelConfig(init_a=0.0))
    w0 = m0.linears()[1].weight.detach().abs().max().item()  # the encoder's second layer
    assert w0 > 1.5 / math.sqrt(300)


def test_dropout_only_in_training(rng) -> None:
    m = CVAE(ModelConfig())
    x = torch.from_numpy(rng.uniform(0, 1, (64, 57)).astype(np.float32))
    c = torch.from_numpy(rng.uniform(0, 145, (64, 2)).astype(np.float32))
    m.eval()
    a, b = m.encode(x, c), m.encode(x, c)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    m.train()
    g = torch.Generator().manual_seed(1)
    assert not torch.equal(m.encode(x, c, g)[0], m.encode(x, c, g)[0])


def test_dropout_mask_rate_and_scale() -> None:
    g = torch.Generator().manual_seed(3)
    mask = dropout_mask((400, 1000), 0.2, g)
    keep = keep_probability(0.2)
    assert abs(keep - 0.8) < 2**-16
    values = np.unique(mask.numpy())
    assert values.size == 2 and values[0] == 0.0 and abs(values[1] - 1.0 / keep) < 1e-6
    frac = float((mask > 0).float().mean())
    se = math.sqrt(keep * (1 - keep) / mask.numel())
    assert abs(frac - keep) < 5 * se
    assert abs(float(mask.mean()) - 1.0) < 5 * se / keep  # expectation preserved


def test_reparameterisation_std_is_exp_half_logvar() -> None:
    mu = torch.full((200000, 2), 0.5)
    logvar = torch.tensor([[math.log(4.0), math.log(0.25)]]).expand(200000, 2)
    z = CVAE.reparameterize(mu, logvar, torch.Generator().manual_seed(0))
    std = z.std(dim=0)
    torch.testing.assert_close(std, torch.tensor([2.0, 0.5]), rtol=0.01, atol=0)
    torch.testing.assert_close(z.mean(dim=0), torch.tensor([0.5, 0.5]), rtol=0, atol=0.01)


def test_nll_is_gaussian_log_likelihood_with_std_exp_half_logvar(rng) -> None:
    x = torch.from_numpy(rng.uniform(0, 1, (50, 57)))
    mean = torch.from_numpy(rng.uniform(0, 1, (50, 57)))
    logvar = torch.from_numpy(rng.uniform(-8, 1, (50, 1)))
    ref = -Normal(mean, torch.exp(0.5 * logvar)).log_prob(x).sum(dim=1)
    torch.testing.assert_close(gaussian_nll(x, mean, logvar), ref)
    full = logvar.expand(50, 57)  # the per-dimension form agrees
    torch.testing.assert_close(gaussian_nll(x, mean, full), ref)


def test_beta_nll_gives_the_mean_a_squared_error_gradient_and_keeps_the_variance_optimum(rng) -> None:
    x = torch.from_numpy(rng.uniform(0, 1, (40, 57)))
    mean = torch.from_numpy(rng.uniform(0, 1, (40, 57))).requires_grad_()
    logvar = torch.from_numpy(rng.uniform(-12, -2, (40, 1))).requires_grad_()
    per = gaussian_nll(x, mean, logvar)
    torch.testing.assert_close(beta_weighted(per, logvar, 0.0), per.mean())  # the paper's NLL
    # beta = 1: the mean's gradient is the residual, whatever sigma each row predicts
    (g,) = torch.autograd.grad(beta_weighted(per, logvar, 1.0), mean, retain_graph=True)
    ratio = g / (mean - x).detach()
    torch.testing.assert_close(ratio, torch.full_like(ratio, float(ratio[0, 0])))
    # ... while the plain NLL divides it by sigma^2: rows with the most noise learn least
    (g0,) = torch.autograd.grad(per.mean(), mean, retain_graph=True)
    r0 = (g0 / (mean - x).detach())[:, 0]
    assert float(r0.max() / r0.min()) > 1e3
    # the variance's optimum is unchanged: sigma^2 = |x - mean|^2 / D zeroes its gradient
    lv = torch.log((x - mean).detach().square().mean(dim=1, keepdim=True)).requires_grad_()
    (gv,) = torch.autograd.grad(beta_weighted(gaussian_nll(x, mean.detach(), lv), lv, 0.5), lv)
    torch.testing.assert_close(gv, torch.zeros_like(gv))


def test_kl_matches_torch_distributions(rng) -> None:
    mu = torch.from_numpy(rng.normal(0, 2, (40, 6)))
    logvar = torch.from_numpy(rng.uniform(-4, 3, (40, 6)))
    ref = kl_divergence(Normal(mu, torch.exp(0.5 * logvar)), Normal(0.0, 1.0)).sum(dim=1)
    torch.testing.assert_close(kl_to_standard_normal(mu, logvar), ref)


def test_loss_combines_nll_and_weighted_kl(rng) -> None:
    cfg = ModelConfig(kl_weight=0.3)
    m = CVAE(cfg).eval()
    x = torch.from_numpy(rng.uniform(0, 1, (32, 57)).astype(np.float32))
    c = torch.from_numpy(rng.uniform(0, 145, (32, 2)).astype(np.float32))
    loss, nll, kl = m.loss(x, c, torch.Generator().manual_seed(0))
    torch.testing.assert_close(loss, nll + 0.3 * kl)
    assert float(kl.detach()) >= 0.0
    beta = CVAE(ModelConfig(kl_weight=0.3, nll_beta=0.5)).eval()
    beta.load_state_dict(m.state_dict())
    loss_b, nll_b, kl_b = beta.loss(x, c, torch.Generator().manual_seed(0))
    torch.testing.assert_close((nll_b, kl_b), (nll, kl))  # the reported NLL is the plain one
    mean, logvar, _, _ = beta(x, c, torch.Generator().manual_seed(0))
    w = torch.exp(0.5 * logvar[:, 0])
    torch.testing.assert_close(loss_b, (w * gaussian_nll(x, mean, logvar)).sum() / w.sum() + 0.3 * kl)


def test_soft_bound_is_smooth_clamp() -> None:
    raw = torch.linspace(-40, 30, 1001, dtype=torch.float64)
    out = soft_bound(raw, -14.0, 2.0)
    # soft: the far tail of each side leaks by less than exp(-(hi - lo)) past the other bound
    assert float(out.min()) > -14.0 - 1e-6 and float(out.max()) < 2.0 + 1e-6
    assert bool((out[1:] > out[:-1]).all())  # strictly monotone
    far = soft_bound(torch.tensor([-1e4, 1e4]), -14.0, 2.0)  # float32 saturates at the bounds
    assert far.tolist() == [-14.0, 2.0]
    mid = soft_bound(torch.tensor([-6.0]), -14.0, 2.0)
    assert abs(float(mid) + 6.0) < 0.01  # the identity well inside the bounds


def test_condition_encodings() -> None:
    plain = CVAE(ModelConfig(condition_encoding="plain", workspace_mm=(10.0, 20.0, 110.0, 70.0)))
    corners = torch.tensor([[10.0, 20.0], [110.0, 70.0], [60.0, 45.0]])
    torch.testing.assert_close(plain.encode_condition(corners),
                               torch.tensor([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.0]]))
    cfg = ModelConfig(fourier_features=16, fourier_bandwidth_mm=5.0, fourier_seed=4)
    f1, f2 = CVAE(cfg), CVAE(cfg)
    torch.testing.assert_close(f1.omega, f2.omega, rtol=0, atol=0)  # seeded, not global RNG
    feats = f1.encode_condition(corners)
    assert feats.shape == (3, 32)
    torch.testing.assert_close(feats[:, :16].square() + feats[:, 16:].square(), torch.ones(3, 16))
    # frequencies ~ N(0, 1/l^2): their std scales with 1 / bandwidth
    wide = CVAE(ModelConfig(fourier_features=4096, fourier_bandwidth_mm=5.0)).omega.std().item()
    assert abs(wide - 0.2) < 0.01
