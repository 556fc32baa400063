"""A run's final model plus a kernel average of its own residuals nearby (docs/science.md §35).

The model's prediction at a test window, corrected by the residuals (sample minus the final
model's prediction) of the run's own training samples near it: sum_i w_i r_i / (sum_i w_i + lam),
with w_i = exp(-d_i^2 / (2 h^2)), d_i the distance in position (mm) and, with alpha > 0, in the
direction of travel scaled to alpha mm per unit. A local estimator on top of the model: where a
strategy has many samples the correction follows them, where it has few it shrinks to the model.
Feature-cell MSE, x 1e-4, on the run's own test set; `base` is the run's own figure.

    python results/motion-gate/residual_kernel.py RUN [RUN ...]

One JSON line per run: `base` and, per alpha, h (mm) and lam, the corrected figure
(`a{alpha}_h{h}_l{lam}`).
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from hapctl.loop.testset import sim_testset, stored_noise_stream
from hapctl.study.diagnostics import load_sim_run, sample_conditions

BANDWIDTHS_MM = (0.5, 1.0, 2.0)
SHRINKAGES = (0.5, 2.0, 8.0)
DIRECTION_MM = (0.0, 2.0)  # alpha: 0, position only; 2, a reversed direction counts as 4 mm away


def predict(model: Any, c: np.ndarray) -> np.ndarray:
    """The model's conditional mean, decode(0, c), as in `hapctl.model.conditional_mse`."""
    with torch.inference_mode():
        cb = torch.from_numpy(c.astype(np.float32))
        z = torch.zeros((len(c), model.config.latent_dim))
        return model._decode(z, model.encode_condition(cb), None)[0].double().numpy()


def embed(c: np.ndarray, alpha: float) -> np.ndarray:
    """Position (mm) and the unit direction of travel times alpha (zero below 5 mm/s)."""
    v = c[:, 2:4]
    speed = np.linalg.norm(v, axis=1, keepdims=True)
    heading = np.where(speed > 5.0, v / np.maximum(speed, 1e-9), 0.0)
    return np.hstack([c[:, :2], alpha * heading])


def score(path: str) -> dict[str, object]:
    run, scene, cfg, model, tare = load_sim_run(path)
    lc = cfg.loop
    parts = [sample_conditions(ep.samples, True) for ep in run.episodes]
    x = np.concatenate([p[0] for p in parts])
    c = np.concatenate([p[1] for p in parts])
    ts = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, lc.feature_radius_mm,
                     str(run.config["loop"].get("test_axes", "x")), noise_seed=stored_noise_stream(run.config))
    xt, ct, f = ts.x(tare.normalise), ts.conditions(True), ts.feature
    residual = x - predict(model, c)
    mt = predict(model, ct)[f]
    out: dict[str, object] = {"run": path, "base": round(float(((mt - xt[f]) ** 2).mean()) * 1e4, 4)}
    for alpha in DIRECTION_MM:
        e = embed(c, alpha)
        q = embed(ct[f], alpha)
        tree = cKDTree(e)
        for h in BANDWIDTHS_MM:
            near = tree.query_ball_point(q, 3.0 * h)
            w_list = [np.exp(-0.5 * ((e[idx] - q[j]) ** 2).sum(axis=1) / h**2) for j, idx in enumerate(near)]
            for lam in SHRINKAGES:
                corr = np.zeros_like(mt)
                for j, (idx, w) in enumerate(zip(near, w_list, strict=True)):
                    if idx:
                        corr[j] = (w @ residual[idx]) / (w.sum() + lam)
                out[f"a{alpha}_h{h}_l{lam}"] = round(float(((mt + corr - xt[f]) ** 2).mean()) * 1e4, 4)
    return out


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(json.dumps(score(arg)), flush=True)
