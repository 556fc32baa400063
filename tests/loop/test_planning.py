"""The loop's own planner settings (docs/science.md §12): the speed floor and the fine KL measure."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from hapctl.loop.run import RunConfig
from opt.grid import TargetGrid
from opt.limits import Limits
from opt.planner import Planner, PlannerConfig

# the loop's planning, shortened: 10 s episodes ending at rest, the loop's measure settings on top
SHORT = PlannerConfig(horizon_s=10.0, knots=100, control_intervals=50, fourier_terms=12, max_iter=40,
                      end_at_rest=True)


def _gaps(planner_settings: PlannerConfig, episodes: int = 4) -> tuple[float, float]:
    """Episodes planned with their history on a 40 mm square of mass: the share of the square's
    1 mm cells farther than 2 mm and farther than 3 mm from every sample of the path."""
    g = TargetGrid(np.ones((50, 50)))
    X, Y = np.meshgrid(*g.centres())
    square = (np.abs(X - 90) < 20) & (np.abs(Y - 60) < 20)
    target = TargetGrid(0.02 + square.astype(float))
    cells = np.stack(np.meshgrid(np.arange(70.5, 110, 1.0), np.arange(40.5, 80, 1.0)), -1).reshape(-1, 2)
    planner = Planner(Limits(), planner_settings)
    history, start, points = planner.empty_coverage(), (20.0, 20.0), []
    for _ in range(episodes):
        res = planner.solve(target, start, history=history)
        history = history + res.coverage
        tr = res.trajectory
        points.append(np.c_[tr.x, tr.y])
        start = (float(tr.x[-1]), float(tr.y[-1]))
    d, _ = cKDTree(np.concatenate(points)).query(cells)
    return float(np.mean(d > 2.0)), float(np.mean(d > 3.0))


def test_the_loops_fine_measure_fills_the_gaps_the_5mm_measure_leaves() -> None:
    """The loop's KL measure (a kernel of one electrode's receptive field on the entropy map's
    grid) asks for coverage at the scale a sample informs the model; the planner's own 5 mm
    measure is met by lanes about 10 mm apart and leaves the strips between them unvisited. Four
    10 s episodes with their history, the loop's speed floor in both: 0.044 of the square lies
    farther than 3 mm from the path with the 5 mm measure, 0.004 with the loop's (farther than
    2 mm: 0.165 and 0.095)."""
    loop = RunConfig().planner
    assert (loop.kl_sigma_mm, loop.kl_grid, loop.speed_floor_mm_s) == (2.5, 50, 60.0)
    measures = {"loop": (loop.kl_sigma_mm, loop.kl_grid), "5 mm": (5.0, 25)}
    gaps = {name: _gaps(dataclasses.replace(SHORT, speed_floor_mm_s=loop.speed_floor_mm_s,
                                            kl_sigma_mm=sigma, kl_grid=grid))
            for name, (sigma, grid) in measures.items()}
    (near_loop, far_loop), (near_5, far_5) = gaps["loop"], gaps["5 mm"]
    assert far_loop < 0.5 * far_5 and far_5 > 0.02, gaps
    assert near_loop < 0.8 * near_5, gaps
