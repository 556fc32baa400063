"""The planner's objective in numpy, with its analytic gradient (pure numerics, no casadi).

Everything is in normalised units: the workspace is the unit square (x / W, y / H). The path is
given as M points with fixed time weights w (trapezoid rule). Both measures are separable in x
and y, which turns them into small matrix products (BLAS) instead of M x S kernel sums:

- KL: samples on an n x n grid of cell centres s; ``Gx[i, t] = exp(-(s_i - x_t)^2 / (2 sx^2))``
  (and Gy); the path's kernel density at every sample is ``Q = Gy diag(w) Gx^T``, normalised
  over the grid like the benchmark's ``kl_sigma5``; the measure is ``-sum P log(Qn + eps)``.
- Fourier: ``Cx[k, t] = cos(k pi x_t)``; the coefficients are ``C = Cy diag(w) Cx^T / h_k`` and
  the metric ``sum lam_k (C - phi_k)^2``.

The statistics of the path already run (``Q_hist``, ``C_hist``, weight rho = T_hist /
(T_hist + T)) are mixed in before the measures are taken, so a plan continues the run's coverage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opt.metrics import lam_k


@dataclass
class ObjectiveParams:
    """The parameters a solve sets: the target on the planner's grids and the run's history.

    P: (n, n) target mass on the KL sample grid (rows y), summing to 1.
    phi_k: (K, K) target Fourier coefficients on the unit square.
    Q_hist: (n, n) mean kernel values of the path already run (same grid), or zeros.
    C_hist: (K, K) Fourier coefficients of the path already run, or zeros.
    rho: weight of the history, T_hist / (T_hist + T_plan).
    """

    P: np.ndarray
    phi_k: np.ndarray
    Q_hist: np.ndarray
    C_hist: np.ndarray
    rho: float = 0.0


class Objective:
    """``f = kl_weight * D_KL + fourier_weight * erg`` of M path points, normalised units."""

    def __init__(
        self,
        n_grid: int,
        K: int,
        sigma_x: float,
        sigma_y: float,
        weights: np.ndarray,
        kl_weight: float = 1.0,
        fourier_weight: float = 25.0,
        eps: float = 1e-9,
    ) -> None:
        self.n = n_grid
        self.K = K
        self.s = (np.arange(n_grid) + 0.5) / n_grid
        self.k = np.arange(K, dtype=float)[:, None]
        half = np.where(np.arange(K) == 0, 1.0, 0.5)
        self.hk = np.sqrt(half[:, None] * half[None, :])
        self.lam = lam_k(K)
        self.w = np.asarray(weights, float) / np.sum(weights)
        self.sx2, self.sy2 = sigma_x**2, sigma_y**2
        self.kl_weight = float(kl_weight)
        self.fourier_weight = float(fourier_weight)
        self.eps = eps
        self._params: ObjectiveParams | None = None
        self._key: bytes | None = None
        self._cache: dict[str, object] = {}
        self.n_value = 0
        self.n_grad = 0

    @property
    def params(self) -> ObjectiveParams | None:
        return self._params

    @params.setter
    def params(self, value: ObjectiveParams | None) -> None:
        self._params = value
        self._key = None  # new parameters: the cached evaluation is stale

    # -- statistics of a path (for histories and reports)
    def kernel_stats(self, px: np.ndarray, py: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``Gy diag(w) Gx^T`` for points in normalised units and weights summing to 1."""
        Gx = np.exp(-((self.s[:, None] - px[None, :]) ** 2) / (2 * self.sx2))
        Gy = np.exp(-((self.s[:, None] - py[None, :]) ** 2) / (2 * self.sy2))
        return (Gy * w[None, :]) @ Gx.T

    def fourier_stats(self, px: np.ndarray, py: np.ndarray, w: np.ndarray) -> np.ndarray:
        Cx = np.cos(np.pi * self.k * px[None, :])
        Cy = np.cos(np.pi * self.k * py[None, :])
        return ((Cy * w[None, :]) @ Cx.T) / self.hk

    # -- value and gradient
    def _forward(self, z: np.ndarray) -> dict[str, object]:
        key = z.tobytes()
        if key == self._key:
            return self._cache
        if self.params is None:
            raise RuntimeError("objective parameters are not set")
        prm = self.params
        m = z.size // 2
        px, py = z[:m], z[m:]
        w, rho = self.w, prm.rho
        c: dict[str, object] = {"px": px, "py": py}
        f = 0.0
        if self.kl_weight:
            dX = self.s[:, None] - px[None, :]
            dY = self.s[:, None] - py[None, :]
            Gx = np.exp(-(dX**2) / (2 * self.sx2))
            Gy = np.exp(-(dY**2) / (2 * self.sy2))
            Gyw = Gy * w[None, :]
            Q = (1 - rho) * (Gyw @ Gx.T) + rho * prm.Q_hist
            S = Q.sum()
            Qn = Q / S
            kl = -float(np.sum(prm.P * np.log(Qn + self.eps)))
            f += self.kl_weight * kl
            c.update(dX=dX, dY=dY, Gx=Gx, Gy=Gy, Gyw=Gyw, Qn=Qn, S=S, kl=kl)
        if self.fourier_weight:
            ax = np.pi * self.k * px[None, :]
            ay = np.pi * self.k * py[None, :]
            Cx, Cy = np.cos(ax), np.cos(ay)
            Cyw = Cy * w[None, :]
            C = (1 - rho) * (Cyw @ Cx.T) / self.hk + rho * prm.C_hist
            R = C - prm.phi_k
            erg = float(np.sum(self.lam * R * R))
            f += self.fourier_weight * erg
            c.update(ax=ax, ay=ay, Cx=Cx, Cyw=Cyw, R=R, erg=erg)
        c["f"] = f
        self._key, self._cache = key, c
        self.n_value += 1
        return c

    def value(self, z: np.ndarray) -> float:
        """f at the stacked point coordinates z = [x_1..x_M, y_1..y_M] (normalised)."""
        return float(self._forward(np.asarray(z, float).ravel())["f"])  # type: ignore[arg-type]

    def terms(self, z: np.ndarray) -> tuple[float, float]:
        """(D_KL, erg) at z (each NaN when its weight is zero)."""
        c = self._forward(np.asarray(z, float).ravel())
        return float(c.get("kl", np.nan)), float(c.get("erg", np.nan))  # type: ignore[arg-type]

    def gradient(self, z: np.ndarray) -> np.ndarray:
        """df/dz, same layout as z."""
        c = self._forward(np.asarray(z, float).ravel())
        cached = c.get("grad")
        if cached is not None:
            return cached  # type: ignore[return-value]
        assert self.params is not None
        prm = self.params
        px: np.ndarray = c["px"]  # type: ignore[assignment]
        w, rho = self.w, prm.rho
        gx = np.zeros(px.size)
        gy = np.zeros(px.size)
        if self.kl_weight:
            Qn: np.ndarray = c["Qn"]  # type: ignore[assignment]
            S: float = c["S"]  # type: ignore[assignment]
            Gx: np.ndarray = c["Gx"]  # type: ignore[assignment]
            Gy: np.ndarray = c["Gy"]  # type: ignore[assignment]
            Gyw: np.ndarray = c["Gyw"]  # type: ignore[assignment]
            dQn = -self.kl_weight * prm.P / (Qn + self.eps)
            dQ = (dQn - np.sum(dQn * Qn)) / S * (1 - rho)
            dGx = dQ.T @ Gyw  # (n_x, M)
            dGy = (dQ @ Gx) * w[None, :]
            gx += np.sum(dGx * Gx * c["dX"], axis=0) / self.sx2  # type: ignore[operator]
            gy += np.sum(dGy * Gy * c["dY"], axis=0) / self.sy2  # type: ignore[operator]
        if self.fourier_weight:
            R: np.ndarray = c["R"]  # type: ignore[assignment]
            dC = 2.0 * self.fourier_weight * (1 - rho) * self.lam * R / self.hk
            Cx: np.ndarray = c["Cx"]  # type: ignore[assignment]
            Cyw: np.ndarray = c["Cyw"]  # type: ignore[assignment]
            kpi = np.pi * self.k
            gx += np.sum((dC.T @ Cyw) * (-np.sin(c["ax"])) * kpi, axis=0)  # type: ignore[call-overload]
            gy += np.sum(((dC @ Cx) * w[None, :]) * (-np.sin(c["ay"])) * kpi, axis=0)  # type: ignore[call-overload]
        self.n_grad += 1
        g = np.concatenate([gx, gy])
        c["grad"] = g
        return g
