"""Polyline timing and the baselines: known answers, exact limits, equal path length, no teleports."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from opt.baselines import random_walk, raster, raster_polyline
from opt.errors import InfeasibleError, LimitsError
from opt.limits import Limits, check_path
from opt.timing import pieces, time_parameterize

LIM = Limits()


def assert_within_limits(tr, limits: Limits, tol: float = 1e-6) -> None:
    c = check_path(tr.t, tr.x, tr.y, limits)
    assert c["max_axis_speed"] <= limits.vmax_mm_s * (1 + tol)
    assert c["max_axis_acc"] <= limits.amax_mm_s2 * (1 + tol)
    assert c["out_of_bounds"] == 0
    # the reported velocities and accelerations too
    assert np.max(np.abs(np.r_[tr.vx, tr.vy])) <= limits.vmax_mm_s * (1 + tol)
    assert np.max(np.abs(np.r_[tr.ax, tr.ay])) <= limits.amax_mm_s2 * (1 + tol)


def test_straight_line_known_duration() -> None:
    # 100 mm along x from rest to rest: 0.24 s to reach 120 mm/s, 0.24 s to stop, cruise 71.2 mm
    pcs = pieces(np.array([[10.0, 20.0], [110.0, 20.0]]), LIM)
    assert sum(p[0] for p in pcs) == pytest.approx(100 / 120 + 120 / 500, rel=1e-12)
    # along a diagonal each axis runs at its own limit: sqrt(2) times faster along the path
    pcs = pieces(np.array([[0.0, 0.0], [100.0, 100.0]]), LIM)
    assert sum(p[0] for p in pcs) == pytest.approx(100 / 120 + 120 / 500, rel=1e-12)


def test_pieces_are_continuous_and_within_limits(rng: np.random.Generator) -> None:
    pts = np.cumsum(rng.normal(0, 5, (200, 2)), axis=0)
    pts = 5 + (pts - pts.min(0)) / np.ptp(pts, axis=0) * 130
    pcs = pieces(pts, LIM)
    for (d, p0, v0, a), (_, p1, v1, _) in itertools.pairwise(pcs):
        np.testing.assert_allclose(p0 + v0 * d + 0.5 * a * d * d, p1, atol=1e-8)
        np.testing.assert_allclose(v0 + a * d, v1, atol=1e-8)
        assert np.max(np.abs(a)) <= LIM.amax_mm_s2 * (1 + 1e-12)
        assert np.max(np.abs(v0)) <= LIM.vmax_mm_s * (1 + 1e-12)
    end = pcs[-1]
    np.testing.assert_allclose(end[1] + end[2] * end[0] + 0.5 * end[3] * end[0] ** 2, pts[-1], atol=1e-8)
    for dt in (0.1, 0.01):
        tr = time_parameterize(pts, LIM, dt)
        assert_within_limits(tr, LIM)
        assert tr.x[0] == pts[0, 0] and tr.vx[0] == 0.0
        assert tr.x[-1] == pytest.approx(pts[-1, 0]) and tr.vx[-1] == pytest.approx(0.0, abs=1e-9)


def test_square_corners_are_blended_inside_the_workspace() -> None:
    lim = Limits(workspace_mm=(0.0, 0.0, 50.0, 50.0))
    tr = time_parameterize(np.array([[0, 0], [50, 0], [50, 50], [0, 50], [0, 0.0]]), lim, 0.005)
    assert_within_limits(tr, lim)


@pytest.mark.parametrize("length", [150.0, 1000.0, 2500.0, 6000.0])
def test_random_walk_length_and_limits(length: float, rng: np.random.Generator) -> None:
    lim = Limits(100.0, 400.0, (20.0, 10.0, 120.0, 90.0))
    tr = random_walk(length, lim, (30.0, 80.0), rng)
    assert tr.path_mm == pytest.approx(length, rel=0.01)
    assert_within_limits(tr, lim)
    assert (tr.x[0], tr.y[0]) == (30.0, 80.0)
    # no teleport: consecutive samples within what the speed limit allows
    step = np.max(np.abs(np.diff(np.c_[tr.x, tr.y], axis=0)))
    assert step <= lim.vmax_mm_s * 0.1 * (1 + 1e-9)
    # random headings: different seeds, different walks; same seed, same walk
    tr2 = random_walk(length, lim, (30.0, 80.0), np.random.default_rng(5))
    tr3 = random_walk(length, lim, (30.0, 80.0), np.random.default_rng(5))
    np.testing.assert_array_equal(tr2.x, tr3.x)
    assert not np.array_equal(tr.x[: len(tr2)], tr2.x[: len(tr)])


@pytest.mark.parametrize("length", [100.0, 1900.0, 3600.0, 30000.0])
def test_raster_length_and_limits(length: float) -> None:
    tr = raster(length, LIM, (72.5, 72.5))
    assert tr.path_mm == pytest.approx(length, rel=0.01)
    assert_within_limits(tr, LIM)


def test_raster_covers_the_workspace_with_evenly_spaced_lanes() -> None:
    p = raster_polyline(1900.0, LIM, (72.5, 72.5))
    ys = np.unique(np.round(p[1:, 1], 9))
    gaps = np.diff(ys)
    np.testing.assert_allclose(gaps, gaps[0])
    assert ys[0] == pytest.approx(gaps[0] / 2) and ys[-1] == pytest.approx(145 - gaps[0] / 2)


def test_bad_requests_are_named() -> None:
    with pytest.raises(InfeasibleError, match="outside the workspace"):
        raster(100.0, LIM, (200.0, 10.0))
    with pytest.raises(InfeasibleError, match="path_mm"):
        random_walk(-5.0, LIM, (10.0, 10.0), np.random.default_rng(0))
    with pytest.raises(LimitsError, match="vmax"):
        Limits(0.0, 500.0)
    with pytest.raises(LimitsError, match="amax"):
        Limits(120.0, -1.0)
    with pytest.raises(LimitsError, match="workspace"):
        Limits(workspace_mm=(0.0, 0.0, 0.0, 10.0))
