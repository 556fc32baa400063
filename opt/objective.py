"""The planner's objective in numpy, with its analytic gradient (pure numerics, no casadi).

Everything is in normalised units: the workspace is the unit square (x / W, y / H). The path is
given as M points with fixed time weights w (trapezoid rule). Both measures are separable in x
and y, which turns them into small matrix products (BLAS) instead of M x S kernel sums:

- KL: samples on an n x n grid of cell centres s; ``Gx[i, t] = exp(-(s_i - x_t)^2 / (2 sx^2))``
  (and Gy); the path's kernel density at every sample is ``Q = Gy diag(w) Gx^T``, normalised
  over the grid like the benchmark's ``kl_sigma5``; the measure is ``-sum P log(Qn + eps)``.
- Fourier: ``Cx[k, t] = cos(k pi x_t)``; the coefficients are ``C = Cy diag(w) Cx^T / h_k`` and
  the metric ``sum lam_k (C - phi_k)^2``.

- Heading balance (``heading_weight`` > 0, docs/science.md §26): a BioTac reads what it slides
  across, and an ergodic path on a band-shaped target runs along the band; this term asks for
  every direction of travel at every place the target weights. With the path's velocities
  (normalised by vmax) the kernel-weighted second moments of the velocity are
  ``M_k = Gy diag(w f_k) Gx^T`` for ``f = (vx^2 + vy^2, vx^2 - vy^2, 2 vx vy)``; their ratios
  ``r1 = M_1 / (M_0 + delta)``, ``r2 = M_2 / (M_0 + delta)`` are the local anisotropy of the
  headings (``r1^2 + r2^2`` is 0 for every heading equally often, 1 for one axis of travel
  only, whichever its sign), and the term is ``sum P (r1^2 + r2^2)``. The input is then
  ``[x, y, vx, vy]`` of the M points.

The statistics of the path already run (``Q_hist``, ``C_hist``, ``H_hist``, weight rho = T_hist /
(T_hist + T)) are mixed in before the measures are taken, so a plan continues the run's coverage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opt.metrics import lam_k

# delta of the heading term, as a fraction of the second moment a uniform coverage of the unit
# square at a third of vmax gives a cell: cells the path hardly reaches do not count as balanced
# or unbalanced on the strength of a kernel's tail
HEADING_DELTA = 0.01


@dataclass
class ObjectiveParams:
    """The parameters a solve sets: the target on the planner's grids and the run's history.

    P: (n, n) target mass on the KL sample grid (rows y), summing to 1.
    phi_k: (K, K) target Fourier coefficients on the unit square.
    Q_hist: (n, n) mean kernel values of the path already run (same grid), or zeros.
    C_hist: (K, K) Fourier coefficients of the path already run, or zeros.
    rho: weight of the history, T_hist / (T_hist + T_plan).
    H_hist: (3, n, n) velocity second moments of the path already run (`Objective.heading_stats`),
        or None (zeros); used by the heading term only.
    """

    P: np.ndarray
    phi_k: np.ndarray
    Q_hist: np.ndarray
    C_hist: np.ndarray
    rho: float = 0.0
    H_hist: np.ndarray | None = None


class Objective:
    """``f = kl_weight * D_KL + fourier_weight * erg (+ heading_weight * heading)`` of M path
    points, normalised units."""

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
        heading_weight: float = 0.0,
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
        self.heading_weight = float(heading_weight)
        self.heading_delta = HEADING_DELTA * 2 * np.pi * sigma_x * sigma_y * (1 / 3) ** 2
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
    def _kernels(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, ...]:
        """(dX, dY, Gx, Gy): the grid's offsets from the points and the Gaussian kernels."""
        dX = self.s[:, None] - px[None, :]
        dY = self.s[:, None] - py[None, :]
        return dX, dY, np.exp(-(dX**2) / (2 * self.sx2)), np.exp(-(dY**2) / (2 * self.sy2))

    def kernel_stats(self, px: np.ndarray, py: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``Gy diag(w) Gx^T`` for points in normalised units and weights summing to 1."""
        _, _, Gx, Gy = self._kernels(px, py)
        return (Gy * w[None, :]) @ Gx.T

    def fourier_stats(self, px: np.ndarray, py: np.ndarray, w: np.ndarray) -> np.ndarray:
        Cx = np.cos(np.pi * self.k * px[None, :])
        Cy = np.cos(np.pi * self.k * py[None, :])
        return ((Cy * w[None, :]) @ Cx.T) / self.hk

    @property
    def with_velocity(self) -> bool:
        """Whether the input holds the points' velocities too: [x, y, vx, vy] (heading term)."""
        return self.heading_weight > 0

    @staticmethod
    def _moments(vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
        return np.stack([vx * vx + vy * vy, vx * vx - vy * vy, 2.0 * vx * vy])

    def heading_stats(self, px: np.ndarray, py: np.ndarray, vx: np.ndarray, vy: np.ndarray,
                      w: np.ndarray) -> np.ndarray:
        """(3, n, n): ``Gy diag(w f_k) Gx^T`` of the velocity moments f (see the module)."""
        _, _, Gx, Gy = self._kernels(px, py)
        f = self._moments(np.asarray(vx, float), np.asarray(vy, float))
        return np.stack([(Gy * (w * fk)[None, :]) @ Gx.T for fk in f])

    # -- value and gradient
    def _forward(self, z: np.ndarray) -> dict[str, object]:
        key = z.tobytes()
        if key == self._key:
            return self._cache
        if self.params is None:
            raise RuntimeError("objective parameters are not set")
        prm = self.params
        m = z.size // (4 if self.with_velocity else 2)
        px, py = z[:m], z[m: 2 * m]
        w, rho = self.w, prm.rho
        c: dict[str, object] = {"px": px, "py": py}
        f = 0.0
        if self.kl_weight or self.heading_weight:
            dX, dY, Gx, Gy = self._kernels(px, py)
            c.update(dX=dX, dY=dY, Gx=Gx, Gy=Gy)
        if self.kl_weight:
            Gyw = Gy * w[None, :]
            Q = (1 - rho) * (Gyw @ Gx.T) + rho * prm.Q_hist
            S = Q.sum()
            Qn = Q / S
            kl = -float(np.sum(prm.P * np.log(Qn + self.eps)))
            f += self.kl_weight * kl
            c.update(Gyw=Gyw, Qn=Qn, S=S, kl=kl)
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
        if self.heading_weight:
            vx, vy = z[2 * m: 3 * m], z[3 * m:]
            fk = self._moments(vx, vy)
            Hh = prm.H_hist if prm.H_hist is not None else 0.0
            Mk = (1 - rho) * np.stack([(Gy * (w * f_)[None, :]) @ Gx.T for f_ in fk]) + rho * Hh
            D = Mk[0] + self.heading_delta
            r1, r2 = Mk[1] / D, Mk[2] / D
            heading = float(np.sum(prm.P * (r1 * r1 + r2 * r2)))
            f += self.heading_weight * heading
            c.update(vx=vx, vy=vy, fk=fk, D=D, r1=r1, r2=r2, heading=heading)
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

    def heading(self, z: np.ndarray) -> float:
        """The heading term at z, unweighted (NaN when its weight is zero)."""
        c = self._forward(np.asarray(z, float).ravel())
        return float(c.get("heading", np.nan))  # type: ignore[arg-type]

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
        parts = [gx, gy]
        if self.heading_weight:
            parts += self._heading_gradient(c, gx, gy)
        self.n_grad += 1
        g = np.concatenate(parts)
        c["grad"] = g
        return g

    def _heading_gradient(self, c: dict[str, object], gx: np.ndarray,
                          gy: np.ndarray) -> list[np.ndarray]:
        """Adds the heading term's gradient in the positions to gx, gy (in place) and returns
        its gradient in the velocities, [gvx, gvy]."""
        assert self.params is not None
        P, rho, w = self.params.P, self.params.rho, self.w
        D: np.ndarray = c["D"]  # type: ignore[assignment]
        r1: np.ndarray = c["r1"]  # type: ignore[assignment]
        r2: np.ndarray = c["r2"]  # type: ignore[assignment]
        fk: np.ndarray = c["fk"]  # type: ignore[assignment]
        Gx: np.ndarray = c["Gx"]  # type: ignore[assignment]
        Gy: np.ndarray = c["Gy"]  # type: ignore[assignment]
        k = 2.0 * self.heading_weight * (1 - rho) * P / D
        dM = (-k * (r1 * r1 + r2 * r2), k * r1, k * r2)  # d heading / d M_k
        df = np.empty_like(fk)
        for i, d in enumerate(dM):
            B = d @ Gx  # (n_y, M): d / d Gy, before the weights w f_k
            df[i] = w * np.sum(Gy * B, axis=0)
            wf = (w * fk[i])[None, :]
            gy += np.sum(B * wf * Gy * c["dY"], axis=0) / self.sy2  # type: ignore[operator]
            gx += np.sum((d.T @ (Gy * wf)) * Gx * c["dX"], axis=0) / self.sx2  # type: ignore[operator]
        vx: np.ndarray = c["vx"]  # type: ignore[assignment]
        vy: np.ndarray = c["vy"]  # type: ignore[assignment]
        gvx = 2.0 * vx * (df[0] + df[1]) + 2.0 * vy * df[2]
        gvy = 2.0 * vy * (df[0] - df[1]) + 2.0 * vx * df[2]
        return [gvx, gvy]
