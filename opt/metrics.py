"""Ergodic measures of a path against a target: the Fourier metric and the sample-based KL measure.

Fourier ergodic metric (Mathew and Mezic 2011) on the rectangle ``[x0, x1] x [y0, y1]``
(side lengths Lx, Ly), with K basis terms per axis, k = (kx, ky) in {0..K-1}^2::

    F_k(x, y) = cos(kx pi (x - x0) / Lx) cos(ky pi (y - y0) / Ly) / h_k
    h_k^2     = Lx Ly * (1/2 if kx != 0) * (1/2 if ky != 0)
    lam_k     = (1 + kx^2 + ky^2) ^ (-(n + 1) / 2),  n = 2
    phi_k     = integral of phi F_k,   c_k = time average of F_k(x(t), y(t))
    erg       = sum_k lam_k (c_k - phi_k)^2

Arrays of coefficients are indexed ``[ky, kx]``, like grids (``[row = y, col = x]``). The metric
carries the unit 1 / area: a path in mm scores ``1 / (Lx Ly)`` times its score in units where the
rectangle is the unit square (tested).

Sample-based KL measure (Abraham, Prabhakar, Murphey 2021): with samples s_i weighted by the
target, p_i, and the path's kernel density ``q(s) = mean_t N(s; x(t), Sigma I)``::

    D(p || q) ~ -sum_i p_i log q(s_i)

computed with log-sum-exp; ``variance`` is Sigma (mm^2), not a standard deviation. It is
dimensionless up to the constant ``log`` of the length unit (shifting by ``log(L^2)`` between mm and
normalised units); :func:`kl_grid`, the benchmark's ``kl_sigma5`` figure, normalises q over the grid
and is exactly unit-free.

Everything here is plain numpy; the planner builds the same quantities in CasADi.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from opt.errors import TargetError
from opt.grid import Rect, TargetGrid, check_rect

# --------------------------------------------------------------------------- Fourier


def lam_k(K: int, n_dims: int = 2) -> np.ndarray:
    """Sobolev weights ``(1 + |k|^2)^(-(n+1)/2)`` as a (K, K) array ``[ky, kx]``."""
    k = np.arange(K)
    return (1.0 + k[:, None] ** 2 + k[None, :] ** 2) ** (-(n_dims + 1) / 2.0)


def h_k(K: int, extent: Rect) -> np.ndarray:
    """Basis normalisers h_k as a (K, K) array ``[ky, kx]`` (mm for a rectangle in mm)."""
    x0, y0, x1, y1 = check_rect(extent, "extent")
    half = np.where(np.arange(K) == 0, 1.0, 0.5)
    return np.sqrt((x1 - x0) * (y1 - y0) * half[:, None] * half[None, :])


def _cos_table(v: np.ndarray, K: int, lo: float, length: float) -> np.ndarray:
    """cos(k pi (v - lo) / length) for k = 0..K-1: array (K, len(v))."""
    return np.cos(np.pi * np.arange(K)[:, None] * ((np.asarray(v, float) - lo) / length)[None, :])


def _sin_table(v: np.ndarray, K: int, lo: float, length: float) -> np.ndarray:
    """d/dv cos(k pi (v - lo) / length) for k = 0..K-1: array (K, len(v))."""
    k = np.arange(K)[:, None]
    return -(np.pi * k / length) * np.sin(np.pi * k * ((np.asarray(v, float) - lo) / length)[None, :])


def fourier_basis(x: np.ndarray, y: np.ndarray, K: int, extent: Rect) -> np.ndarray:
    """F_k at the points (x, y): array (len(x), K, K) indexed ``[point, ky, kx]``."""
    x0, y0, x1, y1 = check_rect(extent, "extent")
    cx = _cos_table(np.ravel(x), K, x0, x1 - x0)
    cy = _cos_table(np.ravel(y), K, y0, y1 - y0)
    return np.einsum("ap,bp->pab", cy, cx) / h_k(K, extent)[None]


def target_coefficients(target: TargetGrid, K: int) -> np.ndarray:
    """phi_k of a target grid (its density integrated against F_k at the cell centres), (K, K)."""
    x0, y0, x1, y1 = target.extent
    xc, yc = target.centres()
    cx = _cos_table(xc, K, x0, x1 - x0)
    cy = _cos_table(yc, K, y0, y1 - y0)
    return (cy @ target.mass() @ cx.T) / h_k(K, target.extent)


def path_coefficients(
    x: np.ndarray, y: np.ndarray, K: int, extent: Rect, weights: np.ndarray | None = None
) -> np.ndarray:
    """c_k of a path: the (weighted) average of F_k over its points, (K, K).

    weights: time weights of the points (normalised here); uniform when None. Use
    :func:`time_weights` for a path sampled at uneven times."""
    x0, y0, x1, y1 = check_rect(extent, "extent")
    x = np.ravel(np.asarray(x, float))
    y = np.ravel(np.asarray(y, float))
    w = _weights(weights, x.size)
    cx = _cos_table(x, K, x0, x1 - x0)
    cy = _cos_table(y, K, y0, y1 - y0)
    return ((cy * w[None, :]) @ cx.T) / h_k(K, extent)


def fourier_metric(phi_k: np.ndarray, c_k: np.ndarray) -> float:
    """``sum_k lam_k (c_k - phi_k)^2`` for coefficient arrays of the same (K, K) shape."""
    phi_k = np.asarray(phi_k, float)
    c_k = np.asarray(c_k, float)
    if phi_k.shape != c_k.shape or phi_k.ndim != 2 or phi_k.shape[0] != phi_k.shape[1]:
        raise ValueError(f"coefficient arrays must both be (K, K), got {phi_k.shape} and {c_k.shape}")
    return float(np.sum(lam_k(phi_k.shape[0]) * (c_k - phi_k) ** 2))


def ergodic_metric(
    target: TargetGrid,
    x: np.ndarray,
    y: np.ndarray,
    K: int = 10,
    weights: np.ndarray | None = None,
) -> float:
    """The Fourier ergodic metric of the path (x, y) against `target` on the target's extent."""
    return fourier_metric(target_coefficients(target, K), path_coefficients(x, y, K, target.extent, weights))


def ergodic_metric_grad(
    target: TargetGrid,
    x: np.ndarray,
    y: np.ndarray,
    K: int = 10,
    weights: np.ndarray | None = None,
) -> tuple[float, np.ndarray, np.ndarray]:
    """The Fourier metric and its gradient with respect to every path point: (erg, d/dx, d/dy)."""
    x0, y0, x1, y1 = target.extent
    x = np.ravel(np.asarray(x, float))
    y = np.ravel(np.asarray(y, float))
    w = _weights(weights, x.size)
    hk = h_k(K, target.extent)
    cx, cy = _cos_table(x, K, x0, x1 - x0), _cos_table(y, K, y0, y1 - y0)
    dcx, dcy = _sin_table(x, K, x0, x1 - x0), _sin_table(y, K, y0, y1 - y0)
    c = ((cy * w[None, :]) @ cx.T) / hk
    phi = target_coefficients(target, K)
    G = 2.0 * lam_k(K) * (c - phi) / hk  # d erg / d (unnormalised c), [ky, kx]
    gx = w * np.einsum("ap,ab,bp->p", cy, G, dcx)
    gy = w * np.einsum("ap,ab,bp->p", dcy, G, cx)
    return float(np.sum(lam_k(K) * (c - phi) ** 2)), gx, gy


# --------------------------------------------------------------------------- KL


def _logsumexp_rows(a: np.ndarray, log_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log sum_t exp(a[i, t] + log_w[t]) per row, and the row-wise softmax weights."""
    b = a + log_w[None, :]
    m = b.max(axis=1, keepdims=True)
    e = np.exp(b - m)
    s = e.sum(axis=1, keepdims=True)
    return (m + np.log(s))[:, 0], e / s


def log_kernel_density(
    sx: np.ndarray, sy: np.ndarray, x: np.ndarray, y: np.ndarray, variance: float,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """log q(s_i) for samples (sx, sy): the path's Gaussian kernel density (variance Sigma,
    normalised in the plane) at each sample, by log-sum-exp."""
    sx = np.ravel(np.asarray(sx, float))
    sy = np.ravel(np.asarray(sy, float))
    x = np.ravel(np.asarray(x, float))
    y = np.ravel(np.asarray(y, float))
    _check_variance(variance)
    w = _weights(weights, x.size)
    with np.errstate(divide="ignore"):
        log_w = np.log(w)
    d2 = (sx[:, None] - x[None, :]) ** 2 + (sy[:, None] - y[None, :]) ** 2
    lse, _ = _logsumexp_rows(-d2 / (2.0 * variance), log_w)
    return lse - np.log(2.0 * np.pi * variance)


def kl_measure(
    samples: np.ndarray,
    p: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    variance: float,
    weights: np.ndarray | None = None,
) -> float:
    """The sample-based KL measure ``-sum_i p_i log q(s_i)`` (p normalised here).

    samples: (S, 2) points; p: (S,) non-negative target weights of the samples;
    variance: the kernel's variance Sigma (mm^2 for a path in mm); weights: time weights."""
    return kl_measure_grad(samples, p, x, y, variance, weights)[0]


def kl_measure_grad(
    samples: np.ndarray,
    p: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    variance: float,
    weights: np.ndarray | None = None,
) -> tuple[float, np.ndarray, np.ndarray]:
    """The KL measure and its gradient with respect to every path point: (D, d/dx, d/dy)."""
    s = np.asarray(samples, float)
    if s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"samples must be an (S, 2) array, got shape {s.shape}")
    p = np.ravel(np.asarray(p, float))
    if p.size != s.shape[0] or not np.all(np.isfinite(p)) or np.any(p < 0) or not p.sum() > 0:
        raise TargetError("KL samples: weights must be finite, non-negative, not all zero, one per sample")
    p = p / p.sum()
    _check_variance(variance)
    x = np.ravel(np.asarray(x, float))
    y = np.ravel(np.asarray(y, float))
    w = _weights(weights, x.size)
    with np.errstate(divide="ignore"):
        log_w = np.log(w)
    dx = s[:, 0:1] - x[None, :]
    dy = s[:, 1:2] - y[None, :]
    lse, r = _logsumexp_rows(-(dx**2 + dy**2) / (2.0 * variance), log_w)
    logq = lse - np.log(2.0 * np.pi * variance)
    value = float(-np.sum(p * logq))
    # d logq_i / d x_t = r_it (s_i - x_t) / Sigma
    gx = -np.sum(p[:, None] * r * dx, axis=0) / variance
    gy = -np.sum(p[:, None] * r * dy, axis=0) / variance
    return value, gx, gy


def kl_grid(
    target: TargetGrid,
    x: np.ndarray,
    y: np.ndarray,
    variance: float = 25.0,
    weights: np.ndarray | None = None,
    floor: float = 1e-12,
) -> float:
    """KL(p || q) over the grid cells: p the target's cell masses, q the path's kernel density at
    the cell centres normalised over the cells (the benchmark's ``kl_sigma5`` with variance 25).

    floor: added to p and q after normalising, as the benchmark yardstick does (it caps the cost
    of a cell the path never comes near); 0 gives the exact log-sum-exp value."""
    xc, yc = target.centres()
    gx, gy = np.meshgrid(xc, yc, indexing="xy")
    logq = log_kernel_density(gx.ravel(), gy.ravel(), x, y, variance, weights)
    logq = logq - _logsumexp_rows(logq[None, :], np.zeros(logq.size))[0][0]
    p = target.mass().ravel()
    if floor > 0:
        q = np.exp(logq)
        return float(np.sum(p * (np.log(p + floor) - np.log(q + floor))))
    pos = p > 0
    return float(np.sum(p[pos] * (np.log(p[pos]) - logq[pos])))


def target_samples(target: TargetGrid, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n quasi-random (scrambled Halton) samples over the target's extent and their target
    weights p_i (the density of the cell each falls in, normalised): the KL measure's samples."""
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    u = halton(n, 2, seed)
    x0, y0, x1, y1 = target.extent
    s = np.column_stack([x0 + u[:, 0] * (x1 - x0), y0 + u[:, 1] * (y1 - y0)])
    ny, nx = target.shape
    j = np.minimum((u[:, 0] * nx).astype(int), nx - 1)
    i = np.minimum((u[:, 1] * ny).astype(int), ny - 1)
    p = target.values[i, j]
    if not p.sum() > 0:
        raise TargetError("target: no sample fell on the target's mass; use more samples")
    return s, p / p.sum()


def halton(n: int, dims: int, seed: int = 0) -> np.ndarray:
    """n points of the Halton sequence in [0, 1)^dims from index 1 (scipy's `qmc.Halton`,
    unscrambled, past its leading zero), randomly shifted (Cranley-Patterson) by `seed` (seed 0:
    no shift)."""
    from scipy.stats import qmc

    gen = qmc.Halton(d=dims, scramble=False)
    gen.fast_forward(1)
    out = gen.random(n)
    if seed:
        out = (out + np.random.default_rng(seed).random(dims)[None, :]) % 1.0
    return out


# --------------------------------------------------------------------------- paths


def time_weights(t: np.ndarray) -> np.ndarray:
    """Trapezoid weights of samples at times t (summing to 1): the time average of a
    piecewise-linear path."""
    t = np.ravel(np.asarray(t, float))
    if t.size < 2:
        return np.ones(t.size)
    dt = np.diff(t)
    if np.any(dt < 0):
        raise ValueError("times must be non-decreasing")
    w = np.zeros(t.size)
    w[:-1] += dt / 2
    w[1:] += dt / 2
    if not w.sum() > 0:
        return np.full(t.size, 1.0 / t.size)
    return w / w.sum()


def path_length(x: np.ndarray, y: np.ndarray) -> float:
    """Length of the polyline through the points (mm)."""
    return float(np.sum(np.hypot(np.diff(np.ravel(x)), np.diff(np.ravel(y)))))


def evaluate(
    target: TargetGrid,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    workspace: Rect | None = None,
) -> dict[str, Any]:
    """The benchmark's figures for a path sampled at times t, computed the way the planning
    yardstick does: the path is resampled uniformly in time (linear interpolation, at least 2000
    points); ``erg_K10``/``erg_K20`` (Fourier, mm units), ``kl_sigma5`` (kl_grid on every 4th
    resampled point, variance 25 mm^2), path length, largest speed and acceleration (finite
    differences of the samples) and the number of samples outside `workspace` (default: the
    target's extent)."""
    t = np.ravel(np.asarray(t, float))
    x = np.ravel(np.asarray(x, float))
    y = np.ravel(np.asarray(y, float))
    if not (t.size == x.size == y.size) or t.size < 3:
        raise ValueError("t, x, y must have the same length, at least 3")
    tu = np.linspace(t[0], t[-1], max(t.size, 2000))
    xu, yu = np.interp(tu, t, x), np.interp(tu, t, y)
    dt = np.diff(t)
    vx, vy = np.diff(x) / dt, np.diff(y) / dt
    ax, ay = np.diff(vx) / dt[1:], np.diff(vy) / dt[1:]
    wx0, wy0, wx1, wy1 = check_rect(workspace or target.extent)
    tol = 1e-6
    out = dict(
        erg_K10=ergodic_metric(target, xu, yu, 10),
        erg_K20=ergodic_metric(target, xu, yu, 20),
        kl_sigma5=kl_grid(target, xu[::4], yu[::4], 25.0),
        duration_s=float(t[-1] - t[0]),
        path_mm=path_length(x, y),
        max_speed=float(np.hypot(vx, vy).max()),
        max_axis_speed=float(max(np.abs(vx).max(), np.abs(vy).max())),
        max_acc=float(np.hypot(ax, ay).max()),
        max_axis_acc=float(max(np.abs(ax).max(), np.abs(ay).max())),
        out_of_bounds=int(np.sum((x < wx0 - tol) | (x > wx1 + tol) | (y < wy0 - tol) | (y > wy1 + tol))),
    )
    return out


def _weights(weights: np.ndarray | None, n: int) -> np.ndarray:
    if n == 0:
        raise ValueError("the path has no points")
    if weights is None:
        return np.full(n, 1.0 / n)
    w = np.ravel(np.asarray(weights, float))
    if w.size != n or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError("weights must be finite, non-negative, not all zero, one per point")
    return w / w.sum()


def _check_variance(variance: float) -> None:
    if not (np.isfinite(variance) and variance > 0):
        raise ValueError(f"kernel variance must be positive (mm^2), got {variance!r}")
