"""The paper's CVAE tactile model: config, network, entropy maps, online training, evaluation.

`import hapctl.model` stays light (no torch); the torch-backed names load on first use:

    from hapctl.model import ModelConfig, CVAE, OnlineTrainer, entropy_map, target_from_entropy
"""

from __future__ import annotations

import importlib
from typing import Any

from hapctl.model.config import ModelConfig

_LAZY = {
    "CVAE": "hapctl.model.cvae",
    "OnlineTrainer": "hapctl.model.train",
    "load_model": "hapctl.model.train",
    "entropy_map": "hapctl.model.entropy",
    "epistemic_map": "hapctl.model.entropy",
    "information_map": "hapctl.model.entropy",
    "latents_from_data": "hapctl.model.entropy",
    "prior_latents": "hapctl.model.entropy",
    "target_from_entropy": "hapctl.model.entropy",
    "neyman_target": "hapctl.model.entropy",
    "uniform_target": "hapctl.model.entropy",
    "gaussian_entropy": "hapctl.model.entropy",
    "reconstruction_mse": "hapctl.model.evaluate",
    "conditional_mse": "hapctl.model.evaluate",
    "FeatureField": "hapctl.model.synthetic",
    "HeteroscedasticField": "hapctl.model.synthetic",
}

__all__ = ["ModelConfig", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hapctl.model' has no attribute {name!r}")
