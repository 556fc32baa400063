"""A self-contained kinematic simulation of the streams that alignment consumes.

Not the PyBullet simulator: a carriage that follows a planned path under its speed and
acceleration limits, and the records the rig would produce while it moves:

- the plan: a smooth random path through random waypoints, time-parameterised so that every
  axis stays within `vmax_mm_s` and `amax_mm_s2` (or any tabulated path given by the caller);
- jog commands: the plan sampled every `segment_s`, each segment sent `command_lead_s` ahead of
  its start, as a streaming GRBL driver does; the machine executes the plan with a slowly varying
  timing error (smooth, zero mean: the driver's due times are right on average, see
  docs/alignment.md);
- status reports at `status_rate_hz`: the machine position (step-quantised) at the sample time,
  received `status_lag_s` later with jitter (with the time of the `?` that asked for it when
  `status_query_lead_s` is set, and delayed further by a starved host: `status_stall_prob`); the
  machine frame is offset from the scene frame by a small calibration error;
- tag positions at `camera_rate_hz`: the carriage position at mid-exposure plus white noise,
  arriving `camera_latency_s` after exposure with jitter, a fraction `camera_drop` of frames lost;
  stamped with the exposure time on a camera clock when `camera_clock_offset_s` is set (else
  without a stamp), and delayed further by a starved host (`camera_stall_prob`);
- BioTac frames at `tactile_rate_hz` of the device's own clock, which runs with `tactile_offset_s`
  and `tactile_drift_ppm` against host time; receive delays are a floor plus an exponential tail
  plus occasional USB stalls that deliver a burst; a few frames are lost to bad CRCs (the next
  frame says so in `crc_dropped`) and a few readings glitch by ~150 counts.

Ground truth (`Episode.truth_at`) is the carriage position in the scene frame at any host time.

Why it stays beside `sim.devices`: it is the alignment's test oracle and `hapctl bench align`'s
generator, streams with known clock offsets, drift, lags, stalls and calibration error in
closed form, generated in milliseconds without PyBullet; its carriage is a plan executed with
a timing error, not a model of GRBL, so it does not compete with `sim.motion`.
All randomness comes from one seed; the same seed gives the same episode bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from hapctl.config import check
from hapctl.devices import COUNTS_MAX, N_ELECTRODES


@dataclass(frozen=True, slots=True)
class SimCommand:
    t_host_s: float
    t_due_s: float
    x_mm: float
    y_mm: float
    feed_mm_min: float


@dataclass(frozen=True, slots=True)
class SimStatus:
    t_host_s: float
    state: str
    x_mm: float
    y_mm: float
    z_mm: float
    feed_mm_min: float
    t_query_s: float = math.nan  # host time of the `?` the report answered; nan: not known


@dataclass(frozen=True, slots=True)
class SimTag:
    t_host_s: float
    t_device_s: float
    frame_index: int
    x_mm: float
    y_mm: float
    tag_id: int


@dataclass(frozen=True, slots=True)
class SimFrame:
    seq: int
    t_device_s: float
    t_host_s: float
    counts: np.ndarray
    crc_dropped: int = 0

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SimFrame):
            return NotImplemented
        return (self.seq, self.t_device_s, self.t_host_s, self.crc_dropped) == (
            other.seq, other.t_device_s, other.t_host_s, other.crc_dropped
        ) and bool(np.array_equal(self.counts, other.counts))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class KinSimParams:
    """Parameters of the kinematic episode (mm, s). Defaults: issue 6's benchmark."""

    duration_s: float = 60.0  # episode length, host time from host_t0_s (s)
    host_t0_s: float = 0.0  # host clock at the start of the episode (s)
    motion_start_s: float = 0.5  # the carriage rests until then (s after start)
    workspace_mm: tuple[float, float, float, float] = (10.0, 10.0, 135.0, 135.0)
    vmax_mm_s: float = 120.0  # per axis (mm/s)
    amax_mm_s2: float = 500.0  # per axis (mm/s^2)
    # jog commands
    segment_s: float = 0.05  # duration of one jog segment (s)
    command_lead_s: float = 0.15  # a segment is sent this long before it starts (s)
    command_send_jitter_s: float = 0.002  # jitter of the driver's send loop (s)
    exec_timing_sd_s: float = 0.002  # s.d. of the machine's timing error against the plan (s)
    exec_timing_tau_s: float = 0.5  # correlation time of that error (s)
    calibration_sd_mm: float = 0.2  # machine-to-scene calibration error per axis (mm)
    # status reports
    status_rate_hz: float = 20.0
    status_lag_s: float = 0.04  # mean lag, machine sample to host receive (s)
    status_lag_jitter_s: float = 0.002  # s.d. of the lag (s)
    steps_per_mm: float = 40.0  # position quantisation of the reports
    status_query_lead_s: float = math.nan  # the `?` left the host this long before the sample; nan: no query times
    status_stall_prob: float = 0.0  # chance per report that the host's reader is late (a starved host)
    status_stall_max_s: float = 0.1  # it is late by up to this long; later reports queue behind (s)
    # camera
    camera_rate_hz: float = 30.0
    camera_sigma_mm: float = 0.3  # white noise per axis (mm)
    camera_latency_s: float = 0.05  # mean latency, mid-exposure to host arrival (s)
    camera_latency_jitter_s: float = 0.001  # s.d. of the latency (s)
    camera_drop: float = 0.05  # fraction of frames without a detection
    camera_clock_offset_s: float = math.nan  # camera stamp at host time host_t0_s; nan: no stamps
    camera_clock_drift_ppm: float = 0.0  # camera clock rate error (ppm)
    camera_stall_prob: float = 0.0  # chance per frame that the host's reader is late (a starved host)
    camera_stall_max_s: float = 0.1  # it is late by up to this long; later frames queue behind (s)
    # BioTac
    tactile_rate_hz: float = 100.0  # on the device clock
    tactile_offset_s: float = 0.02  # device minus host time at host time host_t0_s (s)
    tactile_drift_ppm: float = 100.0  # device clock rate error (ppm)
    tactile_delay_min_s: float = 0.0005  # floor of the receive delay (s)
    tactile_delay_mean_s: float = 0.0015  # mean of the exponential part of the delay (s)
    tactile_stall_prob: float = 0.005  # chance per frame of a USB stall (s)
    tactile_stall_max_s: float = 0.03  # stalls last up to this long (s)
    tactile_crc_drop: float = 0.002  # fraction of frames lost to a bad CRC
    tactile_glitch_prob: float = 0.001  # chance per reading of a one-sample glitch
    tactile_noise_counts: float = 10.0  # s.d. of the electrode noise (counts)

    def __post_init__(self) -> None:
        for name in ("duration_s", "vmax_mm_s", "amax_mm_s2", "segment_s", "status_rate_hz",
                     "camera_rate_hz", "tactile_rate_hz", "exec_timing_tau_s", "steps_per_mm"):
            check(getattr(self, name) > 0, name, "must be positive")
        for name in ("command_lead_s", "exec_timing_sd_s", "calibration_sd_mm", "status_lag_s",
                     "status_lag_jitter_s", "camera_sigma_mm", "camera_latency_s",
                     "camera_latency_jitter_s", "tactile_delay_min_s", "tactile_delay_mean_s",
                     "tactile_stall_max_s", "tactile_noise_counts", "motion_start_s",
                     "command_send_jitter_s", "camera_stall_max_s", "status_stall_max_s"):
            check(getattr(self, name) >= 0, name, "must be >= 0")
        for name in ("camera_drop", "tactile_stall_prob", "tactile_crc_drop",
                     "tactile_glitch_prob", "camera_stall_prob", "status_stall_prob"):
            check(0 <= getattr(self, name) < 1, name, "must be in [0, 1)")
        check(math.isnan(self.status_query_lead_s) or self.status_query_lead_s >= 0,
              "status_query_lead_s", "must be >= 0 (nan: no query times)")
        x0, y0, x1, y1 = self.workspace_mm
        check(x1 > x0 and y1 > y0, "workspace_mm", "is empty")
        check(self.motion_start_s < self.duration_s, "motion_start_s", "must be < duration_s")
        check(not math.isinf(self.camera_clock_offset_s), "camera_clock_offset_s", "must be finite or nan")
        check(math.isfinite(self.camera_clock_drift_ppm), "camera_clock_drift_ppm", "must be finite")


@dataclass
class Episode:
    """The simulated records and the ground truth."""

    params: KinSimParams
    commands: list[SimCommand]
    status: list[SimStatus]
    tags: list[SimTag]
    tactile: list[SimFrame]
    t_grid_s: np.ndarray  # 1 ms host-time grid of the truth
    truth_grid_mm: np.ndarray  # (T, 2) carriage position in the scene frame
    plan_grid_mm: np.ndarray  # (T, 2) the planned path (nominal frame)
    calibration_mm: np.ndarray  # (2,) scene minus machine frame
    tactile_true_host_s: np.ndarray  # true host time of every delivered frame (by list order)
    extras: dict = field(default_factory=dict)

    def truth_at(self, t_host_s: np.ndarray) -> np.ndarray:
        """Carriage position (N, 2) in the scene frame at host times."""
        t = np.asarray(t_host_s, dtype=float)
        return np.stack([np.interp(t, self.t_grid_s, self.truth_grid_mm[:, i]) for i in (0, 1)],
                        axis=-1)

    def tactile_device_to_host(self, t_device_s: np.ndarray) -> np.ndarray:
        """The true mapping of device stamps to host time."""
        p = self.params
        return p.host_t0_s + (np.asarray(t_device_s) - p.host_t0_s - p.tactile_offset_s) / (
            1 + 1e-6 * p.tactile_drift_ppm
        )


# ------------------------------------------------------------------------------------------
# planned paths


def time_parameterise(path_mm: np.ndarray, vmax_mm_s: float, amax_mm_s2: float,
                      dt_s: float = 0.001, ds_mm: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Time-parameterise a smooth geometric path (M, 2) from rest to rest so that each axis keeps
    |v| <= vmax and |a| <= amax. Returns the path sampled at `dt_s`: times (T,), points (T, 2).

    The path is interpolated by a cubic spline in arc length. Half of the acceleration budget goes
    to the normal (curvature) part and half to the tangential part, so that
    |a_t t_i| + |v^2 kappa n_i| <= amax per axis; forward and backward passes limit the
    tangential acceleration, which is constant between arc-length knots."""
    from scipy.interpolate import CubicSpline

    seg = np.linalg.norm(np.diff(path_mm, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    path_mm = path_mm[keep]
    s_knots = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
    cs = CubicSpline(s_knots, path_mm)
    n = max(math.ceil(s_knots[-1] / ds_mm), 4)
    s = np.linspace(0.0, s_knots[-1], n + 1)
    h = s[1] - s[0]
    sub = 8  # curvature is evaluated between the knots too, and the worst value kept
    sf = np.linspace(0.0, s_knots[-1], n * sub + 1)
    d1 = cs(sf, 1)
    d2 = cs(sf, 2)
    sp = np.linalg.norm(d1, axis=1, keepdims=True)
    tanf = d1 / np.maximum(sp, 1e-12)
    kn = (d2 - np.sum(d2 * tanf, axis=1, keepdims=True) * tanf) / np.maximum(sp, 1e-12) ** 2
    knmax = np.max(np.abs(kn), axis=1)
    tmax = np.max(np.abs(tanf), axis=1)
    pad = np.concatenate([knmax[:1].repeat(sub), knmax, knmax[-1:].repeat(sub)])
    kn_worst = np.lib.stride_tricks.sliding_window_view(pad, 2 * sub + 1)[::sub].max(axis=1)
    padt = np.concatenate([tmax[:1].repeat(sub), tmax, tmax[-1:].repeat(sub)])
    t_worst = np.lib.stride_tricks.sliding_window_view(padt, 2 * sub + 1)[::sub].max(axis=1)
    v_axis = vmax_mm_s / np.maximum(t_worst, 1e-12)
    v_curv = np.sqrt(0.5 * amax_mm_s2 / np.maximum(kn_worst, 1e-12))
    v = np.minimum(v_axis, v_curv)
    # a cusp (the path turns back within a fine step) is taken from rest
    turn = np.sum(tanf[1:] * tanf[:-1], axis=1) < 0.5
    cusp = np.unique(np.clip(np.round(np.flatnonzero(turn) / sub).astype(int), 1, n - 1))
    cusp = cusp[np.concatenate([[True], np.diff(cusp) > 1])] if len(cusp) else cusp
    v[cusp] = 0.0
    at = 0.5 * amax_mm_s2 / np.maximum(t_worst, 1e-12)
    at = np.minimum(at[1:], at[:-1])
    v[0] = 0.0
    v[-1] = 0.0
    vl = v.tolist()
    atl = at.tolist()
    for k in range(len(vl) - 1):
        vl[k + 1] = min(vl[k + 1], math.sqrt(vl[k] ** 2 + 2 * atl[k] * h))
    for k in range(len(vl) - 1, 0, -1):
        vl[k - 1] = min(vl[k - 1], math.sqrt(vl[k] ** 2 + 2 * atl[k - 1] * h))
    v = np.asarray(vl)
    dt = 2 * h / np.maximum(v[1:] + v[:-1], 1e-12)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    # constant tangential acceleration inside each interval: s is quadratic in time there
    acc = (v[1:] - v[:-1]) / dt
    tg = np.arange(0.0, t[-1] + dt_s, dt_s)
    ki = np.clip(np.searchsorted(t, tg, side="right") - 1, 0, len(dt) - 1)
    tau = np.clip(tg - t[ki], 0.0, dt[ki])
    sg = np.minimum(s[ki] + v[ki] * tau + 0.5 * acc[ki] * tau**2, s[-1])
    return tg, cs(sg)


def random_path(rng: np.random.Generator, workspace_mm: tuple[float, float, float, float],
                n_waypoints: int, step_mm: float = 0.05) -> np.ndarray:
    """A random geometric path with bounded curvature, sampled every `step_mm`: straight lines
    between random waypoints (inner 70 % of the workspace, at least 15 mm apart, turning by at
    most 120 degrees) joined by circular fillets as large as the neighbouring lines allow."""
    x0, y0, x1, y1 = workspace_mm
    mx, my = 0.15 * (x1 - x0), 0.15 * (y1 - y0)
    lo, hi = np.array([x0 + mx, y0 + my]), np.array([x1 - mx, y1 - my])
    w = [rng.uniform(lo, hi)]
    tries = 0
    while len(w) < n_waypoints:
        tries += 1
        c = rng.uniform(lo, hi) if tries < 200 else 0.5 * (lo + hi)  # cornered: head inwards
        d = c - w[-1]
        if np.linalg.norm(d) < 15.0 and tries < 200:
            continue
        if len(w) >= 2 and tries < 200:
            e = w[-1] - w[-2]
            if np.dot(d, e) < math.cos(math.radians(120)) * np.linalg.norm(d) * np.linalg.norm(e):
                continue
        w.append(c)
        tries = 0
    pieces: list[np.ndarray] = []
    start = w[0]
    for i in range(1, len(w) - 1):
        a_, b_, c_ = w[i - 1], w[i], w[i + 1]
        u1 = (b_ - a_) / np.linalg.norm(b_ - a_)
        u2 = (c_ - b_) / np.linalg.norm(c_ - b_)
        theta = math.acos(float(np.clip(np.dot(u1, u2), -1.0, 1.0)))  # turning angle
        if theta < 1e-6 or np.linalg.norm(c_ - b_) < 1e-6:
            continue
        room = 0.45 * min(float(np.linalg.norm(b_ - a_)), float(np.linalg.norm(c_ - b_)))
        r = min(30.0, room / math.tan(theta / 2))
        tlen = r * math.tan(theta / 2)
        p_in, p_out = b_ - u1 * tlen, b_ + u2 * tlen
        pieces.append(_line(start, p_in, step_mm))
        sign = 1.0 if u1[0] * u2[1] - u1[1] * u2[0] > 0 else -1.0
        normal = sign * np.array([-u1[1], u1[0]])
        centre = p_in + r * normal
        phi0 = math.atan2(p_in[1] - centre[1], p_in[0] - centre[0])
        m = max(math.ceil(r * theta / step_mm), 2)
        phi = phi0 + sign * np.linspace(0.0, theta, m + 1)[1:]
        pieces.append(centre + r * np.column_stack([np.cos(phi), np.sin(phi)]))
        start = p_out
    pieces.append(_line(start, w[-1], step_mm))
    return np.vstack(pieces)


def _line(a: np.ndarray, b: np.ndarray, step_mm: float) -> np.ndarray:
    m = max(math.ceil(np.linalg.norm(b - a) / step_mm), 1)
    return a + np.linspace(0.0, 1.0, m + 1)[:, None] * (b - a)


def random_plan(rng: np.random.Generator, params: KinSimParams,
                min_duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A random plan (times from 0, points) lasting at least `min_duration_s`."""
    n = int(min_duration_s / 0.5) + 4  # about two waypoints a second
    while True:
        path = random_path(rng, params.workspace_mm, n)
        t, p = time_parameterise(path, params.vmax_mm_s, params.amax_mm_s2)
        if t[-1] >= min_duration_s:
            return t, p
        n = int(n * 1.3) + 1


def constant_velocity_plan(start_mm: tuple[float, float], velocity_mm_s: tuple[float, float],
                           duration_s: float, dt_s: float = 0.001) -> tuple[np.ndarray, np.ndarray]:
    """A straight line at constant velocity (no ramps: the carriage is already moving)."""
    t = np.arange(0.0, duration_s + dt_s, dt_s)
    p = np.asarray(start_mm, dtype=float) + t[:, None] * np.asarray(velocity_mm_s, dtype=float)
    return t, p


# ------------------------------------------------------------------------------------------


def _smooth_noise(rng: np.random.Generator, n: int, dt: float, sd: float,
                  tau: float) -> np.ndarray:
    """A smooth zero-mean random process: white noise through a Gaussian filter of width `tau`,
    scaled to s.d. `sd` (the machine's timing error: smooth, so the speed changes by < 1 %)."""
    if sd == 0:
        return np.zeros(n)
    from scipy.ndimage import gaussian_filter1d

    x = gaussian_filter1d(rng.normal(0.0, 1.0, n + 20 * int(tau / dt)), tau / dt, mode="wrap")
    x = x[: n]
    return sd * (x - x.mean()) / max(float(x.std()), 1e-12)


def _interp2(t: np.ndarray, tg: np.ndarray, pg: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, tg, pg[:, i]) for i in (0, 1)], axis=-1)


def default_response(rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """Electrode counts (N, 19) as a function of position (N, 2): rest values plus a smooth
    response to two bumps in the scene (enough texture for windows to carry information)."""
    rest = rng.uniform(1500, 3000, N_ELECTRODES)
    gain = rng.uniform(100, 400, N_ELECTRODES)
    offs = rng.normal(0, 3, (N_ELECTRODES, 2))
    bumps = np.array([[50.0, 60.0], [100.0, 95.0]])

    def response(pos: np.ndarray) -> np.ndarray:
        d = pos[:, None, None, :] - bumps[None, None, :, :] - offs[None, :, None, :]
        r = np.exp(-np.sum(d**2, axis=-1) / (2 * 8.0**2)).sum(axis=-1)
        return rest + gain * r

    return response


def simulate(params: KinSimParams | None = None, seed: int = 0,
             plan: tuple[np.ndarray, np.ndarray] | None = None) -> Episode:
    """Simulate one episode. `plan` is an optional (t_s from 0, points (T, 2)) path that starts at
    `motion_start_s`; by default a random one long enough for the episode."""
    p = params or KinSimParams()
    rng = np.random.default_rng(seed)
    t0 = p.host_t0_s
    end = p.duration_s
    dtg = 0.001
    if plan is None:
        tp, pp = random_plan(rng, p, end - p.motion_start_s + 1.0)
    else:
        tp, pp = (np.asarray(plan[0], dtype=float), np.asarray(plan[1], dtype=float))
        if tp.ndim != 1 or pp.shape != (len(tp), 2) or np.any(np.diff(tp) <= 0):
            raise ValueError("plan must be increasing times (T,) and points (T, 2)")
    margin = 1.0
    tg = np.arange(-margin, end + margin + dtg / 2, dtg)  # relative to t0
    plan_g = _interp2(tg - p.motion_start_s, tp - tp[0], pp)
    tau = _smooth_noise(rng, len(tg), dtg, p.exec_timing_sd_s, p.exec_timing_tau_s)
    machine_g = _interp2(tg - p.motion_start_s - tau, tp - tp[0], pp)
    calib = rng.normal(0.0, p.calibration_sd_mm, 2)
    truth_g = machine_g + calib

    # jog commands: the plan sampled every segment_s, sent ahead of their start
    commands: list[SimCommand] = []
    k_max = math.floor((end + p.command_lead_s + 2 * p.segment_s - p.motion_start_s)
                           / p.segment_s)
    prev = _interp2(np.array([p.motion_start_s]), tg, plan_g)[0]
    last_send = -math.inf
    for k in range(1, k_max + 1):
        t_due = p.motion_start_s + k * p.segment_s
        target = _interp2(np.array([t_due]), tg, plan_g)[0]
        length = float(np.linalg.norm(target - prev))
        if length < 1e-3:
            continue
        send = t_due - p.segment_s - p.command_lead_s + rng.normal(0, p.command_send_jitter_s)
        send = max(send, last_send)
        last_send = send
        if send > end:
            break
        commands.append(SimCommand(t0 + send, t0 + t_due, float(target[0]), float(target[1]),
                                   length / p.segment_s * 60.0))
        prev = target

    # status reports
    status: list[SimStatus] = []
    no_queries = math.isnan(p.status_query_lead_s)
    n_st = math.floor(end * p.status_rate_hz)
    speed_g = np.linalg.norm(np.gradient(machine_g, dtg, axis=0), axis=1)
    for k in range(n_st):
        ts = k / p.status_rate_hz + rng.uniform(0, 0.001)
        lag = max(p.status_lag_s + rng.normal(0, p.status_lag_jitter_s), 0.001)
        recv = ts + lag
        if recv > end:
            break
        m = _interp2(np.array([ts]), tg, machine_g)[0]
        m = np.round(m * p.steps_per_mm) / p.steps_per_mm
        sp = float(np.interp(ts, tg, speed_g))
        status.append(SimStatus(t0 + recv, "Jog" if sp > 0.05 else "Idle", round(float(m[0]), 3),
                                round(float(m[1]), 3), 0.0, round(sp * 60.0, 0),
                                math.nan if no_queries else t0 + ts - p.status_query_lead_s))
    if p.status_stall_prob > 0 and status:  # a generator of its own: the other streams stay as they were
        late = np.random.default_rng([seed, 31]).random((len(status), 2))
        t_arr = np.array([r.t_host_s for r in status])
        t_arr += np.where(late[:, 0] < p.status_stall_prob, late[:, 1] * p.status_stall_max_s, 0.0)
        # one reader: a late report holds up those behind it, which it then reads line by line
        step = 1e-5 * np.arange(len(t_arr))
        t_arr = np.maximum.accumulate(t_arr - step) + step
        status = [replace(r, t_host_s=float(t)) for t, r in zip(t_arr, status, strict=True)]

    # camera
    tags: list[SimTag] = []
    phase = rng.uniform(0, 1 / p.camera_rate_hz)
    n_cam = math.floor((end - phase) * p.camera_rate_hz) + 1
    for k in range(n_cam):
        te = phase + k / p.camera_rate_hz
        lat = p.camera_latency_s + rng.normal(0, p.camera_latency_jitter_s)
        lat = max(lat, p.camera_latency_s - 3 * p.camera_latency_jitter_s, 0.0)
        noise = rng.normal(0, p.camera_sigma_mm, 2)
        dropped = rng.random() < p.camera_drop
        if dropped or te + lat > end:
            continue
        pos = _interp2(np.array([te]), tg, truth_g)[0] + noise
        stamp = math.nan if math.isnan(p.camera_clock_offset_s) else \
            p.camera_clock_offset_s + (1 + 1e-6 * p.camera_clock_drift_ppm) * te
        tags.append(SimTag(t0 + te + lat, stamp, k, float(pos[0]), float(pos[1]), 0))
    if p.camera_stall_prob > 0 and tags:  # a generator of its own: the other streams stay as they were
        late = np.random.default_rng([seed, 30]).random((len(tags), 2))
        t_arr = np.array([g.t_host_s for g in tags])
        t_arr += np.where(late[:, 0] < p.camera_stall_prob, late[:, 1] * p.camera_stall_max_s, 0.0)
        t_arr = np.maximum.accumulate(t_arr)  # one reader: a late frame holds up those behind it
        tags = [SimTag(float(t), g.t_device_s, g.frame_index, g.x_mm, g.y_mm, g.tag_id)
                for t, g in zip(t_arr, tags, strict=True)]

    # BioTac frames on the device clock
    response = default_response(rng)
    drift = 1e-6 * p.tactile_drift_ppm
    dev0 = p.tactile_offset_s  # device time at host t0 (relative)
    period = 1.0 / p.tactile_rate_hz
    k0 = math.ceil(dev0 / period)
    n_tac = math.floor(((end * (1 + drift) + dev0) - k0 * period) / period)
    t_dev = (k0 + np.arange(n_tac)) * period
    t_true = (t_dev - dev0) / (1 + drift)
    delay = p.tactile_delay_min_s + rng.exponential(p.tactile_delay_mean_s, n_tac)
    stall = rng.random(n_tac) < p.tactile_stall_prob
    delay[stall] += rng.uniform(0, p.tactile_stall_max_s, int(stall.sum()))
    t_recv = np.asarray(t_true + delay, dtype=float)
    for i in range(1, n_tac):
        t_recv[i] = max(t_recv[i], t_recv[i - 1] + 1e-5)  # FIFO: a stall delays the frames behind it
    pos = _interp2(t_true, tg, truth_g)
    counts_f = response(pos) + rng.normal(0, p.tactile_noise_counts, (n_tac, N_ELECTRODES))
    glitch = rng.random((n_tac, N_ELECTRODES)) < p.tactile_glitch_prob
    counts_f[glitch] += rng.choice([-1, 1], int(glitch.sum())) * rng.uniform(100, 200,
                                                                            int(glitch.sum()))
    counts = np.clip(np.round(counts_f), 0, COUNTS_MAX).astype(np.int64)
    crc = rng.random(n_tac) < p.tactile_crc_drop
    frames: list[SimFrame] = []
    true_host = []
    pending = 0
    for i in range(n_tac):
        if crc[i]:
            pending += 1
            continue
        if t_recv[i] > end:
            break
        frames.append(SimFrame(k0 + i, t0 + float(t_dev[i]), t0 + float(t_recv[i]), counts[i],
                               pending))
        true_host.append(t0 + float(t_true[i]))
        pending = 0

    return Episode(
        params=p, commands=commands, status=status, tags=tags, tactile=frames,
        t_grid_s=t0 + tg, truth_grid_mm=truth_g, plan_grid_mm=plan_g, calibration_mm=calib,
        tactile_true_host_s=np.asarray(true_host),
        extras={"glitch_mask": glitch, "exec_timing_s": tau},
    )
