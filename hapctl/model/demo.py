"""The model demo: train the CVAE online on a synthetic tactile field, map its entropy, draw it.

Reusable pieces for `hapctl demo` and notebooks (the closed loop will replace the uniform
collection here with planned episodes):

- `collect_and_train`: feed a trainer in chunks of collected data, training the owed budget
  after each chunk, as the loop does;
- `map_entropy`: the entropy map on a grid and the planner's target from it;
- `evaluate_on_field`: held-out raster data, MSEs (all cells and feature cells), salience AUC;
- `run_model_demo`: all of it on the embedded default scene, with a PNG and a checkpoint.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import ConfigError
from hapctl.model.config import ModelConfig
from hapctl.model.synthetic import FeatureField, uniform_positions

SAMPLE_RATE_HZ = 100.0  # BioTac electrode rate: one data point per sample


def collect_and_train(trainer: Any, field: FeatureField, data_s: float, rng: np.random.Generator,
                      chunk_s: float = 1.0, rate_hz: float = SAMPLE_RATE_HZ,
                      positions: Callable[[int, np.random.Generator], np.ndarray] | None = None,
                      ) -> dict[str, float]:
    """Collect `data_s` seconds of samples at `rate_hz` (uniform positions unless `positions` is
    given), adding each `chunk_s` chunk to `trainer` and training its owed budget after it."""
    if not (data_s > 0 and chunk_s > 0 and rate_hz > 0):
        raise ConfigError("data_s, chunk_s and rate_hz must be positive")
    where = positions or (lambda n, g: uniform_positions(field.workspace_mm, n, g))
    t0 = time.perf_counter()
    train_s = 0.0
    steps = 0
    done = 0.0
    last: dict[str, float] = {}
    while done < data_s - 1e-9:
        dt = min(chunk_s, data_s - done)
        n = max(1, round(dt * rate_hz))
        c = where(n, rng)
        trainer.add(field.sample(c, rng), c)
        last = trainer.train_for(dt)
        train_s += last["elapsed_s"]
        steps += int(last["steps"])
        done += dt
    return {"data_s": done, "samples": float(trainer.n_samples), "steps": float(steps),
            "train_s": train_s, "wall_s": time.perf_counter() - t0,
            "loss": last.get("loss", float("nan"))}


def map_entropy(model: Any, workspace_mm: tuple[float, float, float, float], grid: int,
                latents: np.ndarray, floor: float = 0.05
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xs_mm, ys_mm, entropy (grid, grid), target (grid, grid)) over the workspace."""
    from hapctl.model.entropy import cell_centres, entropy_map, target_from_entropy

    x0, y0, x1, y1 = workspace_mm
    xs, ys = cell_centres(x0, x1, grid), cell_centres(y0, y1, grid)
    h = entropy_map(model, xs, ys, latents)
    return xs, ys, h, target_from_entropy(h, floor=floor)


def raster_positions(workspace_mm: tuple[float, float, float, float], step_mm: float) -> np.ndarray:
    """Cell centres of a raster over the workspace with spacing about `step_mm`, (N, 2) mm."""
    from hapctl.model.entropy import cell_centres, grid_conditions

    x0, y0, x1, y1 = workspace_mm
    nx = max(1, round((x1 - x0) / step_mm))
    ny = max(1, round((y1 - y0) / step_mm))
    return grid_conditions(cell_centres(x0, x1, nx), cell_centres(y0, y1, ny))


def evaluate_on_field(model: Any, field: FeatureField, entropy: np.ndarray, xs_mm: np.ndarray,
                      ys_mm: np.ndarray, target: np.ndarray, rng: np.random.Generator,
                      step_mm: float = 2.5) -> dict[str, float]:
    """Held-out figures on a fresh raster pass over `field`."""
    from hapctl.loop.salience import roc_auc
    from hapctl.model.evaluate import conditional_mse, reconstruction_mse

    c = raster_positions(field.workspace_mm, step_mm)
    x = field.sample(c, rng)
    near = field.feature_distance_mm(c) <= field.footprint_radius_mm
    cond = np.asarray(conditional_mse(model, x, c, reduction="none"))
    mask = field.feature_mask(xs_mm, ys_mm)
    return {
        "auc": roc_auc(entropy, mask),
        "feature_share": float(mask.mean()),
        "target_feature_mass": float(target[mask].sum()),
        "reconstruction_mse": float(np.asarray(reconstruction_mse(model, x, c))),
        "conditional_mse": float(cond.mean()),
        "conditional_mse_features": float(cond[near].mean()),
        "raw_variance_features": float(x[near].var(axis=0).mean()),
        "heldout_samples": float(len(c)),
    }


@dataclass(frozen=True)
class ModelDemoResult:
    """What the model demo did and found."""

    encoding: str
    seed: int
    data_s: float
    samples: int
    steps: int
    train_s: float
    steps_per_s: float
    entropy_min: float
    entropy_max: float
    auc: float
    feature_share: float
    target_feature_mass: float
    reconstruction_mse: float
    conditional_mse: float
    conditional_mse_features: float
    raw_variance_features: float
    png: str | None
    checkpoint: str | None

    def summary(self) -> dict[str, Any]:
        return asdict(self)


def run_model_demo(out_dir: str | Path | None = "demo-out", seed: int = 0, data_s: float = 30.0,
                   config: ModelConfig | None = None, grid: int = 100, n_latents: int = 8,
                   field: FeatureField | None = None) -> ModelDemoResult:
    """Train on `data_s` seconds of uniformly collected data from the default feature field,
    map the entropy, evaluate on a held-out raster; write `entropy_map.png` and `model.pt`
    into `out_dir` (nothing when it is None)."""
    from hapctl.model.entropy import latents_from_data
    from hapctl.model.plot import plot_entropy_map
    from hapctl.model.train import OnlineTrainer

    cfg = config if config is not None else ModelConfig()
    fld = field if field is not None else FeatureField(workspace_mm=cfg.workspace_mm)
    rng = np.random.default_rng(seed)
    trainer = OnlineTrainer(cfg, seed=seed)
    run = collect_and_train(trainer, fld, data_s, rng)
    x, c = trainer.data(start=max(0, trainer.n_samples - int(SAMPLE_RATE_HZ * 30)))  # last round
    z = latents_from_data(trainer.served_model, x, c, n_latents, rng)
    xs, ys, h, target = map_entropy(trainer.served_model, fld.workspace_mm, grid, z)
    figures = evaluate_on_field(trainer.served_model, fld, h, xs, ys, target, rng)
    png = ckpt = None
    if out_dir is not None:
        out = Path(out_dir)
        png = str(plot_entropy_map(
            out / "entropy_map.png", xs, ys, h, target, fld.feature_mask(xs, ys), c[::4],
            title=f"CVAE ({cfg.condition_encoding}) after {run['data_s']:.0f} s of data, "
                  f"{int(run['steps'])} steps: AUC {figures['auc']:.3f}"))
        ckpt = str(trainer.save(out / "model.pt"))
    return ModelDemoResult(
        encoding=cfg.condition_encoding, seed=seed, data_s=run["data_s"],
        samples=int(run["samples"]), steps=int(run["steps"]), train_s=run["train_s"],
        steps_per_s=run["steps"] / run["train_s"] if run["train_s"] > 0 else float("nan"),
        entropy_min=float(h.min()), entropy_max=float(h.max()), auc=figures["auc"],
        feature_share=figures["feature_share"], target_feature_mass=figures["target_feature_mass"],
        reconstruction_mse=figures["reconstruction_mse"], conditional_mse=figures["conditional_mse"],
        conditional_mse_features=figures["conditional_mse_features"],
        raw_variance_features=figures["raw_variance_features"], png=png, checkpoint=ckpt)
