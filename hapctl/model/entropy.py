"""Entropy maps of the decoder's output distribution and the planner's target built from them.

The decoder's output at condition c and latent z is N(mean, sigma^2 I) in D = 57 dimensions, with
entropy (the paper's eq. "simplified", where its log(sigma) means log of the variance)

    H(c, z) = D/2 (1 + log 2 pi) + D/2 log sigma^2(c, z).

`entropy_map` evaluates it on a grid of conditions for several latent vectors in one batched
pass and averages over the latents. The first decoder layer is affine in [z, f(c)], so its
pre-activation is W_c f(c) + W_z z + b: the condition part is computed once per grid, the latent
part once per latent, and the sum is fed on in cache-sized blocks, in inference mode, on a few
single-threaded workers, and only the variance head of the output layer is evaluated.

`target_from_entropy` turns a map into the planner's target: shifted to be non-negative,
normalised to unit mass, and raised by a constant so that at least `floor` of the mass lies on the
low-entropy part of the grid (the paper's exploration floor of 5 %). Before there is a model the
target is uniform (`uniform_target`).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Literal

import numpy as np

from hapctl.errors import ConfigError, DataError
from hapctl.model.data import check_axis, check_latents, check_pairs

if TYPE_CHECKING:
    import torch

    from hapctl.model.cvae import CVAE

CHUNK_ROWS = 4096  # grid cells per block of the batched pass (one latent per block)


def gaussian_entropy(logvar: np.ndarray | float, dim: int) -> np.ndarray:
    """Entropy (nats) of N(mu, sigma^2 I_dim) for log sigma^2 = `logvar`."""
    return 0.5 * dim * (1.0 + math.log(2.0 * math.pi)) + 0.5 * dim * np.asarray(logvar, dtype=np.float64)


def gaussian_logvar(entropy: np.ndarray | float, dim: int) -> np.ndarray:
    """log sigma^2 of N(mu, sigma^2 I_dim) whose entropy is `entropy` (nats): `gaussian_entropy`
    inverted."""
    return 2.0 * np.asarray(entropy, dtype=np.float64) / dim - (1.0 + math.log(2.0 * math.pi))


def _check_dim(dim: int) -> None:
    if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 1:
        raise ConfigError(f"dim must be a positive integer, got {dim!r}")


def grid_conditions(xs_mm: np.ndarray, ys_mm: np.ndarray) -> np.ndarray:
    """(ny * nx, 2) positions of the grid, row-major with rows = y (cell [i, j] = (xs[j], ys[i]))."""
    xx, yy = np.meshgrid(np.asarray(xs_mm, dtype=np.float64), np.asarray(ys_mm, dtype=np.float64))
    return np.stack((xx.ravel(), yy.ravel()), axis=1)


MAP_HEADINGS = 8  # directions a motion-conditioned map is averaged over


def map_conditions(config: object, xs_mm: np.ndarray, ys_mm: np.ndarray) -> tuple[np.ndarray, int]:
    """The conditions a map evaluates and how many per cell: the grid's positions, or, for a
    motion-conditioned model, the grid repeated for `MAP_HEADINGS` directions at the model's
    `motion_scale_mm_s` (block k holds heading k for every cell)."""
    cond = grid_conditions(xs_mm, ys_mm)
    if not getattr(config, "motion_condition", False):
        return cond, 1
    speed = float(config.motion_scale_mm_s)  # type: ignore[attr-defined]
    a = 2.0 * math.pi * np.arange(MAP_HEADINGS) / MAP_HEADINGS
    v = speed * np.column_stack((np.cos(a), np.sin(a)))
    blocks = [np.column_stack((cond, np.repeat(vk[None, :], len(cond), axis=0))) for vk in v]
    return np.concatenate(blocks), MAP_HEADINGS


def cell_centres(lo_mm: float, hi_mm: float, n: int) -> np.ndarray:
    """`n` cell centres spanning [lo_mm, hi_mm]: lo + (j + 0.5) * (hi - lo) / n."""
    if n < 1:
        raise ConfigError(f"grid size must be >= 1, got {n}")
    return lo_mm + (np.arange(n) + 0.5) * (hi_mm - lo_mm) / n


def prior_latents(n: int, latent_dim: int, rng: np.random.Generator) -> np.ndarray:
    """`n` latent vectors drawn from the prior N(0, I)."""
    if n < 1:
        raise ConfigError(f"number of latents must be >= 1, got {n}")
    return rng.standard_normal((n, latent_dim)).astype(np.float32)


def latents_from_data(model: CVAE, x: np.ndarray | None, c: np.ndarray | None, n: int,
                      rng: np.random.Generator, mode: Literal["mean", "sample"] = "mean") -> np.ndarray:
    """`n` latent vectors from the posteriors q(z | x_i, c_i) of `n` samples drawn from the data.

    `mode="mean"` returns the posterior means, `"sample"` one draw from each posterior. With no
    data (`x` None or empty, the first round) they come from the prior N(0, I). The encoder runs
    without dropout; the model's mode is not touched.
    """
    import torch

    from hapctl.model.cvae import as_tensor

    cfg = model.config
    if n < 1:
        raise ConfigError(f"number of latents must be >= 1, got {n}")
    if mode not in ("mean", "sample"):
        raise ConfigError(f"mode must be 'mean' or 'sample', got {mode!r}")
    if x is None or (hasattr(x, "__len__") and len(x) == 0):
        return prior_latents(n, cfg.latent_dim, rng)
    if c is None:
        raise DataError("latents_from_data: positions c are missing for the data x")
    xa, ca = check_pairs(x, c, cfg.data_dim, cond_width=cfg.cond_width)
    idx = rng.choice(xa.shape[0], size=n, replace=xa.shape[0] < n)
    with torch.inference_mode():  # no dropout, whatever the model's mode
        mu, logvar_z = model._encode(as_tensor(xa[idx]), model.encode_condition(as_tensor(ca[idx])), None)
    z = mu.numpy().astype(np.float64)
    if mode == "sample":
        z = z + np.exp(0.5 * logvar_z.numpy()) * rng.standard_normal(z.shape)
    return z.astype(np.float32)


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _one_thread() -> None:
    import torch

    torch.set_num_threads(1)  # per worker thread: the caller's setting is left alone


def _pool(workers: int) -> ThreadPoolExecutor:
    with _POOLS_LOCK:
        if workers not in _POOLS:
            _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="hapctl-entropy",
                                                 initializer=_one_thread)
        return _POOLS[workers]


def _grid_logvar(model: CVAE, fc: torch.Tensor, latents: torch.Tensor, chunk_rows: int,
                 workers: int, tick: Callable[[], None] | None = None) -> torch.Tensor:
    """Mean over the latents of the decoder's log sigma^2 at every encoded condition row of `fc`.

    Blocks of (one latent, `chunk_rows` cells) are independent: with `workers` > 1 they run on
    that many threads with one torch thread each (robust on a loaded machine, where OpenMP
    teams stall at every barrier). Each block writes its own rows, and the mean over latents is
    taken in a fixed order, so the result does not depend on the worker count or scheduling.
    `tick`, if given, is called in the calling thread after every block."""
    import torch
    import torch.nn.functional as F

    from hapctl.model.cvae import soft_bound

    cfg = model.config
    layers: list[torch.nn.Linear] = list(model.decoder)  # type: ignore[arg-type]
    first, rest = layers[0], layers[1:]
    lat = cfg.latent_dim
    w_z = first.weight[:, :lat]
    w_c = first.weight[:, lat:]
    cond_part = torch.addmm(first.bias, fc, w_c.t())  # (G, w) once per grid
    lat_part = latents @ w_z.t()  # (L, w) once per latent
    weights = [(layer.weight.t().contiguous(), layer.bias) for layer in rest]
    w_out = model.dec_logvar.weight.t().contiguous()
    b_out = model.dec_logvar.bias
    slope, lo, hi = cfg.leaky_slope, cfg.logvar_min, cfg.logvar_max
    n_cells, n_lat = fc.shape[0], latents.shape[0]
    out = torch.empty((n_lat, n_cells), dtype=torch.float32)
    rows = max(1, int(chunk_rows))
    blocks = [(k, s) for k in range(n_lat) for s in range(0, n_cells, rows)]

    def run(block: tuple[int, int]) -> None:
        k, s = block
        with torch.inference_mode():
            h = cond_part[s:s + rows] + lat_part[k]
            F.leaky_relu(h, slope, inplace=True)
            for w, b in weights:
                h = torch.addmm(b, h, w)
                F.leaky_relu(h, slope, inplace=True)
            out[k, s:s + rows] = soft_bound(torch.addmm(b_out, h, w_out)[:, 0], lo, hi)

    if workers > 1 and len(blocks) > 1:
        for _ in _pool(workers).map(run, blocks):
            if tick is not None:
                tick()
    else:
        for block in blocks:
            run(block)
            if tick is not None:
                tick()
    return out.mean(dim=0)


def entropy_map(model: CVAE, xs_mm: np.ndarray, ys_mm: np.ndarray, latents: np.ndarray,
                chunk_rows: int = CHUNK_ROWS, workers: int | None = None,
                tick: Callable[[], None] | None = None) -> np.ndarray:
    """H averaged over `latents` (L, latent_dim) on the grid `xs_mm` x `ys_mm`: shape (ny, nx), rows = y
    (for a motion-conditioned model, also over `MAP_HEADINGS` directions: `map_conditions`).

    One batched pass in inference mode, without dropout whatever the model's mode (the mode is
    not touched). `workers` threads share the blocks of the pass (default: torch's thread count
    of the calling thread). While a trainer updates the weights, map a frozen copy
    (`OnlineTrainer.model_copy()`). `tick`, if given, is called in the calling thread after every
    block of (one latent, `chunk_rows` cells): a real-time loop services its devices there."""
    import torch

    from hapctl.model.cvae import as_tensor

    cfg = model.config
    xs = check_axis(xs_mm, "xs_mm")
    ys = check_axis(ys_mm, "ys_mm")
    z = check_latents(latents, cfg.latent_dim)
    n_workers = torch.get_num_threads() if workers is None else int(workers)
    if n_workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    cond, k = map_conditions(cfg, xs, ys)
    with torch.inference_mode():
        fc = model.encode_condition(as_tensor(cond))
        mean_logvar = _grid_logvar(model, fc, as_tensor(z), chunk_rows, n_workers, tick)
    per_cell = mean_logvar.numpy().reshape(k, ys.size * xs.size).mean(axis=0)
    return gaussian_entropy(per_cell, cfg.data_dim).reshape(ys.size, xs.size)


def epistemic_map(model: CVAE, xs_mm: np.ndarray, ys_mm: np.ndarray, passes: int = 16,
                  seed: int = 0, chunk_rows: int = CHUNK_ROWS,
                  tick: Callable[[], None] | None = None) -> np.ndarray:
    """The model's own uncertainty about its prediction at each grid cell: the variance, over
    `passes` dropout masks (MC dropout, the training's rate), of the decoder mean at the prior
    mean latent z = 0 (the conditional prediction the test MSE scores), averaged over the 57
    values. Shape (ny, nx), rows = y, in normalised units squared.

    Unlike the entropy of the decoder's output (aleatoric: high where the signal itself is
    variable, however much data there is), this falls where data has pinned the model down.
    Each pass uses one mask for the whole grid (one sample of the function), drawn from a
    generator seeded with `seed`; the model's mode is not touched. `tick`, if given, is called
    after every block of `chunk_rows` cells."""
    import torch

    from hapctl.model.cvae import as_tensor, dropout_masks

    cfg = model.config
    xs = check_axis(xs_mm, "xs_mm")
    ys = check_axis(ys_mm, "ys_mm")
    if passes < 2:
        raise ConfigError(f"passes must be >= 2 for a spread, got {passes}")
    if cfg.dropout == 0.0:
        raise ConfigError("the epistemic map needs a model trained with dropout (model.dropout > 0)")
    cond_np, k = map_conditions(cfg, xs, ys)
    cond = as_tensor(cond_np)
    gen = torch.Generator().manual_seed(int(seed))
    widths = cfg.widths[::-1]
    n = cond.shape[0]
    mean = torch.zeros((n, cfg.data_dim), dtype=torch.float64)
    sq = torch.zeros((n, cfg.data_dim), dtype=torch.float64)
    with torch.inference_mode():
        fc = model.encode_condition(cond)
        z = torch.zeros((n, cfg.latent_dim), dtype=torch.float32)
        for _ in range(passes):
            masks = dropout_masks([(1, w) for w in widths], cfg.dropout, gen)
            for s in range(0, n, max(1, int(chunk_rows))):
                out = model._decode(z[s:s + chunk_rows], fc[s:s + chunk_rows], masks)[0].double()
                mean[s:s + chunk_rows] += out
                sq[s:s + chunk_rows] += out * out
                if tick is not None:
                    tick()
    mean /= passes
    var = (sq / passes - mean * mean).clamp_(min=0.0) * (passes / (passes - 1))
    return var.mean(dim=1).numpy().reshape(k, ys.size * xs.size).mean(axis=0).reshape(ys.size, xs.size)


def information_map(entropy: np.ndarray, spread: np.ndarray, dim: int) -> np.ndarray:
    """The expected information gain of one reading at each cell, nats per value: 0.5 log(1 +
    s / sigma^2), where s is the epistemic spread (`epistemic_map`: the variance of the
    prediction over dropout masks) and sigma^2 the decoder's predicted noise variance per value,
    from the entropy map (`entropy_map`: H = dim / 2 log(2 pi e sigma^2) for N(mu, sigma^2 I_dim),
    so sigma^2 is the geometric mean of the values' variances). For a Gaussian likelihood this
    is the mutual information between a new reading and the model's mean (BALD, Houlsby et al.
    2011, "Bayesian active learning for classification and preference learning", for a regression
    output): high where the model is unsure of its mean relative to the noise, so it leaves the
    cells where the spread merely follows an irreducible noise. Both maps are averages over the
    57 values (and over latents and headings), so this is the gain of a value of average noise
    and spread, not the sum of the values' gains."""
    h = np.asarray(entropy, dtype=np.float64)
    s = np.asarray(spread, dtype=np.float64)
    if h.ndim != 2 or h.size == 0 or s.shape != h.shape:
        raise DataError(f"entropy and spread maps must be non-empty 2-d arrays of one shape, got "
                        f"{h.shape} and {s.shape}")
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(s))):
        raise DataError("entropy or spread map contains NaN or infinity")
    if np.any(s < 0.0):
        raise DataError(f"the spread map holds variances, so it cannot be negative (least {s.min():.3g})")
    _check_dim(dim)
    return 0.5 * np.log1p(s * np.exp(-gaussian_logvar(h, dim)))


def uniform_target(shape: tuple[int, int]) -> np.ndarray:
    """The first round's target: equal mass on every cell (sums to 1)."""
    ny, nx = shape
    if ny < 1 or nx < 1:
        raise ConfigError(f"grid shape must be positive, got {shape}")
    return np.full((ny, nx), 1.0 / (ny * nx))


def low_entropy_mask(entropy: np.ndarray, low_quantile: float = 0.5) -> np.ndarray:
    """The low-entropy part of the grid: cells at or below the `low_quantile` quantile of H."""
    h = np.asarray(entropy, dtype=np.float64)
    return h <= np.quantile(h, low_quantile)


def target_from_entropy(entropy: np.ndarray, floor: float = 0.05, low_quantile: float = 0.5,
                        power: float = 1.0) -> np.ndarray:
    """The planner's target from an entropy map: probability mass per cell, summing to 1.

    H is shifted so its minimum is 0, raised to `power` (1: the paper's target; above 1 a
    tempered one, whose mass gathers on the highest-entropy cells) and normalised; then a
    constant is added to every cell (the paper's exploration constant), the smallest one that
    puts at least `floor` of the mass on the low-entropy part (`low_entropy_mask`: the cells at
    or below the `low_quantile` quantile of H). A constant map gives the uniform target. Divide
    by the cell area for a density in 1/mm^2.
    """
    h = _checked_map(entropy, floor, low_quantile)
    if not (math.isfinite(power) and 0.0 < power <= 10.0):
        raise ConfigError(f"power must be in (0, 10], got {power}")
    shifted = h - h.min()
    top = shifted.max()
    if power != 1.0 and top > 0:
        shifted = (shifted / top) ** power  # scaled first: the total stays finite
    total = shifted.sum()
    if total <= 0.0:
        return uniform_target(h.shape)  # type: ignore[arg-type]
    return _with_floor(shifted / total, h, floor, low_quantile)


def neyman_target(entropy: np.ndarray, dim: int, floor: float = 0.05,
                  low_quantile: float = 0.5) -> np.ndarray:
    """The planner's target from an entropy map by the Neyman allocation: mass per cell in
    proportion to the predicted noise's standard deviation there, then the exploration floor
    of `target_from_entropy`.

    For N(mu, sigma^2 I_dim), H = dim / 2 log(2 pi e sigma^2), so sigma is exp(H / dim) up to a
    constant: the square root of the entropy power. Neyman's allocation (sample sizes in
    proportion to each stratum's standard deviation) minimises the summed variance of the
    strata's estimated means for a given total; the paper's target gives mass in proportion to
    the log of sigma above its least value instead. A constant map gives the uniform target.
    """
    h = _checked_map(entropy, floor, low_quantile)
    _check_dim(dim)
    sd = np.exp((h - h.max()) / dim)  # sigma over the map's largest sigma: in (0, 1]
    return _with_floor(sd / sd.sum(), h, floor, low_quantile)


def _checked_map(entropy: np.ndarray, floor: float, low_quantile: float) -> np.ndarray:
    """The entropy map as float64, with the target's settings checked."""
    h = np.asarray(entropy, dtype=np.float64)
    if h.ndim != 2 or h.size == 0:
        raise DataError(f"entropy map must be a non-empty 2-d array (rows = y), got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise DataError("entropy map contains NaN or infinity")
    if not (math.isfinite(floor) and 0.0 <= floor < 1.0):
        raise ConfigError(f"floor must be in [0, 1), got {floor}")
    if not (math.isfinite(low_quantile) and 0.0 < low_quantile < 1.0):
        raise ConfigError(f"low_quantile must be in (0, 1), got {low_quantile}")
    return h


def _with_floor(p: np.ndarray, h: np.ndarray, floor: float, low_quantile: float) -> np.ndarray:
    """`p` with the smallest constant added to every cell that puts at least `floor` of the mass
    on the low-entropy part of `h` (`low_entropy_mask`), renormalised."""
    low = low_entropy_mask(h, low_quantile)
    share = low.sum() / h.size
    if floor >= share:
        raise ConfigError(f"floor {floor} cannot be met: the low-entropy part is only {share:.3f} "
                          f"of the grid (low_quantile={low_quantile})")
    mass_low = p[low].sum()
    if mass_low < floor:
        # (mass_low + k * n_low) / (1 + k * n) = floor  =>  k = (floor - mass_low) / (n_low - floor * n)
        k = (floor - mass_low) / (low.sum() - floor * h.size)
        p = (p + k) / (1.0 + k * h.size)
    return p
