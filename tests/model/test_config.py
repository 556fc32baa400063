"""ModelConfig: the paper's numbers as defaults, every bad field named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hapctl.config import from_mapping, to_mapping
from hapctl.errors import ConfigError
from hapctl.model.config import ARCHITECTURE_FIELDS, ModelConfig


def test_defaults_are_the_papers_numbers() -> None:
    cfg = ModelConfig()
    assert cfg.data_dim == 57 == 3 * 19
    assert cfg.cond_dim == 2
    assert cfg.latent_dim == 6
    assert cfg.depth == 4
    assert cfg.first_width == 300
    assert cfg.taper == 0.8
    assert cfg.dropout == 0.2
    assert cfg.batch_size == 256
    assert cfg.init_a == math.sqrt(5.0)
    assert cfg.widths == (300, 240, 192, 154)  # 300 * 0.8^k, rounded
    assert cfg.workspace_mm == (0.0, 0.0, 145.0, 145.0)


def test_default_encoding_is_fourier_and_plain_stays_selectable() -> None:
    # fourier passes the position-dependence test (test_salience.py); plain is the paper's form.
    assert ModelConfig().condition_encoding == "fourier"
    plain = ModelConfig(condition_encoding="plain")
    assert plain.cond_features == 2
    assert ModelConfig().cond_features == 2 * ModelConfig().fourier_features


def test_toml_mapping_round_trip() -> None:
    cfg = from_mapping(ModelConfig, {"condition_encoding": "plain", "kl_weight": 0.5,
                                     "workspace_mm": [0, 0, 100, 120]})
    assert cfg.workspace_mm == (0.0, 0.0, 100.0, 120.0)
    assert from_mapping(ModelConfig, to_mapping(cfg)) == cfg


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"latent_dim": 0}, "latent_dim"),
        ({"first_width": -3}, "first_width"),
        ({"taper": 1.5}, "taper"),
        ({"taper": 0.01, "depth": 4, "first_width": 3}, "taper"),
        ({"dropout": 1.0}, "dropout"),
        ({"batch_size": 0}, "batch_size"),
        ({"workspace_mm": (0.0, 0.0, -1.0, 10.0)}, "workspace_mm"),
        ({"workspace_mm": (0.0, 0.0, math.nan, 10.0)}, "workspace_mm"),
        ({"condition_encoding": "cosine"}, "condition_encoding"),
        ({"fourier_bandwidth_mm": 0.0}, "fourier_bandwidth_mm"),
        ({"kl_weight": -1.0}, "kl_weight"),
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"learning_rate_half_life_s": -1.0}, "learning_rate_half_life_s"),
        ({"learning_rate_half_life_s": math.nan}, "learning_rate_half_life_s"),
        ({"learning_rate_min": 2e-3}, "learning_rate_min"),
        ({"learning_rate_min": -1e-4}, "learning_rate_min"),
        ({"steps_per_data_s": math.inf}, "steps_per_data_s"),
        ({"replay_cell_mm": -1.0}, "replay_cell_mm"),
        ({"replay_cell_mm": math.inf}, "replay_cell_mm"),
        ({"replay_power": 5.0}, "replay_power"),
        ({"replay_power": math.nan}, "replay_power"),
        ({"ema_decay": 1.0}, "ema_decay"),
        ({"ema_decay": -0.1}, "ema_decay"),
        ({"ema_decay": math.nan}, "ema_decay"),
        ({"logvar_min": 3.0}, "logvar_max"),
        ({"cond_dim": 3}, "cond_dim"),
    ],
)
def test_bad_fields_are_named(changes: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        ModelConfig(**changes)


def test_the_learning_rate_halves_every_half_life_down_to_its_floor() -> None:
    constant = ModelConfig(learning_rate=1e-3)
    assert constant.learning_rate_at(0.0) == constant.learning_rate_at(1e6) == 1e-3
    cfg = ModelConfig(learning_rate=1e-3, learning_rate_half_life_s=50.0, learning_rate_min=2e-4)
    assert cfg.learning_rate_at(0.0) == pytest.approx(1e-3)
    assert cfg.learning_rate_at(50.0) == pytest.approx(5e-4)
    assert cfg.learning_rate_at(100.0) == pytest.approx(2.5e-4)
    assert cfg.learning_rate_at(150.0) == pytest.approx(2e-4)  # 1.25e-4 under the floor
    rates = [cfg.learning_rate_at(t) for t in np.linspace(0.0, 400.0, 81)]
    assert bool(np.all(np.diff(rates) <= 0.0))
    assert min(rates) == pytest.approx(2e-4)


def test_toml_names_the_bad_field() -> None:
    with pytest.raises(ConfigError, match="condition_encoding"):
        from_mapping(ModelConfig, {"condition_encoding": "cosine"})
    with pytest.raises(ConfigError, match="'widht'"):
        from_mapping(ModelConfig, {"widht": 3})


def test_architecture_lists_weight_defining_fields() -> None:
    arch = ModelConfig().architecture()
    assert set(arch) == set(ARCHITECTURE_FIELDS)
    assert arch["workspace_mm"] == [0.0, 0.0, 145.0, 145.0]
    assert "learning_rate" not in arch and "kl_weight" not in arch
