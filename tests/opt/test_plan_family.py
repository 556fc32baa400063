"""The planning benchmark's family: the generator's determinism, the stored references'
integrity (hash and a re-scoring of stored reference paths), and the shape-aware initial guess
(a ring's tour lies on the ring, a line's follows the line)."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

from hapctl.benchmarks import plan_family as pf
from opt.grid import TargetGrid
from opt.limits import Limits
from opt.metrics import evaluate
from opt.planner import Planner, PlannerConfig, _resample

SMALL = PlannerConfig(horizon_s=10.0, knots=100, control_intervals=50, kl_grid=20,
                      fourier_terms=12, max_iter=40)


@pytest.fixture(scope="module")
def small_planner() -> Planner:
    return Planner(Limits(), SMALL)


def test_generator_is_deterministic_from_its_seed() -> None:
    a, b = pf.synthetic_targets(3), pf.synthetic_targets(3)
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        assert a[k].shape == (pf.N_CELLS, pf.N_CELLS)
        assert a[k].sum() == pytest.approx(1.0)
        assert np.all(a[k] >= 0)
    c = pf.synthetic_targets(4)
    assert not np.array_equal(a["line_1mm"], c["line_1mm"])


def test_rendered_shapes_have_their_width() -> None:
    # a horizontal 2 mm band across the token covers 2 mm x 145 mm
    band = pf.polyline(np.array([[0.0, 72.0], [145.0, 72.0]]), 2.0)
    cell = (pf.TOKEN_MM / pf.N_CELLS) ** 2
    assert band.sum() * cell == pytest.approx(2.0 * 145.0, rel=0.08)  # +- one supersample row
    r = pf.ring(72.5, 72.5, 30.0, 30.0, 2.0)
    assert r.sum() * cell == pytest.approx(2 * np.pi * 30.0 * 2.0, rel=0.08)


def test_family_file_is_intact_and_its_references_rescore() -> None:
    """The stored file's SHA-256, the synthetic targets regenerated from the stored seed, and
    two stored reference paths scored again by opt.metrics (figures and limits)."""
    digest = pf.HASH_FILE.read_text().split()[0]
    assert pf.file_digest() == digest, "plan_family.npz changed: regenerate it and its hash"
    targets, refs, meta = pf.load_family()
    assert len(targets) >= 24
    assert sum(k.startswith("entropy_") for k in targets) == len(pf.SCENES)
    for name, v in pf.synthetic_targets(meta["seed"]).items():
        np.testing.assert_allclose(targets[name], v, rtol=0, atol=1e-15)
    paths = pf.reference_paths()
    limits, _ = pf.standard_problem()
    for name in ("ring_small", "entropy_leaf"):
        t, x, y = paths[name]
        fig = evaluate(TargetGrid(targets[name], limits.workspace_mm), t, x, y, limits.workspace_mm)
        assert fig["kl_sigma5"] == pytest.approx(refs[name]["kl_sigma5"], rel=1e-9)
        assert fig["erg_K20"] == pytest.approx(refs[name]["erg_K20"], rel=1e-9)
        assert fig["max_axis_speed"] <= 120 * 1.01 and fig["max_axis_acc"] <= 500 * 1.01
        assert fig["out_of_bounds"] == 0


def _tour_mm(planner: Planner, values: np.ndarray) -> np.ndarray:
    target = TargetGrid(values)
    n = 2 * planner.config.kl_grid
    F = _resample(target, planner.limits.workspace_mm, n, n)
    z = planner.tour_guess(F / F.sum(), (0.5, 0.5), (0.0, 0.0))
    X = z[: 2 * (planner.NT + 1)].reshape(-1, 2)[: planner.N + 1]
    return X * np.array([planner.W, planner.H])


def test_tour_guess_of_a_ring_lies_on_the_ring(small_planner: Planner) -> None:
    X = _tour_mm(small_planner, pf.ring(72.5, 72.5, 40.0, 40.0, 2.0))
    r = np.hypot(X[:, 0] - 72.5, X[:, 1] - 72.5)
    # after leaving the start (the centre), the tour runs on the ring (cells of 3.6 mm)
    on = np.abs(r[10:] - 40.0)
    assert np.median(on) < 3.0
    assert np.mean(on < 6.0) > 0.9
    # and goes round it: every quarter of the ring is visited
    ang = np.arctan2(X[10:, 1] - 72.5, X[10:, 0] - 72.5)
    assert len(np.unique(np.floor((ang + np.pi) / (np.pi / 2)))) == 4


def test_tour_guess_of_a_line_follows_the_line(small_planner: Planner) -> None:
    X = _tour_mm(small_planner, pf.polyline(np.array([[20.0, 30.0], [120.0, 110.0]]), 1.0))
    d = np.abs((X[:, 0] - 20.0) * 80.0 - (X[:, 1] - 30.0) * 100.0) / np.hypot(80.0, 100.0)
    assert np.median(d[10:]) < 3.0
    # it reaches both ends
    along = ((X[:, 0] - 20.0) * 100.0 + (X[:, 1] - 30.0) * 80.0) / np.hypot(80.0, 100.0)
    assert along.min() < 15.0 and along.max() > np.hypot(100.0, 80.0) - 15.0


def test_auto_rule_chooses_the_guess_from_the_target_shape(test_data) -> None:
    """`covers_workspace`: mass on (nearly) every cell -> lawnmower; thin shapes, spots, a hot
    spot over a 5 % floor, a map over part of the workspace -> tour."""
    from opt.planner import covers_workspace

    n = 25
    assert covers_workspace(np.ones((n, n)))
    floor = np.full((n, n), 0.05)
    floor[10:15, 10:15] = 20.0  # a hot spot that holds most of the mass on a floor
    assert not covers_workspace(floor)
    floor[10:15, 10:15] = 1.0  # a floor of 5 % of a spot that holds 4 % of the mass is mass
    assert covers_workspace(floor)
    half = np.ones((n, n))
    half[:, 18:] = 0.0  # a map that covers 72 % of the workspace
    assert not covers_workspace(half)
    assert not covers_workspace(pf.ring(72.5, 72.5, 40.0, 40.0, 2.0))
    p = Planner(Limits(), PlannerConfig())
    targets, _, _ = pf.load_family()
    chosen = {k: covers_workspace(p.target_params(TargetGrid(v))[0]) for k, v in targets.items()}
    assert not any(chosen.values()), [k for k, v in chosen.items() if v]  # the tour on all 26
    for name in ("blobs", "ring", "edges"):  # the yardstick's broad targets: the lawnmower
        assert covers_workspace(p.target_params(TargetGrid(np.load(test_data / "bench" / f"target_{name}.npy")))[0])


def test_auto_init_puts_the_chosen_guess_first() -> None:
    import dataclasses

    from opt.objective import ObjectiveParams

    for values, first in ((pf.ring(72.5, 72.5, 40.0, 40.0, 2.0), "tour"), (np.ones((50, 50)), "lawnmower")):
        target = TargetGrid(values)
        guesses: dict[tuple[str, int], list[np.ndarray]] = {}
        inits: tuple[tuple[Literal["auto", "tour", "lawnmower"], int], ...] = (
            ("auto", 1), ("auto", 2), ("tour", 1), ("lawnmower", 1))
        for init, starts in inits:
            p = Planner(Limits(), dataclasses.replace(SMALL, init=init, starts=starts))
            P, phi_k = p.target_params(target)
            p.objective.params = ObjectiveParams(P, phi_k, np.zeros_like(P), np.zeros_like(phi_k), 0.0)
            guesses[init, starts] = p.initial_guesses(target, P, (0.5, 0.5), (0.0, 0.0))
        assert len(guesses["auto", 1]) == 1 and len(guesses["auto", 2]) == 2
        other = "lawnmower" if first == "tour" else "tour"
        np.testing.assert_array_equal(guesses["auto", 1][0], guesses[first, 1][0])
        np.testing.assert_array_equal(guesses["auto", 2][0], guesses[first, 1][0])
        np.testing.assert_array_equal(guesses["auto", 2][1], guesses[other, 1][0])
    p = Planner(Limits(), dataclasses.replace(SMALL, init="auto", starts=2, max_iter=200))
    res = p.solve(TargetGrid(pf.ring(72.5, 72.5, 40.0, 40.0, 2.0)), (72.5, 72.5))
    assert res.converged or "feasible" in res.status


def test_planner_config_validates_the_new_options() -> None:
    with pytest.raises(ValueError, match="init"):
        PlannerConfig(init="spiral")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="starts"):
        PlannerConfig(starts=0)
    with pytest.raises(ValueError, match="replan_s"):
        PlannerConfig(horizon_s=10.0, knots=100, control_intervals=50, replan_s=20.0)
