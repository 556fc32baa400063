"""The planner: limits on random targets, start state, history, warm starts, fallbacks, errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from opt.baselines import random_walk, raster
from opt.errors import InfeasibleError, LimitsError, TargetError
from opt.grid import TargetGrid
from opt.limits import Limits, check_path
from opt.metrics import evaluate, kl_grid
from opt.planner import Planner, PlannerConfig

SMALL = PlannerConfig(horizon_s=10.0, knots=100, control_intervals=50, kl_grid=20,
                      fourier_terms=12, max_iter=40)


def random_target(rng: np.random.Generator, n: int = 50, extent=(0.0, 0.0, 145.0, 145.0)) -> TargetGrid:
    """A floor plus a few Gaussian bumps and a thin line, at random places."""
    g = TargetGrid(np.ones((n, n)), extent)
    xc, yc = g.centres()
    X, Y = np.meshgrid(xc, yc)
    v = np.full_like(X, 0.05)
    x0, y0, x1, y1 = extent
    for _ in range(rng.integers(1, 4)):
        cx, cy = rng.uniform(x0, x1), rng.uniform(y0, y1)
        sd = rng.uniform(4, 25)
        v += rng.uniform(0.3, 1) * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * sd**2))
    a = rng.uniform(0, np.pi)
    d = np.abs((X - 0.5 * (x0 + x1)) * np.sin(a) - (Y - 0.5 * (y0 + y1)) * np.cos(a))
    v += 0.8 * (d < 3)
    return TargetGrid(v, extent)


def assert_feasible(res, limits: Limits, start, start_v=(0.0, 0.0)) -> None:
    c = check_path(res.t, res.x, res.y, limits)
    assert c["max_axis_speed"] <= limits.vmax_mm_s * 1.01
    assert c["max_axis_acc"] <= limits.amax_mm_s2 * 1.01
    assert c["out_of_bounds"] == 0
    assert np.max(np.abs(np.r_[res.vx, res.vy])) <= limits.vmax_mm_s * (1 + 1e-6)
    assert np.max(np.abs(np.r_[res.ax, res.ay])) <= limits.amax_mm_s2 * (1 + 1e-6)
    assert (res.x[0], res.y[0]) == pytest.approx(start, abs=1e-9)
    assert (res.vx[0], res.vy[0]) == pytest.approx(start_v, abs=1e-9)


@pytest.fixture(scope="module")
def small_planner() -> Planner:
    return Planner(Limits(), SMALL)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_limits_respected_on_random_targets(small_planner: Planner, seed: int) -> None:
    rng = np.random.default_rng(seed)
    target = random_target(rng)
    start = tuple(rng.uniform(5, 140, 2))
    res = small_planner.solve(target, start)
    assert_feasible(res, small_planner.limits, start)
    assert res.trajectory.t[-1] == pytest.approx(SMALL.horizon_s)
    assert len(res.t) == SMALL.knots + 1
    assert res.iterations > 0 and np.isfinite(res.kl) and np.isfinite(res.erg)
    # better than the baselines of the same path length on both measures
    fig = evaluate(target, res.t, res.x, res.y)
    for base in (raster(fig["path_mm"], small_planner.limits, start),
                 random_walk(fig["path_mm"], small_planner.limits, start, rng)):
        b = evaluate(target, base.t, base.x, base.y)
        assert fig["kl_sigma5"] < b["kl_sigma5"]
        assert fig["erg_K10"] < b["erg_K10"]


def test_offset_smaller_workspace_and_start_velocity(rng: np.random.Generator) -> None:
    limits = Limits(80.0, 300.0, (20.0, 35.0, 120.0, 100.0))
    planner = Planner(limits, SMALL)
    target = random_target(rng)  # covers the whole token; only the workspace part is reachable
    start, v0 = (110.0, 40.0), (60.0, -40.0)
    res = planner.solve(target, start, start_velocity=v0)
    assert_feasible(res, limits, start, v0)
    # the planner's KL grid carries only the reachable mass
    P, _ = planner.target_params(target)
    assert P.sum() == pytest.approx(1.0)


def test_jerk_limit_and_end_at_rest(rng: np.random.Generator) -> None:
    limits = Limits(jmax_mm_s3=2000.0)
    planner = Planner(limits, dataclasses.replace(SMALL, end_at_rest=True))
    res = planner.solve(random_target(rng), (72.5, 72.5))
    assert_feasible(res, limits, (72.5, 72.5))
    jerk = np.abs(np.diff(np.r_[res.ax[:: planner.r]], axis=0)) / planner.dt
    assert jerk.max() <= 2000.0 * (1 + 1e-6)
    assert (res.vx[-1], res.vy[-1]) == pytest.approx((0.0, 0.0), abs=1e-6)


def test_warm_start_reduces_iterations(rng: np.random.Generator) -> None:
    cfg = dataclasses.replace(SMALL, max_iter=400, obj_change_tol=1e-5, acceptable_iter=5)
    planner = Planner(Limits(), cfg)
    target = random_target(rng)
    cold = planner.solve(target, (40.0, 60.0))
    warm = planner.solve(target, (40.0, 60.0), warm=cold)
    assert cold.converged and warm.converged
    assert warm.iterations < cold.iterations
    assert warm.objective <= cold.objective * (1 + 1e-3)
    # a slightly changed target (the next entropy map) also starts from the previous plan
    nudged = TargetGrid(target.values * (1 + 0.05 * rng.random(target.shape)), target.extent)
    again = planner.solve(nudged, (40.0, 60.0), warm=cold)
    assert again.iterations < planner.solve(nudged, (40.0, 60.0)).iterations


def test_history_aware_plans_cover_what_earlier_plans_missed(small_planner: Planner) -> None:
    target = TargetGrid(np.ones((50, 50)))
    first = small_planner.solve(target, (20.0, 20.0))
    start, v0 = first.trajectory.end_state()[:2], first.trajectory.end_state()[2:]
    with_history = small_planner.solve(target, start, v0, history=first.coverage)
    without = small_planner.solve(target, start, v0)
    assert_feasible(with_history, small_planner.limits, start, v0)

    def joined(second):
        return np.r_[first.x, second.x[1:]], np.r_[first.y, second.y[1:]]

    kl_with = kl_grid(target, *joined(with_history))
    kl_without = kl_grid(target, *joined(without))
    assert kl_with < 0.8 * kl_without
    # the history-aware plan stays away from where the first plan already was
    def near_first(res) -> float:
        d = np.hypot(res.x[:, None] - first.x[None, :], res.y[:, None] - first.y[None, :]).min(axis=1)
        return float(np.mean(d < 6.0))

    assert near_first(with_history) < near_first(without)
    # coverages add up time-weighted
    total = first.coverage + with_history.coverage
    assert total.duration_s == pytest.approx(2 * SMALL.horizon_s)
    np.testing.assert_allclose(total.Q, 0.5 * (first.coverage.Q + with_history.coverage.Q))


def test_coverage_of_a_path_matches_the_plan_statistics(small_planner: Planner) -> None:
    res = small_planner.solve(TargetGrid(np.ones((20, 20))), (70.0, 70.0))
    cov = small_planner.coverage(res.t, res.x, res.y)
    # from the 0.1 s samples, linearly interpolated, against the exact sub-samples of the plan
    np.testing.assert_allclose(cov.Q, res.coverage.Q, atol=0.15 * res.coverage.Q.max())
    assert np.corrcoef(cov.Q.ravel(), res.coverage.Q.ravel())[0, 1] > 0.99
    np.testing.assert_allclose(cov.C, res.coverage.C, atol=0.02 * np.abs(res.coverage.C).max())


def test_unconverged_solve_returns_a_feasible_flagged_plan(rng: np.random.Generator) -> None:
    planner = Planner(Limits(), dataclasses.replace(SMALL, max_iter=2))
    res = planner.solve(random_target(rng), (72.5, 72.5), start_velocity=(100.0, -80.0))
    assert not res.converged
    assert_feasible(res, planner.limits, (72.5, 72.5), (100.0, -80.0))


def test_bad_input_is_named(small_planner: Planner) -> None:
    target = TargetGrid(np.ones((10, 10)))
    with pytest.raises(InfeasibleError, match="outside the workspace"):
        small_planner.solve(target, (150.0, 10.0))
    with pytest.raises(InfeasibleError, match="cannot stop"):
        small_planner.solve(target, (144.0, 72.0), start_velocity=(110.0, 0.0))
    with pytest.raises(InfeasibleError, match="exceeds vmax"):
        small_planner.solve(target, (72.0, 72.0), start_velocity=(0.0, 130.0))
    with pytest.raises(TargetError, match="no mass inside"):
        Planner(Limits(workspace_mm=(0, 0, 50, 50)), SMALL).solve(
            TargetGrid(np.pad(np.ones((5, 5)), ((10, 0), (10, 0)))), (10.0, 10.0))
    with pytest.raises(ValueError, match="multiple"):
        PlannerConfig(knots=300, control_intervals=7)


def test_a_state_the_braking_tail_reaches_is_a_valid_start(small_planner: Planner) -> None:
    """The planning notebook's replanning chain (full configuration) stopped with "cannot stop
    within the workspace": a plan's braking tail bounds positions at the output samples, so
    it may reverse between two samples and end a plan moving at 60 mm/s 3.55 mm from the
    wall, where the continuous stopping distance is 3.6 mm. Such a state must start a plan."""
    p = small_planner
    assert p.r == 2 and p.dt == pytest.approx(0.2)
    # the tail: full braking for one interval (sample at 0.1 s at 144.95 mm), back to rest
    x, v = 145.0 - 3.55, 60.0
    assert v * v / (2 * p.limits.amax_mm_s2) > 145.0 - x
    target = TargetGrid(np.ones((10, 10)))
    for start, vel in (((x, 72.0), (v, 0.0)), ((72.0, 145.0 - x), (0.0, -v)), ((x, 145.0 - x), (v, -v))):
        res = p.solve(target, start, start_velocity=vel)
        assert_feasible(res, p.limits, start, vel)
    # a state no sampled brake recovers from still fails, with the continuous figures named
    with pytest.raises(InfeasibleError, match="cannot stop"):
        p.solve(target, (145.0 - 3.0, 72.0), start_velocity=(60.0, 0.0))


def test_every_end_state_of_a_replanning_chain_starts_the_next_plan() -> None:
    """Plans pulled against the walls (mass in the corners), chained from their end states
    moving, as the planning notebook replans."""
    planner = Planner(Limits(), dataclasses.replace(SMALL, max_iter=30))
    v = np.full((20, 20), 0.01)
    v[0, 0] = v[-1, -1] = v[0, -1] = v[-1, 0] = 1.0
    target = TargetGrid(v)
    state, history = (72.5, 72.5, 0.0, 0.0), planner.empty_coverage()
    for _ in range(4):
        res = planner.solve(target, state[:2], state[2:], history=history)
        assert_feasible(res, planner.limits, state[:2], state[2:])
        history = history + res.coverage
        state = res.trajectory.end_state()
        assert max(abs(state[2]), abs(state[3])) > 1.0  # it ends moving


def test_a_converging_solve_is_not_replaced_by_the_brake_fallback() -> None:
    """The planning notebook's sweep (small configuration: 20 s, 100 knots, 50 intervals): the
    re-integrated plan exceeded the workspace by 1.8e-7 (IPOPT's relaxed bounds carried along
    the horizon), which the feasibility check's 1e-7 rejected, and the solve fell back to
    braking at the start (a path of 0 mm)."""
    n = 100
    c = (np.arange(n) + 0.5) * 145.0 / n
    X, Y = np.meshgrid(c, c)
    v = 0.05 + 0.9 * np.exp(-((X - 40) ** 2 + (Y - 45) ** 2) / (2 * 12**2))
    v += 0.6 * np.exp(-((X - 110) ** 2 + (Y - 110) ** 2) / (2 * 6**2))
    v += 1.0 * (np.abs(np.hypot((X - 95) / 30, (Y - 50) / 18) - 1) < 0.08)
    planner = Planner(Limits(), PlannerConfig(horizon_s=20.0, knots=100, control_intervals=50))
    res = planner.solve(TargetGrid(v), (72.5, 72.5))
    assert not res.status.startswith("fallback"), res.status
    assert_feasible(res, planner.limits, (72.5, 72.5))
    assert evaluate(TargetGrid(v), res.t, res.x, res.y)["path_mm"] > 1000.0


def test_start_velocity_within_rounding_of_vmax_is_accepted(small_planner: Planner) -> None:
    """A plan's end velocity can sit at vmax to IPOPT's bound tolerance (1e-8 relative)."""
    target = TargetGrid(np.ones((10, 10)))
    res = small_planner.solve(target, (20.0, 72.0), start_velocity=(120.0 * (1 + 5e-8), 0.0))
    assert res.vx[0] == pytest.approx(120.0)


@pytest.mark.slow
def test_standard_problem_on_unseen_targets_beats_baselines() -> None:
    """The default planner on targets it was never tuned on: limits, both measures beat the
    random walk and the raster of the same length."""
    planner = Planner()
    for seed in (11, 12):
        rng = np.random.default_rng(seed)
        target = random_target(rng, n=100)
        res = planner.solve(target, (72.5, 72.5))
        assert_feasible(res, planner.limits, (72.5, 72.5))
        fig = evaluate(target, res.t, res.x, res.y)
        for base in (raster(fig["path_mm"], planner.limits, (72.5, 72.5)),
                     random_walk(fig["path_mm"], planner.limits, (72.5, 72.5), rng)):
            b = evaluate(target, base.t, base.x, base.y)
            assert fig["kl_sigma5"] < 0.5 * b["kl_sigma5"]
            assert fig["erg_K20"] < 0.5 * b["erg_K20"]


@pytest.mark.slow
def test_standard_problem_meets_the_benchmark_quality(test_data) -> None:
    """The three yardstick targets with the defaults: the issue's quality bars (not timing)."""
    best = {"blobs": (0.028, 0.103e-6), "ring": (0.200, 0.034e-6), "edges": (0.220, 0.072e-6)}
    planner = Planner()
    for name, (kl_ref, erg_ref) in best.items():
        target = TargetGrid(np.load(test_data / "bench" / f"target_{name}.npy"))
        res = planner.solve(target, (72.5, 72.5))
        fig = evaluate(target, res.t, res.x, res.y)
        assert fig["kl_sigma5"] <= 1.1 * kl_ref, name
        assert fig["erg_K20"] <= 1.5 * erg_ref, name
        assert fig["max_axis_speed"] <= 120 * 1.01 and fig["max_axis_acc"] <= 500 * 1.01
        assert fig["out_of_bounds"] == 0


def test_lanes_along_y_are_the_x_guess_of_the_transposed_problem(small_planner: Planner,
                                                                 rng: np.random.Generator) -> None:
    """On the square workspace with the same limits per axis, the y-lane guess for a target P
    is the x-lane guess for P transposed with every (x, y) pair swapped."""
    n = 25
    P = rng.uniform(0.2, 1.0, (n, n))
    P /= P.sum()
    start, v0 = (0.2, 0.7), (0.0, 0.0)
    gy = small_planner.initial_guess(P, start, v0, axis="y")
    gx = small_planner.initial_guess(P.T, start[::-1], v0[::-1], axis="x")
    swap = lambda g: g.reshape(-1, 2)[:, ::-1].ravel()  # noqa: E731
    np.testing.assert_allclose(gy, swap(gx), atol=1e-12)
    assert not np.allclose(gy, small_planner.initial_guess(P, start, v0, axis="x"))


def test_plans_keep_the_direction_of_their_lanes(small_planner: Planner) -> None:
    """A uniform target's plan keeps much of its lawnmower guess: mostly along x from x-lanes,
    mostly along y from y-lanes (the loop's `lane_axes = "alternate"` relies on it)."""
    share = {}
    for axis in ("x", "y"):
        res = small_planner.solve(TargetGrid(np.ones((40, 40))), (20.0, 20.0), lanes_axis=axis)
        tr = res.trajectory
        moving = np.hypot(tr.vx, tr.vy) > 1.0
        share[axis] = float(np.mean(np.abs(tr.vx[moving]) > np.abs(tr.vy[moving])))
    assert share["x"] > 0.7 and share["y"] < 0.3, share
    with pytest.raises(LimitsError, match="lanes_axis"):
        small_planner.solve(TargetGrid(np.ones((40, 40))), (20.0, 20.0), lanes_axis="z")


def test_min_speed_makes_a_plan_come_back_instead_of_slowing_down() -> None:
    """`min_speed_mm_s` bounds the plan's mean speed from below: on a spot target the plan
    without it runs at about 77 mm/s; with 85 it runs at 85 within 2 %, under the same limits."""
    cfg = dataclasses.replace(SMALL, max_iter=150)
    g = TargetGrid(np.ones((40, 40)))
    xc, yc = g.centres()
    X, Y = np.meshgrid(xc, yc)
    spot = TargetGrid(0.01 + np.exp(-((X - 100) ** 2 + (Y - 60) ** 2) / (2 * 6.0**2)))
    limits = Limits()
    speed = {}
    for ms in (0.0, 85.0):
        res = Planner(limits, dataclasses.replace(cfg, min_speed_mm_s=ms)).solve(spot, (20.0, 20.0))
        assert_feasible(res, limits, (20.0, 20.0))
        tr = res.trajectory
        speed[ms] = float(np.mean(np.hypot(tr.vx, tr.vy)))
    assert speed[0.0] < 80.0, speed
    assert speed[85.0] >= 85.0 * 0.98, speed


@pytest.mark.parametrize("ms, match", [(-1.0, "min_speed_mm_s: must be >= 0"),
                                       (float("nan"), "min_speed_mm_s: must be >= 0"),
                                       (100.0, "more than 0.8 x the speed limit")])
def test_bad_min_speed_is_named(ms: float, match: str) -> None:
    with pytest.raises(LimitsError, match=match):
        Planner(Limits(), dataclasses.replace(SMALL, min_speed_mm_s=ms))


def _thin_ring() -> TargetGrid:
    """A ring of mass 40 mm in radius about the workspace's centre, about 4 mm wide."""
    g = TargetGrid(np.ones((40, 40)))
    xc, yc = g.centres()
    X, Y = np.meshgrid(xc, yc)
    d = np.abs(np.hypot(X - 72, Y - 72) - 40)
    return TargetGrid(0.05 + np.exp(-(d**2) / 18.0))


def test_a_speed_floor_keeps_the_plan_moving_where_the_target_has_mass() -> None:
    """`speed_floor_mm_s` penalises every knot below the floor: on a thin ring the plan
    without it slows to about 35 mm/s (10th percentile of its speed away from the start and
    the end), with a floor of 60 it keeps above 45, for almost the same KL measure."""
    ring = _thin_ring()
    limits = Limits()
    q10, kl = {}, {}
    for floor in (0.0, 60.0):
        res = Planner(limits, dataclasses.replace(SMALL, speed_floor_mm_s=floor)).solve(ring, (20.0, 20.0))
        assert_feasible(res, limits, (20.0, 20.0))
        tr = res.trajectory
        q10[floor] = float(np.percentile(np.hypot(tr.vx, tr.vy)[10:-10], 10))
        kl[floor] = res.kl
    assert q10[0.0] < 40.0 and q10[60.0] > 45.0, q10
    assert kl[60.0] < 1.01 * kl[0.0], kl


def test_a_speed_ceiling_keeps_the_plan_in_a_band_of_speeds() -> None:
    """`speed_ceiling_mm_s` penalises every knot above the ceiling: on the thin ring the plan
    with the floor alone races at up to about 110 mm/s (90th percentile of its speed away from
    the start and the end); with a ceiling of 75 as well it stays below 90 and keeps the floor,
    for a KL measure within a few per cent."""
    ring = _thin_ring()
    limits = Limits()
    q, kl = {}, {}
    for ceiling in (0.0, 75.0):
        cfg = dataclasses.replace(SMALL, speed_floor_mm_s=60.0, speed_ceiling_mm_s=ceiling)
        res = Planner(limits, cfg).solve(ring, (20.0, 20.0))
        assert_feasible(res, limits, (20.0, 20.0))
        tr = res.trajectory
        q[ceiling] = np.percentile(np.hypot(tr.vx, tr.vy)[10:-10], [10, 90])
        kl[ceiling] = res.kl
    assert q[0.0][1] > 100.0 and q[75.0][1] < 90.0, q
    assert q[75.0][0] > 45.0, q
    assert kl[75.0] < 1.05 * kl[0.0], kl


@pytest.mark.parametrize("floor, ceiling, match", [(0.0, -1.0, "speed_ceiling_mm_s: must be >= 0"),
                                                   (0.0, float("inf"), "speed_ceiling_mm_s: must be >= 0"),
                                                   (60.0, 50.0, "below the speed floor")])
def test_bad_speed_ceiling_is_named(floor: float, ceiling: float, match: str) -> None:
    with pytest.raises(LimitsError, match=match):
        dataclasses.replace(SMALL, speed_floor_mm_s=floor, speed_ceiling_mm_s=ceiling)


def _ring_crossing(res) -> tuple[float, float]:
    """(share of the plan's time within 5 mm of the thin ring, mean |cos| of the angle between
    the velocity and the ring's normal there: 2 / pi for every heading equally, 0 along it)."""
    tr = res.trajectory
    r = np.hypot(tr.x - 72, tr.y - 72)
    near = np.abs(r - 40) < 5
    v = np.hypot(tr.vx, tr.vy) + 1e-9
    cos = np.abs((tr.x - 72) * tr.vx + (tr.y - 72) * tr.vy) / (r * v)
    return float(near.mean()), float(cos[near].mean())


def test_the_heading_term_makes_the_plan_cross_the_target_instead_of_following_it() -> None:
    """On the thin ring the plain ergodic plan runs mostly along the ring (mean |cos| to its
    normal 0.37 on this short plan, 0.19 on the loop's 30 s ones); with `heading_weight` it
    crosses it more (0.51; every heading equally often gives 2 / pi = 0.64) and still spends
    about half its time on it (0.49 against 0.52)."""
    ring = _thin_ring()
    limits = Limits()
    got = {}
    for hw in (0.0, 1.0):
        res = Planner(limits, dataclasses.replace(SMALL, heading_weight=hw)).solve(ring, (20.0, 20.0))
        assert_feasible(res, limits, (20.0, 20.0))
        got[hw] = _ring_crossing(res)
    assert got[1.0][1] > 0.45 and got[1.0][1] > got[0.0][1] + 0.1, got
    assert got[1.0][0] > 0.4, got


def test_heading_coverage_of_a_path_matches_the_plan_and_histories_must_agree() -> None:
    """The velocity moments of a plan's own sub-samples and of its 0.1 s trajectory (finite
    differences) agree; a history without them (a planner without the term) is refused."""
    planner = Planner(Limits(), dataclasses.replace(SMALL, heading_weight=1.0))
    res = planner.solve(_thin_ring(), (20.0, 20.0))
    cov = planner.coverage(res.t, res.x, res.y)
    assert res.coverage.H is not None and cov.H is not None and cov.H.shape == (3, 20, 20)
    for k in range(3):
        assert np.corrcoef(cov.H[k].ravel(), res.coverage.H[k].ravel())[0, 1] > 0.98, k
    both = res.coverage + cov
    assert both.H is not None and both.duration_s == pytest.approx(2 * res.coverage.duration_s)
    plain = Planner(Limits(), SMALL)
    with pytest.raises(ValueError, match="different grids"):
        planner.solve(_thin_ring(), (20.0, 20.0), history=plain.empty_coverage())
    with pytest.raises(ValueError, match="different grids"):
        res.coverage + plain.empty_coverage()


@pytest.mark.parametrize("hw", [-1.0, float("nan"), float("inf")])
def test_bad_heading_weight_is_named(hw: float) -> None:
    with pytest.raises(LimitsError, match="heading_weight: must be >= 0"):
        dataclasses.replace(SMALL, heading_weight=hw)
