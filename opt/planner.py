"""The ergodic trajectory planner: direct transcription in CasADi, solved by IPOPT.

Model: a double integrator per axis with piecewise-constant acceleration on ``control_intervals``
intervals (exact discretisation), optionally jerk-limited; hard bounds on position (the
workspace, at every output sample), per-axis speed and acceleration; the start state fixed, the
end state optionally at rest. Everything is scaled to O(1): positions by the workspace, speeds by
vmax, accelerations by amax.

Objective (measured choices in docs/planning.md): the sample-based KL measure with a Gaussian
kernel of the sensor's footprint scale on a grid of samples weighted by the target, plus a
Fourier ergodic term (K terms per axis) that keeps the coarse balance; both are evaluated in
numpy as separable matrix products with analytic gradients (`opt.objective`), IPOPT uses a
limited-memory Hessian and a fixed iteration budget, starting from a speed-modulated lawnmower
through the target's mass (or from a previous plan).

Build once (`Planner(limits, config)`), solve many times: the target, the start state (position
and velocity), the statistics of the path already run (`Coverage`) and a warm start are
arguments of `solve`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from opt.errors import InfeasibleError, LimitsError
from opt.grid import TargetGrid
from opt.limits import Limits
from opt.metrics import evaluate
from opt.objective import Objective, ObjectiveParams
from opt.trajectory import Trajectory

# Bounds are checked to 1e-6 (normalised: 0.15 um on the 145 mm token, 1e-6 of vmax). IPOPT
# relaxes bounds by 1e-8 and the exact re-integration with the accelerations clipped to the
# limit carries that along the horizon: up to 2e-7 on the planning notebook's 20 s plan of 50
# intervals, which a tolerance of 1e-7 turned into a brake-to-rest fallback. The start check
# (`Limits.check_velocity`, `Planner._can_stop_sampled`) accepts what this one does.
FEASIBILITY_TOL = 1e-6
SPEED_FLOOR_WEIGHT = 1.0  # of the speed floor's penalty against the ergodic objective


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the planner (the defaults are the benchmark's one configuration).

    horizon_s: duration of a plan (s).
    knots: output samples of the plan (the trajectory is sampled every horizon_s / knots s).
    control_intervals: intervals of constant acceleration (decision variables); must divide
        `knots`. Position bounds hold at every output sample.
    metric: "kl" (the KL measure plus `fourier_weight` times the Fourier metric) or
        "fourier" (the Fourier metric alone).
    kl_sigma_mm: standard deviation of the KL kernel (mm); its variance is kl_sigma_mm^2.
    kl_grid: KL samples per axis (a grid of cell centres over the workspace, weighted by the
        target's mass in each cell).
    fourier_terms: K, Fourier basis terms per axis.
    fourier_weight: weight of the Fourier metric (computed on the unit square) against the KL
        measure; 0 for the KL measure alone.
    points_per_interval: path points per control interval at which the measures are taken
        (2 on the standard problem, 150 intervals and 300 knots: the measures are taken at
        exactly the output samples the benchmark scores).
    max_iter: IPOPT iteration budget of a solve.
    obj_change_tol: stop early (converged) when the objective changes by less than this
        (relative) over `acceptable_iter` iterations.
    acceptable_iter: see obj_change_tol.
    lbfgs_memory: pairs kept by IPOPT's limited-memory Hessian.
    max_wall_s: hard wall-clock cap of one solve (s).
    end_at_rest: require zero velocity at the end of the plan.
    init_lanes: lanes of the initial lawnmower guess; 0 chooses from the reachable path length.
    init: the initial guess of a cold solve: "lawnmower" (speed-modulated lanes over the
        workspace), "tour" (a tour through points drawn from the target's mass, one per
        interval, so time follows mass and thin shapes are followed), or "auto" (chosen from the
        target's shape, `covers_workspace`: the lawnmower when the target has mass on nearly
        every cell of the workspace, the tour otherwise).
    starts: cold solves from the best `starts` guesses (the chosen one, the other, then
        lawnmowers of other lane counts), each with the full iteration budget; the lowest
        objective wins.
    replan_s: receding horizon in the loop: run only the first replan_s seconds of every plan,
        then replan from where it ended with the history (0: run whole plans).
    min_speed_mm_s: least mean speed of a plan over its horizon (mm/s; path length over
        horizon_s), a constraint of the solve; 0: none. An ergodic plan spends time where the
        target has mass by slowing down there or by coming back; a concentrated target makes
        the solve slow down (the loop's plans crawled at 9-54 mm/s on a tempered target,
        docs/science.md §10). This holds the mean only: a plan may still crawl over the mass
        and race elsewhere (docs/science.md §11), which `speed_floor_mm_s` does not allow. It
        is a goal of the solve, not a safety limit: a plan that misses it by the solver's
        tolerance is still run.
    speed_floor_mm_s: a soft floor on the speed at every knot (mm/s); 0: none. The objective
        gains SPEED_FLOOR_WEIGHT times the mean over the horizon's knots of
        max(0, 1 - |v|^2 / floor^2)^2 (1 for a plan at rest throughout). Where the mean-speed
        constraint lets a plan crawl over the target's mass and race elsewhere, this keeps it
        near the floor there too, so its samples are taken at the speed the floor names
        (the loop's entropy maps are evaluated at the model's `motion_scale_mm_s`). Turns,
        the start and the end at rest still dip below it.
    speed_ceiling_mm_s: a soft ceiling on the speed at every knot (mm/s); 0: none. The
        objective gains SPEED_FLOOR_WEIGHT times the mean over the knots of
        max(0, |v|^2 / ceiling^2 - 1)^2, so that with a floor the plan's samples are taken in a
        band of speeds (docs/science.md §17). Unlike the limits it is not a bound: a plan
        crosses it where the ergodic objective gains more than the penalty costs.
    heading_weight: weight of the heading-balance term (`opt.objective`; 0: none, the paper's
        objective): the target-weighted anisotropy of the directions of travel at each place,
        0 when the path there runs every way equally, 1 when along one axis only. A BioTac
        reads the direction it slides in, and an ergodic plan on a band-shaped target runs
        along the band, so it hardly ever crosses the edges it was sent to (docs/science.md
        §26). With the history, a plan balances the headings of the whole run.
    """

    horizon_s: float = 30.0
    knots: int = 300
    control_intervals: int = 150
    metric: Literal["kl", "fourier"] = "kl"
    kl_sigma_mm: float = 5.0
    kl_grid: int = 25
    fourier_terms: int = 20
    fourier_weight: float = 25.0
    points_per_interval: int = 2
    max_iter: int = 150
    obj_change_tol: float = 1e-5
    acceptable_iter: int = 8
    lbfgs_memory: int = 4
    max_wall_s: float = 30.0
    end_at_rest: bool = False
    init_lanes: int = 0
    init: Literal["lawnmower", "tour", "auto"] = "auto"
    starts: int = 1
    replan_s: float = 0.0
    min_speed_mm_s: float = 0.0
    speed_floor_mm_s: float = 0.0
    speed_ceiling_mm_s: float = 0.0
    heading_weight: float = 0.0

    def __post_init__(self) -> None:
        def pos(name: str, integer: bool = False) -> None:
            v = getattr(self, name)
            ok = isinstance(v, int) if integer else isinstance(v, int | float)
            if isinstance(v, bool) or not ok or not math.isfinite(v) or v <= 0:
                kind = "a positive integer" if integer else "a positive number"
                raise LimitsError(f"{name}: must be {kind}, got {v!r}")

        for name in ("horizon_s", "kl_sigma_mm", "max_wall_s"):
            pos(name)
        for name in ("knots", "control_intervals", "kl_grid", "fourier_terms",
                     "points_per_interval", "max_iter", "acceptable_iter", "lbfgs_memory"):
            pos(name, integer=True)
        if self.knots % self.control_intervals:
            raise LimitsError(
                f"knots ({self.knots}) must be a multiple of control_intervals ({self.control_intervals})"
            )
        if self.metric not in ("kl", "fourier"):
            raise LimitsError(f"metric: must be 'kl' or 'fourier', got {self.metric!r}")
        if not (math.isfinite(self.fourier_weight) and self.fourier_weight >= 0):
            raise LimitsError(f"fourier_weight: must be >= 0, got {self.fourier_weight!r}")
        if not (math.isfinite(self.heading_weight) and self.heading_weight >= 0):
            raise LimitsError(f"heading_weight: must be >= 0, got {self.heading_weight!r}")
        if self.init not in ("lawnmower", "tour", "auto"):
            raise LimitsError(f"init: must be 'lawnmower', 'tour' or 'auto', got {self.init!r}")
        if isinstance(self.starts, bool) or not isinstance(self.starts, int) or not 1 <= self.starts <= 4:
            raise LimitsError(f"starts: must be an integer in 1..4, got {self.starts!r}")
        if not (math.isfinite(self.replan_s) and 0 <= self.replan_s <= self.horizon_s):
            raise LimitsError(f"replan_s: must be in [0, horizon_s], got {self.replan_s!r}")
        if self.init_lanes < 0:
            raise LimitsError(f"init_lanes: must be >= 0, got {self.init_lanes!r}")
        if not (math.isfinite(self.min_speed_mm_s) and self.min_speed_mm_s >= 0):
            raise LimitsError(f"min_speed_mm_s: must be >= 0, got {self.min_speed_mm_s!r}")
        if not (math.isfinite(self.speed_floor_mm_s) and self.speed_floor_mm_s >= 0):
            raise LimitsError(f"speed_floor_mm_s: must be >= 0, got {self.speed_floor_mm_s!r}")
        if not (math.isfinite(self.speed_ceiling_mm_s) and self.speed_ceiling_mm_s >= 0):
            raise LimitsError(f"speed_ceiling_mm_s: must be >= 0, got {self.speed_ceiling_mm_s!r}")
        if 0 < self.speed_ceiling_mm_s < self.speed_floor_mm_s:
            raise LimitsError(f"speed_ceiling_mm_s: {self.speed_ceiling_mm_s:g} mm/s is below the "
                              f"speed floor ({self.speed_floor_mm_s:g} mm/s)")


@dataclass(frozen=True)
class Coverage:
    """Statistics of a path already run, on one planner's grids: its duration and time-averaged
    kernel values (KL grid) and Fourier coefficients, and with a heading term the kernel-weighted
    velocity moments (3, n, n; else None). Coverages add up (time-weighted)."""

    duration_s: float
    Q: np.ndarray
    C: np.ndarray
    H: np.ndarray | None = None

    def __add__(self, other: Coverage) -> Coverage:
        if (self.Q.shape != other.Q.shape or self.C.shape != other.C.shape
                or getattr(self.H, "shape", None) != getattr(other.H, "shape", None)):
            raise ValueError("coverages come from planners with different grids")
        total = self.duration_s + other.duration_s
        if total <= 0:
            return self
        a, b = self.duration_s / total, other.duration_s / total
        H = None if self.H is None or other.H is None else a * self.H + b * other.H
        return Coverage(total, a * self.Q + b * other.Q, a * self.C + b * other.C, H)


@dataclass(frozen=True)
class PlanResult:
    """One solve: status, the trajectory, metric values and solver statistics.

    status: IPOPT's return status ('fallback: ...' when no feasible iterate was usable).
    converged: IPOPT reported success or stopped on the objective-change criterion.
    trajectory: the plan sampled at the knots (t from 0, x, y, vx, vy, ax, ay).
    kl, erg: the planner's own measures of the plan with its history (normalised units).
    objective: the objective value.
    solve_s: wall-clock time of the solve (s); solve_cpu_s: process CPU time of it.
    iterations: IPOPT iterations.
    coverage: this plan's statistics (add it to the history for the next plan).
    """

    status: str
    converged: bool
    trajectory: Trajectory
    kl: float
    erg: float
    objective: float
    solve_s: float
    solve_cpu_s: float
    iterations: int
    coverage: Coverage
    z: np.ndarray = field(repr=False)
    lam_x: np.ndarray | None = field(default=None, repr=False)
    lam_g: np.ndarray | None = field(default=None, repr=False)

    @property
    def t(self) -> np.ndarray:
        return self.trajectory.t

    @property
    def x(self) -> np.ndarray:
        return self.trajectory.x

    @property
    def y(self) -> np.ndarray:
        return self.trajectory.y

    @property
    def vx(self) -> np.ndarray:
        return self.trajectory.vx

    @property
    def vy(self) -> np.ndarray:
        return self.trajectory.vy

    @property
    def ax(self) -> np.ndarray:
        return self.trajectory.ax

    @property
    def ay(self) -> np.ndarray:
        return self.trajectory.ay

    def evaluate(self, target: TargetGrid, workspace: Any = None) -> dict[str, Any]:
        """The benchmark figures of the plan (see `opt.metrics.evaluate`)."""
        tr = self.trajectory
        return evaluate(target, tr.t, tr.x, tr.y, workspace)


class Planner:
    """An ergodic planner built once for a horizon, limits and workspace; `solve` many times."""

    def __init__(self, limits: Limits | None = None, config: PlannerConfig | None = None) -> None:
        import casadi

        from opt._casadi import ObjectiveFunction

        ca: Any = casadi

        t_build = time.perf_counter()
        self.limits = limits or Limits()
        self.config = cfg = config or PlannerConfig()
        lim = self.limits
        x0, y0, x1, y1 = lim.workspace_mm
        self.W, self.H = x1 - x0, y1 - y0
        N = self.N = cfg.control_intervals
        self.dt = cfg.horizon_s / N
        self.r = cfg.knots // N
        dt = self.dt
        # a braking tail after the horizon: the plan must end in a state from which the gantry
        # can still stop inside the workspace (so the next plan always has a feasible start)
        self.n_tail = 0 if cfg.end_at_rest else math.ceil(lim.vmax_mm_s / (lim.amax_mm_s2 * dt) - 1e-9)
        NT = self.NT = N + self.n_tail
        Wv = np.array([self.W, self.H])
        cv = lim.vmax_mm_s * dt / Wv  # position change per unit (normalised) velocity
        ca2 = lim.amax_mm_s2 * dt * dt / (2 * Wv)
        cvv = lim.amax_mm_s2 * dt / lim.vmax_mm_s
        self._cv, self._ca2, self._cvv = cv, ca2, cvv
        if cfg.horizon_s * lim.vmax_mm_s < 1e-9:
            raise LimitsError("horizon too short")
        check_config(self.limits, cfg)

        X = ca.MX.sym("X", 2, NT + 1)
        V = ca.MX.sym("V", 2, NT + 1)
        A = ca.MX.sym("A", 2, NT)
        self._nz = 2 * (NT + 1) * 2 + 2 * NT
        cvd, ca2d = ca.DM(cv), ca.DM(ca2)
        dyn_x = X[:, 1:] - X[:, :-1] - ca.repmat(cvd, 1, NT) * V[:, :-1] - ca.repmat(ca2d, 1, NT) * A
        dyn_v = V[:, 1:] - V[:, :-1] - cvv * A
        g = [ca.vec(dyn_x), ca.vec(dyn_v)]
        lbg = [np.zeros(4 * NT)]
        ubg = [np.zeros(4 * NT)]
        # positions at the output samples inside each interval stay in the workspace
        for j in range(1, self.r):
            tau = j / self.r
            Pj = X[:, :-1] + tau * ca.repmat(cvd, 1, NT) * V[:, :-1] + tau * tau * ca.repmat(ca2d, 1, NT) * A
            g.append(ca.vec(Pj))
            lbg.append(np.zeros(2 * NT))
            ubg.append(np.ones(2 * NT))
        if lim.jmax_mm_s3 is not None and NT > 1:
            jn = lim.jmax_mm_s3 * dt / lim.amax_mm_s2
            g.append(ca.vec(A[:, 1:] - A[:, :-1]))
            lbg.append(-jn * np.ones(2 * (NT - 1)))
            ubg.append(jn * np.ones(2 * (NT - 1)))
        pens = []
        s2 = V[0, :N] ** 2 + V[1, :N] ** 2
        if cfg.speed_floor_mm_s > 0:
            # every knot's shortfall below the floor, relative to it, squared, averaged over the
            # horizon's knots: 1 for a plan at rest throughout, 0 for one at or above the floor
            r2 = (cfg.speed_floor_mm_s / lim.vmax_mm_s) ** 2
            pens.append(ca.sum2(ca.fmax(0, 1 - s2 / r2) ** 2) / N)
        if cfg.speed_ceiling_mm_s > 0:
            # the same for every knot's excess over the ceiling: 0 for a plan at or below it
            c2 = (cfg.speed_ceiling_mm_s / lim.vmax_mm_s) ** 2
            pens.append(ca.sum2(ca.fmax(0, s2 / c2 - 1) ** 2) / N)
        speed_pen = SPEED_FLOOR_WEIGHT * sum(pens[1:], pens[0]) if pens else None
        if cfg.min_speed_mm_s > 0:
            # path length over the horizon, the speed at the knots (normalised by vmax; the
            # 1e-6 keeps the gradient finite at rest) averaged over the N intervals
            sp = ca.sqrt(V[0, :N] ** 2 + V[1, :N] ** 2 + 1e-6)
            g.append(ca.sum2(sp) / N)
            lbg.append(np.array([cfg.min_speed_mm_s / lim.vmax_mm_s]))
            ubg.append(np.array([np.inf]))
        self._lbg = np.concatenate(lbg)
        self._ubg = np.concatenate(ubg)

        # path points for the measures: knots, then sub-samples of every interval
        P = cfg.points_per_interval
        Xp, Vp, Ap = X[:, : N + 1], V[:, :N], A[:, :N]
        pts = [Xp]
        for j in range(1, P):
            tau = j / P
            pts.append(Xp[:, :-1] + tau * ca.repmat(cvd, 1, N) * Vp + tau * tau * ca.repmat(ca2d, 1, N) * Ap)
        allpts = ca.horzcat(*pts)
        self._M = int(allpts.shape[1])
        # the points' velocities (normalised by vmax) in the same order, for the heading term
        vels = [V[:, : N + 1]] + [Vp + (j / P) * cvv * Ap for j in range(1, P)]
        allvel = ca.horzcat(*vels)
        w = np.ones(self._M)
        w[0] = w[N] = 0.5
        self._w = w / w.sum()
        kl_on = cfg.metric == "kl"
        self.objective = Objective(
            n_grid=cfg.kl_grid,
            K=cfg.fourier_terms,
            sigma_x=cfg.kl_sigma_mm / self.W,
            sigma_y=cfg.kl_sigma_mm / self.H,
            weights=self._w,
            kl_weight=1.0 if kl_on else 0.0,
            fourier_weight=cfg.fourier_weight if kl_on else 1000.0,
            heading_weight=cfg.heading_weight,
        )
        rows = [allpts[0, :].T, allpts[1, :].T]
        if self.objective.with_velocity:
            rows += [allvel[0, :].T, allvel[1, :].T]
        obj_in = ca.vertcat(*rows)
        self._fun = ObjectiveFunction("ergodic_objective", self.objective, int(obj_in.shape[0]))
        zsym = ca.vertcat(ca.vec(X), ca.vec(V), ca.vec(A))
        f = self._fun(obj_in)
        if speed_pen is not None:
            f = f + speed_pen
        # None without a floor or a ceiling: `_value` then adds nothing
        self._speed_pen_fn = None if speed_pen is None else ca.Function("speed_pen", [zsym], [speed_pen])
        self._points_fn = ca.Function("points", [zsym], [allpts])
        self._input_fn = ca.Function("objective_input", [zsym], [obj_in])
        nlp = {"x": zsym, "f": f, "g": ca.vertcat(*g)}
        self._recorder = _Recorder()
        base = {
            "hessian_approximation": "limited-memory",
            "limited_memory_max_history": cfg.lbfgs_memory,
            "max_iter": cfg.max_iter,
            "tol": 1e-8,
            "acceptable_tol": 1e10,
            "acceptable_dual_inf_tol": 1e10,
            "acceptable_compl_inf_tol": 1e-3,
            "acceptable_constr_viol_tol": 1e-9,
            "acceptable_obj_change_tol": cfg.obj_change_tol,
            "acceptable_iter": cfg.acceptable_iter,
            "max_wall_time": cfg.max_wall_s,
            "fixed_variable_treatment": "make_parameter",
            "print_level": 0,
            "sb": "yes",
        }
        common = {"print_time": False, "iteration_callback": self._recorder.callback(ca, self)}
        self._solver = ca.nlpsol("ergodic", "ipopt", nlp, {**common, "ipopt": base})
        warm = {**base, "warm_start_init_point": "yes", "mu_init": 1e-4,
                "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6}
        self._solver_warm = ca.nlpsol("ergodic_warm", "ipopt", nlp, {**common, "ipopt": warm})
        self.build_s = time.perf_counter() - t_build

    # ------------------------------------------------------------------ helpers
    def _to_norm(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x0, y0, _, _ = self.limits.workspace_mm
        return (np.asarray(x, float) - x0) / self.W, (np.asarray(y, float) - y0) / self.H

    def target_params(self, target: TargetGrid) -> tuple[np.ndarray, np.ndarray]:
        """The target's mass on the KL grid and its Fourier coefficients, both over the
        workspace (the reachable part of the target; cells are resampled by overlap)."""
        n = self.config.kl_grid
        ws = self.limits.workspace_mm
        P = _resample(target, ws, n, n)
        if not P.sum() > 0:
            from opt.errors import TargetError

            raise TargetError(f"target: no mass inside the workspace {ws}")
        P = P / P.sum()
        K = self.config.fourier_terms
        nf = max(4 * K, 100)
        F = _resample(target, ws, nf, nf)
        F = F / F.sum()
        c = (np.arange(nf) + 0.5) / nf
        cos = np.cos(np.pi * np.arange(K)[:, None] * c[None, :])
        phi_k = (cos @ F @ cos.T) / self.objective.hk
        return P, phi_k

    def coverage(self, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> Coverage:
        """The statistics of a path run at times t through (x, y) mm (linearly interpolated at
        the planner's point spacing)."""
        t = np.ravel(np.asarray(t, float))
        if t.size < 2 or t[-1] <= t[0]:
            return self.empty_coverage()
        step = self.dt / self.config.points_per_interval
        m = max(2, math.ceil((t[-1] - t[0]) / step) + 1)
        tu = np.linspace(t[0], t[-1], m)
        xu, yu = np.interp(tu, t, x), np.interp(tu, t, y)
        px, py = self._to_norm(xu, yu)
        w = np.ones(m)
        w[0] = w[-1] = 0.5
        w /= w.sum()
        H = None
        if self.objective.with_velocity:
            vmax = self.limits.vmax_mm_s
            H = self.objective.heading_stats(px, py, np.gradient(xu, tu) / vmax,
                                             np.gradient(yu, tu) / vmax, w)
        return Coverage(float(t[-1] - t[0]), self.objective.kernel_stats(px, py, w),
                        self.objective.fourier_stats(px, py, w), H)

    def empty_coverage(self) -> Coverage:
        n, K = self.config.kl_grid, self.config.fourier_terms
        H = np.zeros((3, n, n)) if self.objective.with_velocity else None
        return Coverage(0.0, np.zeros((n, n)), np.zeros((K, K)), H)

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        target: TargetGrid,
        start: tuple[float, float],
        start_velocity: tuple[float, float] = (0.0, 0.0),
        history: Coverage | None = None,
        warm: PlanResult | None = None,
        lanes_axis: str = "x",
    ) -> PlanResult:
        """Plan one horizon from `start` (mm) moving at `start_velocity` (mm/s), continuing the
        coverage `history`, optionally warm-started from a previous plan of this planner.
        `lanes_axis` is the direction of the lawnmower guesses' lanes ("x" or "y")."""
        if lanes_axis not in ("x", "y"):
            raise LimitsError(f"lanes_axis: must be 'x' or 'y', got {lanes_axis!r}")
        lim, cfg, N = self.limits, self.config, self.NT
        sx, sy = float(start[0]), float(start[1])
        lim.check_start(sx, sy)
        vx0, vy0 = float(start_velocity[0]), float(start_velocity[1])
        lim.check_velocity(vx0, vy0)
        self._check_can_stop(sx, sy, vx0, vy0)
        P, phi_k = self.target_params(target)
        hist = history if history is not None else self.empty_coverage()
        if (hist.Q.shape != (cfg.kl_grid, cfg.kl_grid) or hist.C.shape != (cfg.fourier_terms,) * 2
                or (hist.H is None) == self.objective.with_velocity):
            raise ValueError("history: coverage from a planner with different grids")
        rho = hist.duration_s / (hist.duration_s + cfg.horizon_s)
        self.objective.params = ObjectiveParams(P, phi_k, hist.Q, hist.C, rho, hist.H)

        nx0, ny0 = self._to_norm(np.array(sx), np.array(sy))
        lbX = np.zeros((2, N + 1))
        ubX = np.ones((2, N + 1))
        lbX[:, 0] = ubX[:, 0] = np.clip([nx0, ny0], 0.0, 1.0)
        lbV = -np.ones((2, N + 1))
        ubV = np.ones((2, N + 1))
        lbV[:, 0] = ubV[:, 0] = np.clip(np.array([vx0, vy0]) / lim.vmax_mm_s, -1.0, 1.0)
        lbV[:, -1] = ubV[:, -1] = 0.0  # at rest at the end of the plan or of its braking tail
        lbA = -np.ones((2, N))
        ubA = np.ones((2, N))
        lbx = np.concatenate([lbX.ravel("F"), lbV.ravel("F"), lbA.ravel("F")])
        ubx = np.concatenate([ubX.ravel("F"), ubV.ravel("F"), ubA.ravel("F")])
        self._bounds = (lbx, ubx)

        args: dict[str, Any] = {"lbx": lbx, "ubx": ubx, "lbg": self._lbg, "ubg": self._ubg}
        w0, c0 = time.perf_counter(), time.process_time()
        if warm is not None and warm.z.size == self._nz:
            solver = self._solver_warm
            args["x0"] = np.clip(warm.z, lbx, ubx)
            if warm.lam_x is not None and warm.lam_g is not None:
                args["lam_x0"] = warm.lam_x
                args["lam_g0"] = warm.lam_g
            guesses = [args["x0"]]
        else:
            solver = self._solver
            guesses = [np.clip(g, lbx, ubx) for g in
                       self.initial_guesses(target, P, (float(nx0), float(ny0)), (vx0, vy0),
                                            lanes_axis)]
        best: tuple[Any, ...] | None = None
        iters = 0
        for x0 in guesses:
            args["x0"] = x0
            self._recorder.reset(self)
            sol = solver(**args)
            stats = solver.stats()
            st = str(stats.get("return_status", "unknown"))
            iters += int(stats.get("iter_count", 0))
            z = np.asarray(sol["x"]).ravel()
            lx: np.ndarray | None = np.asarray(sol["lam_x"]).ravel()
            lg: np.ndarray | None = np.asarray(sol["lam_g"]).ravel()
            conv = st in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
            if not self._feasible(z):
                rb = self._recorder.best
                if rb is not None and self._feasible(rb):
                    z, st, conv = rb, f"{st} (best feasible iterate)", False
                else:
                    z = self._brake_guess(float(nx0), float(ny0), vx0 / lim.vmax_mm_s, vy0 / lim.vmax_mm_s)
                    st, conv = f"fallback: {st}", False
                lx = lg = None
            f = self._value(z) if not st.startswith("fallback") else math.inf
            if best is None or f < best[0]:
                best = (f, z, st, conv, lx, lg)
        assert best is not None
        _, z, status, converged, lam_x, lam_g = best
        solve_s, solve_cpu_s = time.perf_counter() - w0, time.process_time() - c0
        traj = self._trajectory(z, sx, sy, vx0, vy0)
        pts = np.asarray(self._points_fn(z))
        zin = np.asarray(self._input_fn(z)).ravel()
        kl, erg = self.objective.terms(zin)
        objective = self._value(z)
        H = None
        if self.objective.with_velocity:
            M = self._M
            H = self.objective.heading_stats(zin[:M], zin[M: 2 * M], zin[2 * M: 3 * M],
                                             zin[3 * M:], self._w)
        cov = Coverage(cfg.horizon_s, self.objective.kernel_stats(pts[0], pts[1], self._w),
                       self.objective.fourier_stats(pts[0], pts[1], self._w), H)
        return PlanResult(status, converged, traj, kl, erg, objective, solve_s, solve_cpu_s, iters,
                          cov, z, lam_x, lam_g)

    # ------------------------------------------------------------------ internals
    def _check_can_stop(self, x: float, y: float, vx: float, vy: float) -> None:
        """Raise InfeasibleError when no plan of this planner can start from the state: the
        gantry cannot come to rest with every output sample inside the workspace.

        The continuous test (v^2 / 2a within the room ahead) is sufficient; when it fails the
        discrete model decides (`_can_stop_sampled`), because that is what a plan's braking
        tail guarantees: its positions are bounded at the output samples, so a plan may end
        in a state whose continuous stopping distance exceeds the room by what the tail's
        reversal between two samples gains (the planning notebook's replanning chain)."""
        x0, y0, x1, y1 = self.limits.workspace_mm
        a = self.limits.amax_mm_s2
        nx0, ny0 = self._to_norm(np.array(x), np.array(y))
        vmax = self.limits.vmax_mm_s
        for p, v, lo, hi, axis, pn in ((x, vx, x0, x1, 0, nx0), (y, vy, y0, y1, 1, ny0)):
            room = (hi - p) if v > 0 else (p - lo)
            if v * v / (2 * a) <= room + 1e-9:
                continue
            if self._can_stop_sampled(float(pn), v / vmax, axis):
                continue
            raise InfeasibleError(
                f"start: moving at {v:g} mm/s in {'xy'[axis]}, the gantry cannot stop within the "
                f"workspace ({v * v / (2 * a):.2f} mm needed, {room:.2f} mm left)"
            )

    def _can_stop_sampled(self, p: float, v: float, axis: int, tol: float = FEASIBILITY_TOL) -> bool:
        """Whether the planner's own model (piecewise-constant acceleration on its intervals,
        |v| <= 1 at the knots, positions in [0, 1] at the output samples, the jerk limit) can
        bring one axis from (p, v) (normalised) to rest: a small LP over the intervals a full
        brake needs and a few more (then holding at rest keeps any plan feasible)."""
        from scipy.optimize import linprog

        lim = self.limits
        n = math.ceil(lim.vmax_mm_s / (lim.amax_mm_s2 * self.dt) - 1e-9) + 3
        if lim.jmax_mm_s3 is not None:
            n += 2 * math.ceil(lim.amax_mm_s2 / (lim.jmax_mm_s3 * self.dt))
        n = min(self.NT, n)
        cv, ca2, cvv = float(self._cv[axis]), float(self._ca2[axis]), self._cvv
        L = np.tril(np.ones((n + 1, n)), -1)  # L[k, i] = 1 for i < k: sums of the first k terms
        Va, V0 = cvv * L, np.full(n + 1, v)  # v_k = v + cvv * sum_{i<k} a_i
        # x_k = p + cv * sum_{i<k} v_i + ca2 * sum_{i<k} a_i
        Xa = cv * (L @ Va[:-1]) + ca2 * L
        X0 = p + cv * (L @ V0[:-1])
        rows, offs = [Xa[1:]], [X0[1:]]
        for j in range(1, self.r):
            tau = j / self.r
            rows.append(Xa[:-1] + tau * cv * Va[:-1] + tau * tau * ca2 * np.eye(n))
            offs.append(X0[:-1] + tau * cv * V0[:-1])
        Pa, P0 = np.vstack(rows), np.concatenate(offs)
        A_ub = [Pa, -Pa, Va[1:-1], -Va[1:-1]]
        b_ub = [1 + tol - P0, P0 + tol, 1 + tol - V0[1:-1], 1 + tol + V0[1:-1]]
        if self.limits.jmax_mm_s3 is not None and n > 1:
            jn = self.limits.jmax_mm_s3 * self.dt / self.limits.amax_mm_s2
            D = np.diff(np.eye(n), axis=0)
            A_ub += [D, -D]
            b_ub += [np.full(n - 1, jn + tol), np.full(n - 1, jn + tol)]
        res = linprog(np.zeros(n), A_ub=np.vstack(A_ub), b_ub=np.concatenate(b_ub),
                      A_eq=Va[-1:], b_eq=-V0[-1:], bounds=[(-1.0, 1.0)] * n, method="highs")
        return bool(res.status == 0)

    def _split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        N = self.NT
        X = z[: 2 * (N + 1)].reshape(N + 1, 2).T
        V = z[2 * (N + 1): 4 * (N + 1)].reshape(N + 1, 2).T
        A = z[4 * (N + 1):].reshape(N, 2).T
        return X, V, A

    def _integrate(self, z: np.ndarray, nx0: float, ny0: float, nvx: float, nvy: float) -> np.ndarray:
        """Exact re-integration from the start state with the (clipped) accelerations."""
        N = self.NT
        A = np.clip(self._split(z)[2], -1.0, 1.0)
        Xn = np.empty((2, N + 1))
        Vn = np.empty((2, N + 1))
        Xn[:, 0] = (nx0, ny0)
        Vn[:, 0] = (nvx, nvy)
        for k in range(N):
            Xn[:, k + 1] = Xn[:, k] + self._cv * Vn[:, k] + self._ca2 * A[:, k]
            Vn[:, k + 1] = Vn[:, k] + self._cvv * A[:, k]
        return np.concatenate([Xn.T.ravel(), Vn.T.ravel(), A.T.ravel()])

    def _feasible(self, z: np.ndarray, tol: float = FEASIBILITY_TOL) -> bool:
        """Whether z, re-integrated from its start with the accelerations clipped to the limit,
        keeps every bound to `tol` (normalised units)."""
        lbx, ubx = self._bounds
        X, V, _ = self._split(z)
        zi = self._integrate(z, X[0, 0], X[1, 0], V[0, 0], V[1, 0])
        Xi, Vi, Ai = self._split(zi)
        if np.max(np.abs(Xi - X)) > 1e-6 or np.max(np.abs(Vi - V)) > 1e-6:
            return False
        if np.any(np.abs(Vi) > 1 + tol):
            return False
        if np.any(Xi < -tol) or np.any(Xi > 1 + tol):
            return False
        for j in range(1, self.r):
            tau = j / self.r
            Pj = Xi[:, :-1] + tau * self._cv[:, None] * Vi[:, :-1] + tau * tau * self._ca2[:, None] * Ai
            if np.any(Pj < -tol) or np.any(Pj > 1 + tol):
                return False
        if np.any(np.abs(Vi[:, -1]) > 1e-6):
            return False
        if self.limits.jmax_mm_s3 is not None and self.NT > 1:
            jn = self.limits.jmax_mm_s3 * self.dt / self.limits.amax_mm_s2
            if np.any(np.abs(np.diff(Ai, axis=1)) > jn + tol):
                return False
        return bool(np.all(zi >= lbx - tol) and np.all(zi <= ubx + tol))

    def _trajectory(self, z: np.ndarray, sx: float, sy: float, vx0: float, vy0: float) -> Trajectory:
        lim, cfg = self.limits, self.config
        nx0, ny0 = self._to_norm(np.array(sx), np.array(sy))
        zi = self._integrate(z, float(nx0), float(ny0), vx0 / lim.vmax_mm_s, vy0 / lim.vmax_mm_s)
        X, V, A = self._split(zi)
        x0, y0, x1, y1 = lim.workspace_mm
        scale = np.array([[self.W], [self.H]])
        off = np.array([[x0], [y0]])
        Xm = X * scale + off
        Vm = V * lim.vmax_mm_s
        Am = A * lim.amax_mm_s2
        t = np.arange(cfg.knots + 1) * (cfg.horizon_s / cfg.knots)
        k = np.minimum(np.arange(cfg.knots + 1) // self.r, self.N - 1)
        tau = (t - k * self.dt)[None, :]
        pos = Xm[:, k] + Vm[:, k] * tau + 0.5 * Am[:, k] * tau**2
        vel = Vm[:, k] + Am[:, k] * tau
        pos[0] = np.clip(pos[0], x0, x1)
        pos[1] = np.clip(pos[1], y0, y1)
        acc = Am[:, k]
        return Trajectory(t, pos[0], pos[1], vel[0], vel[1], acc[0], acc[1])

    def _brake_guess(self, nx0: float, ny0: float, nvx: float, nvy: float) -> np.ndarray:
        """Brake each axis to rest at full deceleration, then hold: always feasible when the
        start can stop inside the workspace (checked before solving)."""
        N = self.NT
        A = np.zeros((2, N))
        v = np.array([nvx, nvy], float)
        for k in range(N):
            a = np.clip(-v / self._cvv, -1.0, 1.0)
            A[:, k] = a
            v = v + self._cvv * a
        z = np.concatenate([np.zeros(4 * (N + 1)), A.T.ravel()])
        return self._integrate(z, nx0, ny0, nvx, nvy)

    def _value(self, z: np.ndarray) -> float:
        pen = float(self._speed_pen_fn(z)) if self._speed_pen_fn is not None else 0.0
        return self.objective.value(np.asarray(self._input_fn(z)).ravel()) + pen

    def initial_guesses(self, target: TargetGrid, P: np.ndarray, start: tuple[float, float],
                        v0: tuple[float, float], lanes_axis: str = "x") -> list[np.ndarray]:
        """The cold starts of a solve, best first (config `init`, `starts`); the lawnmowers'
        lanes run along `lanes_axis`."""
        cfg = self.config
        mower = self.initial_guess(P, start, v0, axis=lanes_axis)
        if cfg.starts == 1 and (cfg.init == "lawnmower" or (cfg.init == "auto" and covers_workspace(P))):
            return [mower]
        nf = 2 * cfg.kl_grid
        F = _resample(target, self.limits.workspace_mm, nf, nf)
        tour = self.tour_guess(F / F.sum(), start, v0)
        cands = [mower, tour]
        if cfg.init == "tour" or (cfg.init == "auto" and not covers_workspace(P)):
            cands = [tour, mower]
        if cfg.starts > 2:
            base = cfg.init_lanes or self._lanes(lanes_axis)
            for n in (max(2, round(base * 0.7)), round(base * 1.4)):
                cands.append(self.initial_guess(P, start, v0, lanes=n, axis=lanes_axis))
        return cands[: cfg.starts]

    def _lanes(self, axis: str = "x") -> int:
        """Lanes of a lawnmower along `axis` that the horizon can run at about half the speed limit."""
        cfg, lim = self.config, self.limits
        length = self.W if axis == "x" else self.H
        return int(np.clip(round(0.55 * lim.vmax_mm_s * cfg.horizon_s / length), 2, 60))

    def tour_guess(self, F: np.ndarray, start: tuple[float, float], v0: tuple[float, float]) -> np.ndarray:
        """A tour through one point per control interval drawn from the target mass F (an
        (n, n) grid over the workspace, rows y): systematic sampling along a serpentine scan of
        the cells (spread inside a cell by a low-discrepancy offset), ordered by nearest
        neighbours from the start and improved by 2-opt, then timed so every point gets the
        same time unless the speed limit needs more (normalised units)."""
        N, n = self.N, F.shape[0]
        rows = np.arange(n)[:, None] * n + np.arange(n)[None, :]
        rows[1::2] = rows[1::2, ::-1]
        order = rows.ravel()
        cum = np.cumsum(F.ravel()[order])
        u = (np.arange(N) + 0.5) / N * cum[-1]
        idx = order[np.minimum(np.searchsorted(cum, u), order.size - 1)]
        i, j = np.divmod(idx, n)
        k = np.arange(N)
        ox, oy = (0.5 + k * 0.7548776662) % 1.0, (0.5 + k * 0.5698402910) % 1.0
        pts = np.column_stack([(j + ox) / n, (i + oy) / n])
        scale = np.array([self.W, self.H])
        # nearest-neighbour order from the start, then 2-opt (open path)
        left = list(range(N))
        cur = np.array(start, float)
        seq = []
        for _ in range(N):
            d = np.hypot(*((pts[left] - cur) * scale).T)
            m = left.pop(int(np.argmin(d)))
            seq.append(m)
            cur = pts[m]
        path = np.vstack([np.array(start, float)[None, :], pts[seq]])
        pm = path * scale
        for _ in range(4 * N):
            a, b = pm[:-1], pm[1:]
            dab = np.hypot(*(a - b).T)
            dac = np.hypot(a[:, None, 0] - a[None, :, 0], a[:, None, 1] - a[None, :, 1])
            dbd = np.hypot(b[:, None, 0] - b[None, :, 0], b[:, None, 1] - b[None, :, 1])
            gain = dab[:, None] + dab[None, :] - dac - dbd
            gain = np.triu(gain, 1)
            # reversing the tail (an open end) is a move too
            tail = dab - np.hypot(*(a - pm[-1]).T)
            gi = np.unravel_index(int(np.argmax(gain)), gain.shape)
            ti = int(np.argmax(tail))
            if max(gain[gi], tail[ti]) <= 1e-9:
                break
            if gain[gi] >= tail[ti]:
                p, q = int(gi[0]), int(gi[1])
                pm[p + 1: q + 1] = pm[p + 1: q + 1][::-1].copy()
            else:
                pm[ti + 1:] = pm[ti + 1:][::-1].copy()
        path = pm / scale
        seg = np.hypot(*np.diff(pm, axis=0).T)
        vmax = 0.8 * self.limits.vmax_mm_s
        T = self.config.horizon_s
        travel = seg / vmax
        lo, hi = 0.0, T
        for _ in range(60):
            c = 0.5 * (lo + hi)
            if np.sum(np.maximum(travel, c)) > T:
                hi = c
            else:
                lo = c
        tt = np.concatenate([[0.0], np.cumsum(np.maximum(travel, lo))])
        return self._guess_from_path(path, tt, v0)

    def _guess_from_path(self, path: np.ndarray, tt: np.ndarray, v0: tuple[float, float]) -> np.ndarray:
        lim, N = self.limits, self.N
        tk = np.arange(self.NT + 1) * self.dt
        X = np.vstack([np.interp(tk, tt, path[:, 0]), np.interp(tk, tt, path[:, 1])])
        Vn = np.gradient(X, self.dt, axis=1) * np.array([[self.W], [self.H]]) / lim.vmax_mm_s
        Vn[:, 0] = np.array(v0) / lim.vmax_mm_s
        Vn[:, N + 1:] = 0.0
        X[:, N + 1:] = X[:, N: N + 1]
        An = np.diff(Vn, axis=1) / self._cvv
        return np.concatenate([X.T.ravel(), np.clip(Vn, -1, 1).T.ravel(), np.clip(An, -1, 1).T.ravel()])

    def initial_guess(self, P: np.ndarray, start: tuple[float, float], v0: tuple[float, float],
                      lanes: int = 0, axis: str = "x") -> np.ndarray:
        """A lawnmower through the workspace, entered from the start, whose speed is modulated
        so that the time spent near each point follows the target mass P (normalised units);
        its lanes run along `axis`."""
        cfg, lim = self.config, self.limits
        n = P.shape[0]
        lanes = lanes or cfg.init_lanes or self._lanes(axis)
        h = 1.0 / lanes
        # built with lanes along the first coordinate, (along, across) = (x, y) or (y, x)
        along, across = (start[0], start[1]) if axis == "x" else (start[1], start[0])
        pts = [np.array([along, across], float)]
        corner = 0.5 * h if across <= 0.5 else 1.0 - 0.5 * h
        first_low = along <= 0.5
        cs = (np.arange(lanes) + 0.5) * h
        if corner > 0.5:
            cs = cs[::-1]
        us = np.linspace(0.02, 0.98, 100)
        for j, cv in enumerate(cs):
            uu = us if (j % 2 == 0) == first_low else us[::-1]
            pts.append(np.column_stack([uu, np.full_like(uu, cv)]))
        path = np.vstack([pts[0][None, :], *pts[1:]])
        if axis == "y":
            path = path[:, ::-1].copy()
        seg = np.hypot(*np.diff(path, axis=0).T)
        i = np.clip((path[:, 1] * n).astype(int), 0, n - 1)
        j = np.clip((path[:, 0] * n).astype(int), 0, n - 1)
        dens = P[i, j] / P.mean()
        dens = 0.5 * (dens[1:] + dens[:-1]) + 1e-6
        vmax_n = 0.8 * lim.vmax_mm_s * np.hypot(1.0 / self.W, 1.0 / self.H) / math.sqrt(2.0)

        def duration(c: float) -> float:
            return float(np.sum(seg / np.minimum(vmax_n, c / dens)))

        lo, hi = 1e-9, 1e9
        for _ in range(100):
            c = math.sqrt(lo * hi)
            if duration(c) > cfg.horizon_s:
                lo = c
            else:
                hi = c
        tt = np.concatenate([[0.0], np.cumsum(seg / np.minimum(vmax_n, c / dens))])
        return self._guess_from_path(path, tt, v0)


def check_config(limits: Limits, config: PlannerConfig) -> None:
    """Raise LimitsError when the settings ask for what the limits cannot give."""
    if config.min_speed_mm_s > 0.8 * limits.vmax_mm_s:
        raise LimitsError(f"min_speed_mm_s: {config.min_speed_mm_s:g} mm/s is more than 0.8 x the "
                          f"speed limit ({limits.vmax_mm_s:g} mm/s per axis): the lanes' turns "
                          "leave no plan that fast")
    if config.speed_floor_mm_s > limits.vmax_mm_s:
        raise LimitsError(f"speed_floor_mm_s: {config.speed_floor_mm_s:g} mm/s is above the speed "
                          f"limit ({limits.vmax_mm_s:g} mm/s per axis)")


AUTO_FLOOR = 0.2  # a cell "has mass" at >= this fraction of the mean cell mass
AUTO_COVER = 0.95  # the lawnmower is the guess when at least this share of the cells has mass


def covers_workspace(P: np.ndarray) -> bool:
    """The rule of `init = "auto"`: True (start from the lawnmower) when the target has mass
    (at least AUTO_FLOOR of the mean) on at least AUTO_COVER of the cells of its grid P, i.e.
    everywhere the lawnmower goes; False (start from the tour) when parts of the workspace are
    (almost) empty: thin shapes, spots, a map that covers only part of the workspace."""
    P = np.asarray(P, float)
    return bool(np.mean(P >= AUTO_FLOOR * P.mean()) >= AUTO_COVER)


class _Recorder:
    """Keeps the best (lowest objective) feasible iterate of a solve."""

    def __init__(self) -> None:
        self.best: np.ndarray | None = None
        self.best_f = math.inf
        self._cb: Any = None

    def reset(self, planner: Planner) -> None:
        self.best, self.best_f = None, math.inf

    def callback(self, ca: Any, planner: Planner) -> Any:
        rec = self
        nz = planner._nz
        ng = planner._lbg.size

        class _Iter(ca.Callback):
            def __init__(self) -> None:
                ca.Callback.__init__(self)
                self.construct("ergodic_iterations", {})

            def get_n_in(self) -> int:
                return ca.nlpsol_n_out()

            def get_n_out(self) -> int:
                return 1

            def get_name_in(self, i: int) -> str:
                return ca.nlpsol_out(i)

            def get_name_out(self, i: int) -> str:
                return "ret"

            def get_sparsity_in(self, i: int) -> Any:
                name = ca.nlpsol_out(i)
                if name in ("f",):
                    return ca.Sparsity.dense(1, 1)
                if name in ("x", "lam_x"):
                    return ca.Sparsity.dense(nz, 1)
                if name in ("g", "lam_g"):
                    return ca.Sparsity.dense(ng, 1)
                return ca.Sparsity(0, 0)

            def eval(self, arg: list[Any]) -> list[Any]:
                names = [ca.nlpsol_out(i) for i in range(ca.nlpsol_n_out())]
                d = dict(zip(names, arg, strict=True))
                f = float(d["f"])
                g = np.asarray(d["g"]).ravel()
                viol = max(float(np.max(planner._lbg - g, initial=0.0)), float(np.max(g - planner._ubg, initial=0.0)))
                if viol < 1e-9 and f < rec.best_f:
                    rec.best_f = f
                    rec.best = np.asarray(d["x"]).ravel().copy()
                return [0]

        self._cb = _Iter()
        return self._cb


def _overlap(edges_src: np.ndarray, lo: float, hi: float, n: int) -> np.ndarray:
    """Overlap lengths (n, len(edges_src) - 1) between n equal cells on [lo, hi] and the source
    cells with the given edges."""
    dst = np.linspace(lo, hi, n + 1)
    a = np.maximum(dst[:-1, None], edges_src[None, :-1])
    b = np.minimum(dst[1:, None], edges_src[None, 1:])
    return np.maximum(b - a, 0.0)


def _resample(target: TargetGrid, rect: tuple[float, float, float, float], nx: int, ny: int) -> np.ndarray:
    """The target's mass on an ny x nx grid over rect (piecewise-constant density, by overlap)."""
    ex0, ey0, ex1, ey1 = target.extent
    tny, tnx = target.shape
    ox = _overlap(np.linspace(ex0, ex1, tnx + 1), rect[0], rect[2], nx)
    oy = _overlap(np.linspace(ey0, ey1, tny + 1), rect[1], rect[3], ny)
    dens = target.values / (((ex1 - ex0) / tnx) * ((ey1 - ey0) / tny))
    return oy @ dens @ ox.T
