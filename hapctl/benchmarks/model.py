"""The CVAE benchmark: entropy-map latency and training throughput (medians over repeats).

`run_model_benchmark` times
- `entropy_map` on a grid x grid map with `latents` latent vectors (the batched pass, on as many
  single-threaded workers as torch has threads), and, for reference, the plain way: the full
  decoder on all latent x cell pairs in one float32 batch on torch's own threads;
- optimiser steps of `OnlineTrainer` at the configured batch size (256) on synthetic data.
The figures depend on the machine and on what else runs on it: report medians, and the thread
count used (`torch_threads`).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from hapctl.errors import ConfigError
from hapctl.model.config import ModelConfig


def _median_ms(fn: Any, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1000.0 * (time.perf_counter() - t0))
    return statistics.median(times), times


def naive_entropy_pass(model: Any, cond_mm: np.ndarray, latents: np.ndarray) -> np.ndarray:
    """The reference way: the whole decoder on every (latent, cell) pair in one float32 batch."""
    import torch

    from hapctl.model.cvae import as_tensor
    from hapctl.model.entropy import gaussian_entropy

    model.eval()
    with torch.inference_mode():
        c = as_tensor(cond_mm).repeat(latents.shape[0], 1)
        z = as_tensor(latents).repeat_interleave(cond_mm.shape[0], dim=0)
        _, logvar = model.decode(z, c)
        mean_lv = logvar[:, 0].reshape(latents.shape[0], -1).mean(dim=0)
    return gaussian_entropy(mean_lv.numpy(), model.config.data_dim)


def run_model_benchmark(config: ModelConfig | None = None, grid: int = 100, latents: int = 8,
                        repeats: int = 7, train_steps: int = 60, threads: int | None = None,
                        train_threads: int | None = 1, seed: int = 0, reference: bool = True
                        ) -> dict[str, Any]:
    """Time the entropy map and training; returns the benchmark's JSON summary.

    `threads`: torch threads of this process, which is also the entropy map's worker count
    (default: torch's, the number of cores). `train_threads`: the trainer's torch threads
    (OnlineTrainer's default 1; None uses `threads`)."""
    import torch

    from hapctl.model.entropy import cell_centres, entropy_map, grid_conditions, prior_latents
    from hapctl.model.synthetic import FeatureField, uniform_positions
    from hapctl.model.train import OnlineTrainer

    cfg = config if config is not None else ModelConfig()
    if grid < 2 or latents < 1 or repeats < 1 or train_steps < 1:
        raise ConfigError("grid >= 2, latents >= 1, repeats >= 1 and train_steps >= 1 are needed")
    if threads is not None:
        if threads < 1:
            raise ConfigError(f"threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    trainer = OnlineTrainer(cfg, seed=seed, threads=train_threads)
    field = FeatureField(workspace_mm=cfg.workspace_mm)
    c = uniform_positions(cfg.workspace_mm, 8192, rng)
    trainer.add(field.sample(c, rng), c)

    x0, y0, x1, y1 = cfg.workspace_mm
    xs, ys = cell_centres(x0, x1, grid), cell_centres(y0, y1, grid)
    z = prior_latents(latents, cfg.latent_dim, rng)
    model = trainer.model
    entropy_map(model, xs, ys, z)  # warm-up
    ent_ms, ent_all = _median_ms(lambda: entropy_map(model, xs, ys, z), repeats)
    out: dict[str, Any] = {
        "entropy_map_ms": ent_ms,
        "entropy_map_ms_all": ent_all,
        "grid": [grid, grid],
        "latents": latents,
        "conditions": grid * grid * latents,
    }
    if reference:
        cond = grid_conditions(xs, ys)
        naive_entropy_pass(model, cond, z)
        naive_ms, _ = _median_ms(lambda: naive_entropy_pass(model, cond, z), max(3, repeats // 2))
        fast = entropy_map(model, xs, ys, z).ravel()
        ref = naive_entropy_pass(model, cond, z)
        out["entropy_map_naive_ms"] = naive_ms
        out["entropy_map_max_abs_diff_nats"] = float(np.max(np.abs(fast - ref)))

    trainer.train_steps(5)  # warm-up
    rates = []
    for _ in range(max(3, repeats // 2)):
        r = trainer.train_steps(train_steps)
        rates.append(r["steps"] / r["elapsed_s"])
    out.update({
        "train_steps_per_s": statistics.median(rates),
        "train_steps_per_s_all": rates,
        "batch_size": cfg.batch_size,
        "condition_encoding": cfg.condition_encoding,
        "parameters": model.n_parameters(),
        "torch_threads": torch.get_num_threads(),
        "entropy_map_workers": torch.get_num_threads(),
        "train_threads": train_threads if train_threads is not None else torch.get_num_threads(),
        "repeats": repeats,
        "targets": {"entropy_map_ms": 300.0, "train_steps_per_s": 80.0},
    })
    return out
