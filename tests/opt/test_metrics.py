"""The ergodic measures: known answers, orthonormality, gradients against finite differences,
units, a path drawn from the target, and agreement with the benchmark yardstick."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from opt import metrics as M
from opt.errors import TargetError
from opt.grid import TargetGrid
from opt.objective import Objective, ObjectiveParams
from opt.trajectory import Trajectory, read_csv


def blob_target(n: int = 60, extent=(0.0, 0.0, 145.0, 145.0), centre=(50.0, 90.0), sd=18.0) -> TargetGrid:
    g = TargetGrid(np.ones((n, n)), extent)
    xc, yc = g.centres()
    X, Y = np.meshgrid(xc, yc)
    return TargetGrid(0.05 + np.exp(-((X - centre[0]) ** 2 + (Y - centre[1]) ** 2) / (2 * sd**2)), extent)


def sample_from(target: TargetGrid, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points drawn from the target (cells by mass, uniform inside each cell)."""
    ny, nx = target.shape
    idx = rng.choice(ny * nx, size=n, p=target.mass().ravel())
    i, j = np.divmod(idx, nx)
    dx, dy = target.cell
    x0, y0, _, _ = target.extent
    return x0 + (j + rng.random(n)) * dx, y0 + (i + rng.random(n)) * dy


def test_known_weights_and_normalisers() -> None:
    lam = M.lam_k(3)
    assert lam[0, 0] == 1.0
    assert lam[0, 1] == pytest.approx(2.0**-1.5)
    assert lam[2, 1] == pytest.approx(6.0**-1.5)
    hk = M.h_k(3, (0.0, 0.0, 4.0, 9.0))
    assert hk[0, 0] == pytest.approx(6.0)  # sqrt(36)
    assert hk[0, 2] == pytest.approx(np.sqrt(18.0))  # one non-zero index: 1/2
    assert hk[1, 1] == pytest.approx(3.0)  # two: 1/4


def test_basis_is_orthonormal_on_the_grid() -> None:
    # an offset, non-square rectangle: F_k uses k_i per axis and the axis' own length
    extent = (10.0, -5.0, 90.0, 35.0)
    nx, ny, K = 40, 30, 8
    g = TargetGrid(np.ones((ny, nx)), extent)
    xc, yc = g.centres()
    X, Y = np.meshgrid(xc, yc)
    F = M.fourier_basis(X.ravel(), Y.ravel(), K, extent).reshape(-1, K * K)
    dx, dy = g.cell
    gram = F.T @ F * dx * dy
    np.testing.assert_allclose(gram, np.eye(K * K), atol=1e-12)


def test_uniform_target_coefficients() -> None:
    extent = (0.0, 0.0, 145.0, 100.0)
    phi = M.target_coefficients(TargetGrid(np.ones((50, 70)), extent), 6)
    expected = np.zeros((6, 6))
    expected[0, 0] = 1.0 / np.sqrt(145.0 * 100.0)
    np.testing.assert_allclose(phi, expected, atol=1e-15)


def test_path_drawn_from_the_target_scores_near_zero(rng: np.random.Generator) -> None:
    target = blob_target()
    x, y = sample_from(target, 40000, rng)
    good = M.ergodic_metric(target, x, y, 10)
    bad = M.ergodic_metric(target, np.full(100, 120.0), np.full(100, 20.0), 10)
    uniform_x, uniform_y = rng.uniform(0, 145, 40000), rng.uniform(0, 145, 40000)
    meh = M.ergodic_metric(target, uniform_x, uniform_y, 10)
    assert good < 2e-3 * bad
    assert good < 0.02 * meh
    # the KL measure of such a path is near its floor (the kernel's blur of a smooth target)
    kl = M.kl_grid(target, x[::10], y[::10], 25.0)
    assert 0 <= kl < 0.03
    assert M.kl_grid(target, uniform_x[::10], uniform_y[::10], 25.0) > 5 * kl


def test_same_answers_in_mm_and_normalised_units(rng: np.random.Generator) -> None:
    L = 145.0
    values = blob_target().values
    mm, unit = TargetGrid(values, (0, 0, L, L)), TargetGrid(values, (0, 0, 1, 1))
    x, y = rng.uniform(0, L, 500), rng.uniform(0, L, 500)
    for K in (5, 20):
        e_mm = M.ergodic_metric(mm, x, y, K)
        e_unit = M.ergodic_metric(unit, x / L, y / L, K)
        assert e_mm * L * L == pytest.approx(e_unit, rel=1e-10)  # the metric's unit is 1/area
    assert M.kl_grid(mm, x, y, 25.0) == pytest.approx(M.kl_grid(unit, x / L, y / L, 25.0 / L**2), rel=1e-10)
    s, p = M.target_samples(mm, 300)
    kl_mm = M.kl_measure(s, p, x, y, 25.0)
    kl_unit = M.kl_measure(s / L, p, x / L, y / L, 25.0 / L**2)
    assert kl_mm == pytest.approx(kl_unit + np.log(L * L), rel=1e-10)  # q is a density: 1/area


def _fd(f, v: np.ndarray, idx, h: float) -> np.ndarray:
    out = []
    for i in idx:
        a, b = v.copy(), v.copy()
        a[i] += h
        b[i] -= h
        out.append((f(a) - f(b)) / (2 * h))
    return np.array(out)


def test_fourier_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    target = blob_target(extent=(5.0, 10.0, 125.0, 150.0))
    x, y = rng.uniform(5, 125, 60), rng.uniform(10, 150, 60)
    w = rng.random(60)
    _, gx, gy = M.ergodic_metric_grad(target, x, y, 12, w)
    idx = [0, 7, 33, 59]
    fdx = _fd(lambda v: M.ergodic_metric(target, v, y, 12, w), x, idx, 1e-4)
    fdy = _fd(lambda v: M.ergodic_metric(target, x, v, 12, w), y, idx, 1e-4)
    np.testing.assert_allclose(gx[idx], fdx, rtol=1e-5, atol=1e-14)
    np.testing.assert_allclose(gy[idx], fdy, rtol=1e-5, atol=1e-14)


def test_kl_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    target = blob_target()
    s, p = M.target_samples(target, 400, seed=3)
    x, y = rng.uniform(0, 145, 80), rng.uniform(0, 145, 80)
    _, gx, gy = M.kl_measure_grad(s, p, x, y, 25.0)
    idx = [1, 40, 79]
    fdx = _fd(lambda v: M.kl_measure(s, p, v, y, 25.0), x, idx, 1e-5)
    fdy = _fd(lambda v: M.kl_measure(s, p, x, v, 25.0), y, idx, 1e-5)
    np.testing.assert_allclose(gx[idx], fdx, rtol=1e-5, atol=1e-10)
    np.testing.assert_allclose(gy[idx], fdy, rtol=1e-5, atol=1e-10)


def test_kl_uses_log_sum_exp_and_a_variance() -> None:
    s = np.array([[0.0, 0.0], [100.0, 0.0]])
    p = np.array([0.5, 0.5])
    # a path at the first sample: the far sample's log q is -d^2 / (2 Sigma) - log(2 pi Sigma),
    # far below exp's underflow, and still finite
    v = M.kl_measure(s, p, np.zeros(3), np.zeros(3), 1.0)
    expected = -0.5 * (-np.log(2 * np.pi)) - 0.5 * (-100.0**2 / 2 - np.log(2 * np.pi))
    assert v == pytest.approx(expected, rel=1e-12)
    # variance, not standard deviation: doubling Sigma halves the exponent
    v4 = M.kl_measure(s, p, np.zeros(3), np.zeros(3), 4.0)
    assert v4 == pytest.approx(-0.5 * -np.log(8 * np.pi) - 0.5 * (-100.0**2 / 8 - np.log(8 * np.pi)), rel=1e-12)
    with pytest.raises(ValueError):
        M.kl_measure(s, p, np.zeros(3), np.zeros(3), 0.0)
    with pytest.raises(TargetError):
        M.kl_measure(s, np.zeros(2), np.zeros(3), np.zeros(3), 1.0)


def test_halton_known_values() -> None:
    h = M.halton(4, 2)
    np.testing.assert_allclose(h[:, 0], [0.5, 0.25, 0.75, 0.125])
    np.testing.assert_allclose(h[:, 1], [1 / 3, 2 / 3, 1 / 9, 4 / 9])


def test_target_grid_rejects_bad_values() -> None:
    for bad, word in ((np.full((4, 4), np.nan), "NaN"), (-np.ones((4, 4)), "negative"),
                      (np.zeros((4, 4)), "zero"), (np.ones(5), "2-D")):
        with pytest.raises(TargetError, match=word):
            TargetGrid(bad)
    with pytest.raises(TargetError, match="no mass inside"):
        TargetGrid(np.pad(np.ones((2, 2)), ((0, 8), (0, 8))), (0, 0, 100, 100)).restricted((60, 60, 100, 100))


def test_planner_objective_agrees_with_the_plain_metrics(rng: np.random.Generator) -> None:
    """The planner's separable BLAS objective against opt.metrics (two implementations)."""
    n, K, M_pts = 20, 10, 120
    w = rng.random(M_pts)
    sigma = 0.05
    obj = Objective(n, K, sigma, sigma, w, kl_weight=1.0, fourier_weight=1.0, eps=0.0)
    target = blob_target(n=n, extent=(0, 0, 1, 1), centre=(0.3, 0.6), sd=0.15)
    P = target.mass()
    phi_k = M.target_coefficients(target, K)
    obj.params = ObjectiveParams(P, phi_k, np.zeros((n, n)), np.zeros((K, K)), 0.0)
    px, py = rng.random(M_pts), rng.random(M_pts)
    z = np.concatenate([px, py])
    kl, erg = obj.terms(z)
    assert erg == pytest.approx(M.ergodic_metric(target, px, py, K, w), rel=1e-10)
    xc, yc = target.centres()
    GX, GY = np.meshgrid(xc, yc)
    logq = M.log_kernel_density(GX.ravel(), GY.ravel(), px, py, sigma**2, w)
    logqn = logq - np.log(np.sum(np.exp(logq)))
    assert kl == pytest.approx(-np.sum(P.ravel() * logqn), rel=1e-10)
    assert kl + np.sum(P * np.log(P)) == pytest.approx(M.kl_grid(target, px, py, sigma**2, w, floor=0.0), rel=1e-9)
    # its gradient against finite differences, with a history mixed in
    obj.params = ObjectiveParams(P, phi_k, obj.kernel_stats(px[::-1], py, w / w.sum()),
                                 obj.fourier_stats(px[::-1], py, w / w.sum()), 0.4)
    obj.eps = 1e-9
    g = obj.gradient(z)
    idx = [0, 50, 119, 130, 239]
    np.testing.assert_allclose(g[idx], _fd(obj.value, z, idx, 1e-6), rtol=1e-5, atol=1e-8)


def test_agrees_with_the_yardstick(shared_dir, tmp_path, rng: np.random.Generator) -> None:
    """opt's figures match ../shared/bench/erg_eval.py (run as a program) on a trajectory."""
    bench = shared_dir / "bench"
    t = np.linspace(0, 30, 301)
    x = 72.5 + 60 * np.sin(2 * np.pi * t / 11.0) * np.cos(t / 7)
    y = 72.5 + 60 * np.sin(2 * np.pi * t / 13.0 + 0.4)
    z = np.zeros_like(t)
    path = tmp_path / "traj.csv"
    Trajectory(t, x, y, z, z, z, z).write_csv(path)
    for name in ("blobs", "ring", "edges"):
        target_path = bench / f"target_{name}.npy"
        out = subprocess.run([sys.executable, str(bench / "erg_eval.py"), str(target_path), str(path)],
                             capture_output=True, text=True, check=True)
        ref = json.loads(out.stdout.strip().splitlines()[-1])
        back = read_csv(path)  # the values as written (6 decimals), which the yardstick reads
        ours = M.evaluate(TargetGrid(np.load(target_path)), back.t, back.x, back.y)
        for key in ("erg_K10", "erg_K20", "kl_sigma5", "path_mm", "max_axis_speed", "max_axis_acc"):
            assert ours[key] == pytest.approx(ref[key], rel=1e-6), (name, key)
        assert ours["out_of_bounds"] == ref["out_of_bounds"]


def test_objective_caches_the_last_gradient_and_not_a_stale_one(rng: np.random.Generator) -> None:
    """IPOPT asks for the gradient twice at most points: the second is the cached array, and a
    new point or new parameters compute it afresh."""
    n, K, M_pts = 12, 6, 40
    w = rng.random(M_pts)
    obj = Objective(n, K, 0.05, 0.05, w)
    target = blob_target(n=n, extent=(0, 0, 1, 1), centre=(0.4, 0.5), sd=0.2)
    P, phi_k = target.mass(), M.target_coefficients(target, K)
    obj.params = ObjectiveParams(P, phi_k, np.zeros((n, n)), np.zeros((K, K)), 0.0)
    z1, z2 = rng.random(2 * M_pts), rng.random(2 * M_pts)
    g1 = obj.gradient(z1).copy()
    assert obj.gradient(z1.copy()) is obj.gradient(z1) and obj.n_grad == 1
    g2 = obj.gradient(z2)
    assert obj.n_grad == 2 and not np.allclose(g1, g2)
    np.testing.assert_array_equal(obj.gradient(z1), g1)
    obj.params = ObjectiveParams(P.T.copy(), phi_k, np.zeros((n, n)), np.zeros((K, K)), 0.0)
    assert not np.allclose(obj.gradient(z1), g1)


def _anisotropy_by_loops(obj: Objective, px, py, vx, vy, w, P) -> float:
    """The heading term from its definition, cell by cell (the second implementation): the
    kernel-weighted velocity second-moment tensor T of every cell, and
    ((Txx - Tyy)^2 + (2 Txy)^2) / (Txx + Tyy + delta)^2 weighted by the target."""
    total = 0.0
    w = w / w.sum()
    for i, sy in enumerate(obj.s):
        for j, sx in enumerate(obj.s):
            g = w * np.exp(-((sx - px) ** 2) / (2 * obj.sx2) - ((sy - py) ** 2) / (2 * obj.sy2))
            txx, tyy, txy = np.sum(g * vx * vx), np.sum(g * vy * vy), np.sum(g * vx * vy)
            d = txx + tyy + obj.heading_delta
            total += P[i, j] * ((txx - tyy) ** 2 + (2 * txy) ** 2) / d**2
    return total


def test_heading_term_known_answers(rng: np.random.Generator) -> None:
    """0 for every direction equally often at every place, 1 for one axis of travel whichever
    its sign or its angle, and the same figure as the cell-by-cell definition."""
    n, K = 12, 6
    gx, gy = np.meshgrid((np.arange(24) + 0.5) / 24, (np.arange(24) + 0.5) / 24)
    px, py = np.tile(gx.ravel(), 2), np.tile(gy.ravel(), 2)  # every place twice
    m = px.size
    w = np.ones(m)
    obj = Objective(n, K, 0.06, 0.06, w, heading_weight=1.0)
    P = np.ones((n, n)) / n**2
    obj.params = ObjectiveParams(P, np.zeros((K, K)), np.zeros((n, n)), np.zeros((K, K)), 0.0)
    half = m // 2
    sign = rng.choice([-1.0, 1.0], m)
    cases = {
        "along x, either sign": (0.5 * sign, np.zeros(m), 1.0),
        "along a diagonal": (0.4 * np.ones(m), 0.4 * np.ones(m), 1.0),
        "along x, then along y": (np.r_[0.5 * sign[:half], np.zeros(half)],
                                  np.r_[np.zeros(half), 0.5 * sign[half:]], 0.0),
        "along both diagonals": (0.4 * np.ones(m), np.r_[0.4 * np.ones(half), -0.4 * np.ones(half)], 0.0),
    }
    for name, (vx, vy, want) in cases.items():
        got = obj.heading(np.concatenate([px, py, vx, vy]))
        assert got == pytest.approx(want, abs=0.02), name
        assert got == pytest.approx(_anisotropy_by_loops(obj, px, py, vx, vy, w, P), rel=1e-9), name
    # random paths: the two implementations agree, and the term lies in [0, 1]
    obj = Objective(n, K, 0.06, 0.06, np.ones(50), heading_weight=1.0)
    obj.params = ObjectiveParams(P, np.zeros((K, K)), np.zeros((n, n)), np.zeros((K, K)), 0.0)
    for _ in range(3):
        px, py, vx, vy = rng.random(50), rng.random(50), rng.normal(size=50), rng.normal(size=50)
        got = obj.heading(np.concatenate([px, py, vx, vy]))
        assert 0.0 <= got <= 1.0
        assert got == pytest.approx(_anisotropy_by_loops(obj, px, py, vx, vy, np.ones(50), P), rel=1e-9)


def test_heading_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    """With the KL and Fourier terms and a history mixed in: every coordinate of the gradient,
    positions and velocities, against central differences."""
    n, K, m = 12, 6, 40
    w = rng.random(m)
    obj = Objective(n, K, 0.05, 0.06, w, kl_weight=1.0, fourier_weight=2.0, heading_weight=3.0)
    assert obj.with_velocity
    P = blob_target(n=n, extent=(0, 0, 1, 1), centre=(0.4, 0.6), sd=0.2).mass()
    hp, hv = rng.random(2 * m), rng.normal(size=2 * m)
    H_hist = obj.heading_stats(hp[:m], hp[m:], hv[:m], hv[m:], w / w.sum())
    obj.params = ObjectiveParams(P, rng.normal(size=(K, K)) * 0.1, rng.random((n, n)) * 1e-3,
                                 rng.normal(size=(K, K)) * 0.01, 0.3, H_hist)
    z = np.concatenate([rng.random(2 * m), rng.normal(size=2 * m) * 0.5])
    g = obj.gradient(z)
    idx = list(range(4 * m))
    np.testing.assert_allclose(g, _fd(obj.value, z, idx, 1e-6), rtol=1e-5, atol=1e-7)
    # without the term the objective takes positions only, and is unchanged by it
    plain = Objective(n, K, 0.05, 0.06, w, kl_weight=1.0, fourier_weight=2.0)
    plain.params = obj.params
    assert not plain.with_velocity
    assert obj.value(z) == pytest.approx(plain.value(z[: 2 * m]) + 3.0 * obj.heading(z), rel=1e-12)
