"""Reference levels of a scene's test set: what a learning curve is read against.

- `test_var`: the variance of the normalised test data, averaged over the 57 values: the MSE of
  predicting every sample by the test set's mean;
- `noise_floor`: the irreducible part: the same raster run again by the same BioTac unit with
  independent noise (`sim.world.World(noise_seed=...)`), half the mean squared difference of the
  two passes, window by window (the physics is deterministic, so the windows pair up by index);
- `ceiling_mse`: the CVAE of the run's `[model]` trained offline to convergence on an
  independent dense raster of the scene (lanes `ceiling_lane_mm` apart, midway between the test
  lanes, in the test set's directions, independent noise), evaluated on the test set like the
  run's model: what this model family does with ample data.

Each comes overall and on the feature cells (`*_features`). `explained(mse, ...)` is the share of
the explainable variance a model explains: (test_var - mse) / (test_var - noise_floor).

Levels depend on the run's tare (the normalisation); they are cached with the test set, keyed by
everything that shapes them.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import DataError
from hapctl.loop.testset import TestSet, cache_dir, cache_key, scene_digest, sim_testset

NOISE_SEED = 1  # the second pass's noise stream (neither the run's nor the test's, TEST_NOISE_SEED)
CEILING_NOISE_SEED = 2


@dataclass(frozen=True)
class ReferenceLevels:
    test_var: float
    noise_floor: float
    ceiling_mse: float
    test_var_features: float
    noise_floor_features: float
    ceiling_mse_features: float
    ceiling_steps: int = 0
    ceiling_samples: int = 0

    def to_dict(self) -> dict[str, float]:
        return {k: (float(v) if isinstance(v, float) else v) for k, v in asdict(self).items()}

    def explained(self, mse: float, features: bool = False) -> float:
        """(test_var - mse) / (test_var - noise_floor), overall or on the feature cells."""
        return explained(mse, *(self.test_var_features, self.noise_floor_features) if features
                         else (self.test_var, self.noise_floor))


def explained(mse: float, test_var: float, noise_floor: float) -> float:
    """Share of the explainable variance explained: 0 = the mean's MSE, 1 = the noise floor."""
    span = test_var - noise_floor
    if not (math.isfinite(mse) and math.isfinite(span)) or span <= 0:
        return math.nan
    return float((test_var - mse) / span)


def data_variance(x: np.ndarray) -> float:
    """Mean over the values of each value's variance: the MSE of predicting the mean."""
    if len(x) < 2:
        return math.nan
    return float(np.mean(np.var(np.asarray(x, dtype=np.float64), axis=0)))


def noise_floor(x_a: np.ndarray, x_b: np.ndarray) -> float:
    """Half the mean squared difference of two passes with independent noise: for
    x = f + e with e independent in the two passes, E (x_a - x_b)^2 / 2 = var(e)."""
    if x_a.shape != x_b.shape:
        raise DataError(f"the two passes differ in shape: {x_a.shape} and {x_b.shape}")
    if len(x_a) == 0:
        return math.nan
    d = np.asarray(x_a, dtype=np.float64) - np.asarray(x_b, dtype=np.float64)
    return float(0.5 * np.mean(d * d))


def paired(a: TestSet, b: TestSet) -> tuple[np.ndarray, np.ndarray]:
    """Indices pairing the windows of two passes of one raster (same positions to 0.01 mm);
    joined sets (lanes along x, then along y) pair pass by pass."""
    pa, pb = a.passes(), b.passes()
    if len(pa) != len(pb):
        raise DataError(f"the test set has {len(pa)} passes, its repeat {len(pb)}")
    ia, ib = [], []
    for wa, wb in zip(pa, pb, strict=True):
        n = min(len(wa), len(wb))
        if n == 0:
            raise DataError("a pass of the test raster has no windows")
        same = np.all(np.abs(a.c[wa[:n]] - b.c[wb[:n]]) < 1e-2, axis=1)
        if same.mean() < 0.99:
            raise DataError("the two passes of the test raster did not follow the same path "
                            f"({100 * (1 - same.mean()):.1f} % of the windows differ)")
        ia.append(wa[:n][same])
        ib.append(wb[:n][same])
    return np.concatenate(ia), np.concatenate(ib)


def block_split(n: int, block: int = 200, every: int = 10, guard: int = 2
                ) -> tuple[np.ndarray, np.ndarray]:
    """(fit, val) indices of `n` windows in time order: every `every`-th block of `block`
    consecutive windows is held out, and the `guard` windows on each side of a held-out block
    are dropped, because consecutive windows share readings (a random split would validate on
    readings the model was fitted to, and never see it overfit)."""
    k = np.arange(n) // block
    val = k % every == every - 1
    near = np.zeros(n, dtype=bool)
    edges = np.flatnonzero(np.diff(val.astype(np.int8)) != 0)
    for e in edges:
        near[max(e - guard + 1, 0): e + guard + 1] = True
    return np.flatnonzero(~val & ~near), np.flatnonzero(val & ~near)


def train_to_convergence(model_config: Any, x: np.ndarray, c: np.ndarray, seed: int,
                         max_steps: int, check_every: int = 500, patience: int = 4,
                         block: int = 200, weights: np.ndarray | None = None,
                         start: Any | None = None) -> tuple[Any, int]:
    """Train a fresh CVAE offline on (x, c), windows in time order, until the conditional MSE
    on held-out stretches of the path (`block_split` with blocks of `block` windows) stops
    improving (`patience` checks without a new best); returns the best model and its steps.
    With `weights` (one per window), batches are drawn with those probabilities and the
    held-out MSE is their weighted mean: the objective weighs the windows so. With `start` (a
    CVAE of `model_config`'s architecture) the model starts from its weights instead, with a
    fresh optimiser, and is scored before the first step too: `start` itself is returned (0
    steps) when no step improves on it."""
    from hapctl.model import conditional_mse
    from hapctl.model.train import OnlineTrainer

    if weights is not None and np.shape(weights) != (len(x),):
        raise DataError(f"weights of shape {np.shape(weights)} for {len(x)} windows (one per window)")
    fit, val = block_split(len(x), block)
    if len(val) == 0:
        raise DataError(f"too few windows ({len(x)}) to hold any out for the ceiling")
    trainer = OnlineTrainer(model_config, seed=seed)
    if start is not None:
        trainer.start_from(start)
    trainer.add(x[fit], c[fit])
    if weights is not None:
        trainer.set_draw_weights(weights[fit])
    w_val = None if weights is None else weights[val] / weights[val].sum()

    def held_out(m: Any) -> float:
        if w_val is None:
            return float(conditional_mse(m, x[val], c[val]))
        per = np.asarray(conditional_mse(m, x[val], c[val], reduction="none"), dtype=np.float64)
        return float(per @ w_val)

    best, best_state, best_steps, since = math.inf, None, 0, 0
    if start is not None:
        best_state = trainer.model_copy()
        best = held_out(best_state)
    while trainer.steps < max_steps and since < patience:
        trainer.train_steps(min(check_every, max_steps - trainer.steps))  # never past max_steps
        m = trainer.model_copy()
        score = held_out(m)
        if score < best * (1 - 1e-3):
            best, best_state, best_steps, since = score, m, trainer.steps, 0
        else:
            since += 1
    return (best_state if best_state is not None else trainer.model_copy()), best_steps


def consolidation_block(n: int) -> int:
    """The held-out blocks' length for `n` windows of a run: the ceiling's 200, smaller for a
    short run so that some are held out."""
    return int(min(200, max(10, n // 20)))


def consolidation_config(model_config: Any, learning_rate: float) -> Any:
    """`model_config` at the consolidation's `learning_rate` (its floor no higher)."""
    from dataclasses import replace

    return replace(model_config, learning_rate=learning_rate,
                   learning_rate_min=min(model_config.learning_rate_min, learning_rate))


def consolidate(model_config: Any, x: np.ndarray, c: np.ndarray, seed: int, max_steps: int,
                weighting: str = "uniform", start: Any | None = None) -> tuple[Any, int]:
    """A run's own samples (x, c, windows in time order) trained into a fresh model until it
    converges: `train_to_convergence` with held-out blocks of `consolidation_block` windows.
    The loop's consolidation after its last episode (`[loop] consolidate_max_steps`) and
    `hapctl diagnose --converged` train by this one rule. `weighting` "uniform" weighs every
    window alike; "online" as the online trainer's draws weighed them
    (`hapctl.model.train.online_draw_weights`: the early windows far more than the late).
    `start`: a model to fine-tune instead of a fresh one (`[loop] consolidate_start = "online"`,
    the online model)."""
    from hapctl.loop.config import CONSOLIDATION_WEIGHTINGS, TRAIN_FROM_SAMPLES
    from hapctl.model.train import online_draw_weights

    if weighting not in CONSOLIDATION_WEIGHTINGS:
        raise DataError(f"unknown consolidation weighting {weighting!r} "
                        f"(one of {', '.join(CONSOLIDATION_WEIGHTINGS)})")
    weights = online_draw_weights(len(x), TRAIN_FROM_SAMPLES) if weighting == "online" else None
    return train_to_convergence(model_config, x, c, seed, max_steps, block=consolidation_block(len(x)),
                                weights=weights, start=start)


def compute_levels(test: TestSet, repeat: TestSet, dense: TestSet | None, normalise: Any,
                   model_config: Any, seed: int, max_steps: int) -> ReferenceLevels:
    """The levels from the test set, its repeat and the dense training raster (raw counts);
    without the raster (`dense=None`) the ceiling is NaN."""
    from hapctl.model import conditional_mse

    motion = bool(getattr(model_config, "motion_condition", False))
    x = test.x(normalise)
    ia, ib = paired(test, repeat)
    xr = repeat.x(normalise)
    f = test.feature
    fa = f[ia]
    per, steps = np.full(len(x), math.nan), 0
    if dense is not None:
        model, steps = train_to_convergence(model_config, dense.x(normalise),
                                            dense.conditions(motion), seed, max_steps)
        per = np.asarray(conditional_mse(model, x, test.conditions(motion), reduction="none"))
    return ReferenceLevels(
        test_var=data_variance(x), noise_floor=noise_floor(x[ia], xr[ib]),
        ceiling_mse=float(per.mean()),
        test_var_features=data_variance(x[f]) if f.any() else math.nan,
        noise_floor_features=noise_floor(x[ia][fa], xr[ib][fa]) if fa.any() else math.nan,
        ceiling_mse_features=float(per[f].mean()) if f.any() else math.nan,
        ceiling_steps=int(steps), ceiling_samples=len(dense) if dense is not None else 0)


def reference_passes(scene: Any, world_config: Any, seed: int, loop: Any,
                     directory: Path | None = None) -> tuple[TestSet, TestSet | None]:
    """The passes the levels are computed from besides the test set itself (each cached): the
    test raster again with independent noise, and the dense raster the ceiling trains on (lanes
    `ceiling_lane_mm` apart, midway between the test lanes, in the test's directions; None
    without a ceiling, `ceiling_max_steps = 0`)."""
    axes = loop.test_axes
    repeat = sim_testset(scene, world_config, seed, loop.test_lane_mm, loop.test_speed_mm_s,
                         loop.feature_radius_mm, axes, directory, noise_seed=NOISE_SEED)
    lane = loop.ceiling_lane_mm
    dense = None
    if loop.ceiling_max_steps > 0:
        dense = sim_testset(scene, world_config, seed, lane, loop.test_speed_mm_s,
                            loop.feature_radius_mm, axes, directory,
                            noise_seed=CEILING_NOISE_SEED, offset_mm=lane / 2)
    return repeat, dense


def cached_reference_levels(scene: Any, world_config: Any, seed: int, loop: Any, model_config: Any,
                            tare: Any, test: TestSet, directory: Path | None = None,
                            ) -> ReferenceLevels:
    """`compute_levels` for a simulated run, its passes and the result cached (the passes as
    test sets, the levels as JSON keyed by the tare and the model too)."""
    import json

    from hapctl.config import to_mapping

    axes = loop.test_axes
    lane = loop.ceiling_lane_mm
    extra = {} if axes == "x" else {"axes": axes}  # the along-x levels keep their keys
    digest = cache_key(
        scene=scene_digest(scene), world=to_mapping(world_config) if world_config else None,
        seed=seed, lane=loop.test_lane_mm, speed=loop.test_speed_mm_s,
        radius=loop.feature_radius_mm, ceiling_lane=lane, steps=loop.ceiling_max_steps,
        model=to_mapping(model_config), tare=tare.to_mapping(), test_noise=loop.test_noise,
        format=3, **extra)
    folder = (directory or cache_dir()) / "levels"
    path = folder / f"{scene.name}-{seed}-{digest}.json"
    if path.exists():
        return ReferenceLevels(**json.loads(path.read_text()))
    repeat, dense = reference_passes(scene, world_config, seed, loop, directory)
    levels = compute_levels(test, repeat, dense, tare.normalise, model_config, seed,
                            loop.ceiling_max_steps)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(levels.to_dict(), indent=1))
    os.replace(tmp, path)
    return levels
