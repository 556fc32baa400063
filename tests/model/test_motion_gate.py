"""The velocity gate of the decoder (`ModelConfig.motion_coupling = "gate"`): a term linear in the
scaled velocity, off by default, and old checkpoints still load."""

from __future__ import annotations

import re

import pytest
import torch
import torch.nn.functional as F

from hapctl.errors import CheckpointError, ConfigError
from hapctl.model.config import ModelConfig
from hapctl.model.cvae import CVAE
from hapctl.model.train import OnlineTrainer, load_model

GATE = ModelConfig(motion_condition=True, motion_coupling="gate", first_width=40, depth=2)


def _conditions(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(n, 2, generator=g) * 145.0
    vel = (torch.rand(n, 2, generator=g) - 0.5) * 240.0
    return torch.cat((pos, vel), dim=1)


def test_the_gate_adds_gains_times_the_scaled_velocity_before_the_sigmoid() -> None:
    torch.manual_seed(3)
    m = CVAE(GATE).eval()
    assert m.dec_gate is not None
    c = _conditions(50, 1)
    z = torch.randn(50, GATE.latent_dim)
    with torch.no_grad():
        mean, _ = m.decode(z, c)
        # the reference, written out: the decoder's last hidden layer, then a + B_x v_x + B_y v_y
        fc = m.encode_condition(c)
        h = torch.cat((z, fc), dim=1)
        for layer in m.decoder:
            h = F.leaky_relu(layer(h), GATE.leaky_slope)
        v = c[:, 2:4] / GATE.motion_scale_mm_s
        gains = m.dec_gate(h)
        d = GATE.data_dim
        want = torch.sigmoid(m.dec_mean(h) + gains[:, :d] * v[:, :1] + gains[:, d:] * v[:, 1:])
    torch.testing.assert_close(mean, want, rtol=0, atol=1e-6)
    assert (mean - torch.sigmoid(m.dec_mean(h))).abs().max() > 1e-3  # the gate does something


def test_at_rest_the_gate_adds_nothing() -> None:
    torch.manual_seed(5)
    m = CVAE(GATE).eval()
    c = _conditions(20, 2)
    c[:, 2:] = 0.0
    z = torch.zeros(20, GATE.latent_dim)
    assert m.dec_gate is not None
    with torch.no_grad():
        with_gate, _ = m.decode(z, c)
        m.dec_gate.weight.normal_()  # any gains: v = 0 multiplies them away
        m.dec_gate.bias.normal_()
        other_gains, _ = m.decode(z, c)
    torch.testing.assert_close(with_gate, other_gains, rtol=0, atol=0)


def test_the_default_has_no_gate() -> None:
    for config in (ModelConfig(), ModelConfig(motion_condition=True)):
        m = CVAE(config)
        assert m.dec_gate is None
        assert not any("gate" in k for k in m.state_dict())
    gated = CVAE(GATE)
    assert gated.n_parameters() - CVAE(GATE.replace(motion_coupling="append")).n_parameters() == 40 * 2 * 57 + 2 * 57


def test_a_checkpoint_without_the_coupling_field_loads_as_append(tmp_path) -> None:
    small = ModelConfig(motion_condition=True, first_width=40, depth=2)
    path = OnlineTrainer(small, seed=0).save(tmp_path / "m.pt")
    state = torch.load(path, weights_only=True)
    del state["config"]["motion_coupling"]  # as written before the gate existed
    torch.save(state, path)
    assert load_model(path, small).dec_gate is None
    gated = OnlineTrainer(GATE, seed=0).save(tmp_path / "g.pt")
    assert load_model(gated).dec_gate is not None
    with pytest.raises(CheckpointError, match=re.escape("motion_coupling: checkpoint 'gate', model 'append'")):
        load_model(gated, GATE.replace(motion_coupling="append"))


@pytest.mark.parametrize("changes", [
    {"motion_coupling": "gate"},  # without motion_condition there is no velocity to gate
    {"motion_condition": True, "motion_coupling": "product"},
])
def test_bad_coupling_settings_are_named(changes: dict[str, object]) -> None:
    with pytest.raises(ConfigError, match="motion_coupling"):
        ModelConfig(**changes)  # type: ignore[arg-type]
