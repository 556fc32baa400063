"""What the studies report about a trained CVAE on held-out data.

- `reconstruction_mse`: encode each held-out sample, decode the posterior mean, compare.
- `conditional_mse`: predict each held-out sample from its position alone: the decoder mean at
  the position with the prior-mean latent z = 0.
Both are squared errors in normalised electrode units, averaged over the 57 values (and over the
samples unless `reduction="none"`, which returns one value per sample, e.g. to average over
feature cells only). Evaluated in inference mode without dropout; the model's mode is not
touched (while a trainer runs, evaluate `OnlineTrainer.model_copy()`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np

from hapctl.errors import ConfigError
from hapctl.model.data import check_pairs

if TYPE_CHECKING:
    import torch

    from hapctl.model.cvae import CVAE

Reduction = Literal["mean", "none"]
EVAL_BATCH = 16384


def _evaluate(model: CVAE, x: np.ndarray, c: np.ndarray, reduction: Reduction,
              predict: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> float | np.ndarray:
    import torch

    from hapctl.model.cvae import as_tensor

    if reduction not in ("mean", "none"):
        raise ConfigError(f"reduction must be 'mean' or 'none', got {reduction!r}")
    xa, ca = check_pairs(x, c, model.config.data_dim, cond_width=model.config.cond_width)
    per_sample = np.empty(xa.shape[0])
    with torch.inference_mode():
        for s in range(0, xa.shape[0], EVAL_BATCH):
            xb, cb = as_tensor(xa[s:s + EVAL_BATCH]), as_tensor(ca[s:s + EVAL_BATCH])
            mean = predict(xb, cb)
            per_sample[s:s + EVAL_BATCH] = (mean - xb).square().mean(dim=1).double().numpy()
    return per_sample if reduction == "none" else float(per_sample.mean())


def reconstruction_mse(model: CVAE, x: np.ndarray, c: np.ndarray,
                       reduction: Reduction = "mean") -> float | np.ndarray:
    """MSE of decode(mu(x, c), c) against x: how well the model compresses the data."""

    def predict(xb: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
        fc = model.encode_condition(cb)
        mu, _ = model._encode(xb, fc, None)
        return model._decode(mu, fc, None)[0]

    return _evaluate(model, x, c, reduction, predict)


def conditional_mse(model: CVAE, x: np.ndarray, c: np.ndarray,
                    reduction: Reduction = "mean") -> float | np.ndarray:
    """MSE of decode(0, c) against x: how well the model predicts data from position alone."""
    import torch

    def predict(xb: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
        z = torch.zeros((cb.shape[0], model.config.latent_dim), dtype=torch.float32)
        return model._decode(z, model.encode_condition(cb), None)[0]

    return _evaluate(model, x, c, reduction, predict)
