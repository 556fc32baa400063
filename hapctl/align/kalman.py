"""Kalman fusion of jog commands, status reports and tag positions (filterpy).

State (order by axis): per axis position, velocity and, for the "ca" model, acceleration, then the
two components of the status bias `b` (the offset between the gantry's machine frame, in which
status reports and commands are given, and the camera's scene frame). F and Q are recomputed for
every time step (continuous white jerk, or white acceleration, discretised exactly).

Measurements, each at its own effective time (the time the position was true, not its arrival):

| kind     | effective time                 | measures | noise R                                    |
|----------|--------------------------------|----------|--------------------------------------------|
| camera   | arrival* - camera latency      | p        | camera_sigma^2 I + camera_timing_sd^2 v v' |
| status   | arrival** - status lag         | p + b    | status_sigma^2 I + status_timing_sd^2 v v' |
| cmd pos  | the command's due time         | p + b    | command_sigma^2 I + command_timing_sd^2 v v'|
| cmd vel  | middle of the jog segment      | v        | command_velocity_sigma^2 I                  |

(v is the current estimate of the velocity: a timing error turns into a position error along the
motion. *With `camera_time = "device"` and a fitted camera clock, a tag's arrival is the one its
camera stamp gives, without the host's delivery delays: `ClockEstimates.tag_arrivals`. **With
`status_time = "query"` and a measured round trip, a report's arrival is its query's time plus
the median round trip, without the host's reading delays: `ClockEstimates.status_arrivals`.)

Measurements are grouped into nodes by effective time and processed in time order by a
filterpy `KalmanFilter`. Late measurements are handled by a state buffer with replay: every node
keeps its prior and posterior; when a record arrives whose effective time lies before the newest
node, the filter restarts from the posterior of the last unchanged node and replays the rest
(`Aligner`). The offline `smooth` runs one forward pass over the whole episode and filterpy's
`rts_smoother` backwards.

The estimate at any time t between nodes k and k+1 is exact, not interpolated: the prediction from
node k to t is corrected by the RTS gain with the smoothed node k+1, which is what the smoother
would give with an extra node (without measurements) at t.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hapctl.align import streams
from hapctl.align.clocks import ClockEstimates
from hapctl.align.config import AlignConfig
from hapctl.errors import DataError

CAMERA, STATUS, CMD_POS, CMD_VEL = 0, 1, 2, 3
KIND_NAMES = ("camera", "status", "command position", "command velocity")


class StateModel:
    """Indices, F(dt), Q(dt) and the measurement matrices of the state."""

    def __init__(self, config: AlignConfig) -> None:
        self.config = config
        self.order = 3 if config.motion_model == "ca" else 2
        self.with_bias = config.status_bias_sd_mm > 0
        self.dim = 2 * self.order + (2 if self.with_bias else 0)
        o = self.order
        self.ip = np.array([0, o])
        self.iv = np.array([1, o + 1])
        self.ib = np.array([2 * o, 2 * o + 1]) if self.with_bias else np.zeros(0, dtype=int)
        self.q = config.jerk_psd_mm2_s5 if o == 3 else config.accel_psd_mm2_s3
        self.H = {}
        hp = np.zeros((2, self.dim))
        hp[0, self.ip[0]] = hp[1, self.ip[1]] = 1.0
        self.H[CAMERA] = hp
        hb = hp.copy()
        if self.with_bias:
            hb[0, self.ib[0]] = hb[1, self.ib[1]] = 1.0
        self.H[STATUS] = hb
        self.H[CMD_POS] = hb
        hv = np.zeros((2, self.dim))
        hv[0, self.iv[0]] = hv[1, self.iv[1]] = 1.0
        self.H[CMD_VEL] = hv
        c = config
        self.sigma = {CAMERA: c.camera_sigma_mm, STATUS: c.status_sigma_mm,
                      CMD_POS: c.command_sigma_mm, CMD_VEL: c.command_velocity_sigma_mm_s}
        self.timing = {CAMERA: c.camera_timing_sd_s, STATUS: c.status_timing_sd_s,
                       CMD_POS: c.command_timing_sd_s, CMD_VEL: 0.0}

    def F(self, dt: np.ndarray | float) -> np.ndarray:
        """Transition matrices, (dim, dim) for a scalar dt or (N, dim, dim)."""
        d = np.atleast_1d(np.asarray(dt, dtype=float))
        out = np.zeros((len(d), self.dim, self.dim))
        idx = np.arange(self.dim)
        out[:, idx, idx] = 1.0
        for ax in range(2):
            b = ax * self.order
            out[:, b, b + 1] = d
            if self.order == 3:
                out[:, b, b + 2] = 0.5 * d * d
                out[:, b + 1, b + 2] = d
        return out[0] if np.ndim(dt) == 0 else out

    def Q(self, dt: np.ndarray | float) -> np.ndarray:
        """Process noise of a step of length |dt| (continuous white noise, exact)."""
        d = np.abs(np.atleast_1d(np.asarray(dt, dtype=float)))
        out = np.zeros((len(d), self.dim, self.dim))
        if self.order == 3:
            blk = np.array([[d**5 / 20, d**4 / 8, d**3 / 6],
                            [d**4 / 8, d**3 / 3, d**2 / 2],
                            [d**3 / 6, d**2 / 2, d]])
        else:
            blk = np.array([[d**3 / 3, d**2 / 2], [d**2 / 2, d]])
        blk = np.moveaxis(blk, -1, 0) * self.q
        o = self.order
        for ax in range(2):
            out[:, ax * o:(ax + 1) * o, ax * o:(ax + 1) * o] = blk
        if self.with_bias:
            for i in self.ib:
                out[:, i, i] = self.config.status_bias_walk_mm2_s * d
        return out[0] if np.ndim(dt) == 0 else out

    def R(self, kind: int, x: np.ndarray) -> np.ndarray:
        s = self.sigma[kind]
        r = np.eye(2) * s * s
        ts = self.timing[kind]
        if ts > 0:
            v = x[self.iv]
            r = r + ts * ts * np.outer(v, v)
        return r

    def initial(self, p0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        x = np.zeros(self.dim)
        x[self.ip] = p0
        var = np.zeros(self.dim)
        var[self.ip] = c.initial_position_sd_mm**2
        var[self.iv] = c.initial_velocity_sd_mm_s**2
        if self.order == 3:
            var[self.ip + 2] = c.initial_accel_sd_mm_s2**2
        if self.with_bias:
            var[self.ib] = c.status_bias_sd_mm**2
        return x, np.diag(var)


# ------------------------------------------------------------------------------------------
# measurement tables


@dataclass(frozen=True)
class Measurements:
    """Measurements sorted by (time, kind, key): t (N,), kind (N,), z (N, 2), key (N,)."""

    t: np.ndarray
    kind: np.ndarray
    z: np.ndarray
    key: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    @staticmethod
    def empty() -> Measurements:
        return Measurements(np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0))

    @staticmethod
    def concat(parts: list[Measurements]) -> Measurements:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Measurements.empty()
        t = np.concatenate([p.t for p in parts])
        kind = np.concatenate([p.kind for p in parts])
        z = np.concatenate([p.z for p in parts])
        key = np.concatenate([p.key for p in parts])
        order = np.lexsort((key, kind, t))
        return Measurements(t[order], kind[order], z[order], key[order])


def command_measurements(cmd: streams.CommandColumns, use: bool = True) -> Measurements:
    """Pseudo-measurements from jog commands: the target at its due time, and the segment's mean
    velocity in the middle of the segment (from the previous target; the segment starts when the
    previous one ends or, if the feed says it is shorter, that much before its due time)."""
    n = len(cmd)
    if n == 0 or not use:
        return Measurements.empty()
    t_pos = cmd.t_due_s
    parts = [Measurements(t_pos.copy(), np.full(n, CMD_POS), cmd.pos_mm.copy(), t_pos.copy())]
    if n >= 2:
        d = np.diff(cmd.pos_mm, axis=0)
        length = np.linalg.norm(d, axis=1)
        feed = cmd.feed_mm_min[1:] / 60.0
        gap = np.diff(cmd.t_due_s)
        dur = np.where(feed > 0, length / np.maximum(feed, 1e-12), gap)
        dur = np.minimum(dur, gap)
        ok = dur > 1e-4
        start = cmd.t_due_s[1:] - dur
        tm = 0.5 * (start + cmd.t_due_s[1:])
        vel = d / np.maximum(dur, 1e-12)[:, None]
        parts.append(Measurements(tm[ok], np.full(int(ok.sum()), CMD_VEL), vel[ok],
                                  cmd.t_due_s[1:][ok]))
    return Measurements.concat(parts)


def sensor_measurements(status: streams.StatusColumns, tags: streams.TagColumns,
                        clocks: ClockEstimates, config: AlignConfig) -> Measurements:
    cam_lat = clocks.camera_latency_s if math.isfinite(clocks.camera_latency_s) \
        else config.camera_latency_s
    st_lag = clocks.status_lag_s if math.isfinite(clocks.status_lag_s) else config.status_lag_s
    parts = []
    if len(tags):
        key = tags.frame_index.astype(float) * 4096 + tags.tag_id
        arrived = clocks.tag_arrivals(tags) if config.camera_time == "device" else tags.t_host_s
        parts.append(Measurements(arrived - cam_lat, np.full(len(tags), CAMERA),
                                  tags.pos_mm.copy(), key))
    if len(status):
        arrived = clocks.status_arrivals(status) if config.status_time == "query" else status.t_host_s
        parts.append(Measurements(arrived - st_lag, np.full(len(status), STATUS),
                                  status.pos_mm.copy(), status.t_host_s.copy()))
    return Measurements.concat(parts)


# ------------------------------------------------------------------------------------------
# the forward filter over nodes


@dataclass
class NodeStates:
    """Filter results per node (unique effective time)."""

    t: np.ndarray  # (n,)
    x_prior: np.ndarray  # (n, dim)
    P_prior: np.ndarray  # (n, dim, dim)
    x_post: np.ndarray
    P_post: np.ndarray
    has_sensor: np.ndarray  # (n,) bool: a camera or status measurement at this node

    @staticmethod
    def empty(dim: int) -> NodeStates:
        return NodeStates(np.zeros(0), np.zeros((0, dim)), np.zeros((0, dim, dim)),
                          np.zeros((0, dim)), np.zeros((0, dim, dim)), np.zeros(0, dtype=bool))

    def head(self, n: int) -> NodeStates:
        return NodeStates(self.t[:n], self.x_prior[:n], self.P_prior[:n], self.x_post[:n],
                          self.P_post[:n], self.has_sensor[:n])

    def tail(self, n0: int) -> NodeStates:
        return NodeStates(self.t[n0:], self.x_prior[n0:], self.P_prior[n0:], self.x_post[n0:],
                          self.P_post[n0:], self.has_sensor[n0:])

    @staticmethod
    def cat(a: NodeStates, b: NodeStates) -> NodeStates:
        return NodeStates(np.concatenate([a.t, b.t]), np.concatenate([a.x_prior, b.x_prior]),
                          np.concatenate([a.P_prior, b.P_prior]),
                          np.concatenate([a.x_post, b.x_post]),
                          np.concatenate([a.P_post, b.P_post]),
                          np.concatenate([a.has_sensor, b.has_sensor]))


def _first_position(meas: Measurements) -> np.ndarray:
    pos = np.flatnonzero(meas.kind != CMD_VEL)
    if len(pos) == 0:
        raise DataError("no position measurement: need tag positions, status reports or commands")
    return meas.z[pos[0]].copy()


def run_filter(model: StateModel, meas: Measurements, start: tuple[float, np.ndarray, np.ndarray]
               | None) -> NodeStates:
    """Forward pass with filterpy's KalmanFilter over the nodes of `meas` (all measurements of one
    node share its effective time). `start` = (t, x, P) of the posterior to continue from, or None
    to start from the prior around the first position measurement."""
    from filterpy.kalman import KalmanFilter

    n_meas = len(meas)
    if n_meas == 0:
        return NodeStates.empty(model.dim)
    kf = KalmanFilter(dim_x=model.dim, dim_z=2)
    if start is None:
        x0, P0 = model.initial(_first_position(meas))
        t_prev = float(meas.t[0])
    else:
        t_prev, x0, P0 = start
    kf.x = x0.reshape(-1, 1).copy()
    kf.P = P0.copy()
    # node boundaries
    bounds = np.flatnonzero(np.diff(meas.t) != 0) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [n_meas]])
    n = len(starts)
    dim = model.dim
    t_nodes = meas.t[starts]
    Fs = model.F(t_nodes - np.concatenate([[t_prev], t_nodes[:-1]]))
    Qs = model.Q(t_nodes - np.concatenate([[t_prev], t_nodes[:-1]]))
    xp = np.empty((n, dim))
    Pp = np.empty((n, dim, dim))
    xs = np.empty((n, dim))
    Ps = np.empty((n, dim, dim))
    sensor = np.zeros(n, dtype=bool)
    kinds = meas.kind
    zs = meas.z
    for k in range(n):
        kf.predict(F=Fs[k], Q=Qs[k])
        xp[k] = kf.x[:, 0]
        Pp[k] = kf.P
        for j in range(starts[k], ends[k]):
            kind = int(kinds[j])
            kf.update(zs[j].reshape(2, 1), R=model.R(kind, kf.x[:, 0]), H=model.H[kind])
            if kind in (CAMERA, STATUS):
                sensor[k] = True
        xs[k] = kf.x[:, 0]
        Ps[k] = 0.5 * (kf.P + kf.P.T)
    return NodeStates(t_nodes.copy(), xp, Pp, xs, Ps, sensor)


def rts(model: StateModel, nodes: NodeStates) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed means and covariances at the nodes (filterpy's rts_smoother; Fs[k] is the
    transition from node k to node k+1)."""
    from filterpy.kalman import rts_smoother

    n = len(nodes.t)
    if n == 0:
        return nodes.x_post.copy(), nodes.P_post.copy()
    dt = np.concatenate([np.diff(nodes.t), [0.0]])
    xs, Ps, _, _ = rts_smoother(nodes.x_post, nodes.P_post, model.F(dt), model.Q(dt))
    return xs, 0.5 * (Ps + np.swapaxes(Ps, 1, 2))


def estimate_at(model: StateModel, nodes: NodeStates, x_s: np.ndarray, P_s: np.ndarray,
                t: np.ndarray, smoothed: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Full state mean (N, dim) and covariance (N, dim, dim) at times `t`.

    smoothed=True: the RTS estimate at t (prediction from the filtered node before t, corrected
    with the smoothed node after it); False: the causal (forward filter) estimate, i.e. the
    prediction from the filtered node before t. Outside the nodes the nearest smoothed (or
    filtered) node is propagated with F and Q."""
    t = np.asarray(t, dtype=float)
    n = len(nodes.t)
    N = len(t)
    dim = model.dim
    if n == 0:
        raise DataError("the filter has no measurements yet")
    x = np.empty((N, dim))
    P = np.empty((N, dim, dim))
    k = np.searchsorted(nodes.t, t, side="right") - 1
    before = k < 0
    if before.any():
        dt = t[before] - nodes.t[0]
        F = model.F(dt)
        src_x, src_P = (x_s[0], P_s[0]) if smoothed else (nodes.x_post[0], nodes.P_post[0])
        x[before] = np.einsum("nij,j->ni", F, src_x)
        P[before] = np.einsum("nij,jk,nlk->nil", F, src_P, F) + model.Q(dt)
    last = k >= n - 1
    if last.any():
        dt = t[last] - nodes.t[-1]
        F = model.F(dt)
        src_x, src_P = (x_s[-1], P_s[-1]) if smoothed else (nodes.x_post[-1], nodes.P_post[-1])
        x[last] = np.einsum("nij,j->ni", F, src_x)
        P[last] = np.einsum("nij,jk,nlk->nil", F, src_P, F) + model.Q(dt)
    mid = ~before & ~last
    if mid.any():
        km = k[mid]
        d1 = t[mid] - nodes.t[km]
        F1 = model.F(d1)
        xp = np.einsum("nij,nj->ni", F1, nodes.x_post[km])
        Pp = np.einsum("nij,njk,nlk->nil", F1, nodes.P_post[km], F1) + model.Q(d1)
        if smoothed:
            d2 = nodes.t[km + 1] - t[mid]
            F2 = model.F(d2)
            # J = Pp F2' inv(P_prior[k+1]) computed by a solve (P_prior is symmetric)
            A = np.einsum("nij,nkj->nik", Pp, F2)  # Pp F2'
            J = np.swapaxes(np.linalg.solve(nodes.P_prior[km + 1], np.swapaxes(A, 1, 2)), 1, 2)
            xp = xp + np.einsum("nij,nj->ni", J, x_s[km + 1] - nodes.x_prior[km + 1])
            Pp = Pp + np.einsum("nij,njk,nlk->nil", J, P_s[km + 1] - nodes.P_prior[km + 1], J)
        x[mid] = xp
        P[mid] = Pp
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    return x, P


def _position(model: StateModel, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ip = model.ip
    return x[:, ip].copy(), P[:, ip][:, :, ip].copy()


def _as_times(t_host_s: Any) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t_host_s, dtype=float))
    if t.ndim != 1:
        raise DataError(f"query times must be a 1-d array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise DataError("query times contain NaN or infinity")
    return t


# ------------------------------------------------------------------------------------------
# offline


class Track:
    """The offline (RTS-smoothed) estimate of an episode: `position_at` answers for any time."""

    def __init__(self, model: StateModel, nodes: NodeStates, meas: Measurements,
                 clocks: ClockEstimates) -> None:
        self.model = model
        self.nodes = nodes
        self.measurements = meas
        self.clocks = clocks
        self.x_s, self.P_s = rts(model, nodes)
        sens = nodes.t[nodes.has_sensor]
        ref = sens if len(sens) else nodes.t
        self.span_s = (float(ref[0]), float(ref[-1]))

    def position_at(self, t_host_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smoothed position (N, 2) in mm and its covariance (N, 2, 2) at host times."""
        t = _as_times(t_host_s)
        return _position(self.model, *estimate_at(self.model, self.nodes, self.x_s, self.P_s, t))

    def filtered_position_at(self, t_host_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The forward filter's (causal) position and covariance at host times."""
        t = _as_times(t_host_s)
        return _position(self.model, *estimate_at(self.model, self.nodes, self.x_s, self.P_s, t,
                                                  smoothed=False))

    def state_at(self, t_host_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The full smoothed state (N, dim) and covariance at host times."""
        return estimate_at(self.model, self.nodes, self.x_s, self.P_s, _as_times(t_host_s))

    @property
    def bias_mm(self) -> np.ndarray:
        """The estimated status/command offset to the scene frame at the end (2,)."""
        if not self.model.with_bias:
            return np.zeros(2)
        return self.x_s[-1, self.model.ib].copy()


def _columns(commands: Any, status: Any, tags: Any) -> tuple[streams.CommandColumns,
                                                             streams.StatusColumns,
                                                             streams.TagColumns]:
    c = commands if isinstance(commands, streams.CommandColumns) \
        else streams.command_columns(commands)
    s = status if isinstance(status, streams.StatusColumns) else streams.status_columns(status)
    g = tags if isinstance(tags, streams.TagColumns) else streams.tag_columns(tags)
    return c, s, g


def smooth(commands: Iterable[Any] | None = None, status: Iterable[Any] | None = None,
           tags: Iterable[Any] | None = None, config: AlignConfig | None = None,
           clocks: ClockEstimates | None = None) -> Track:
    """Offline alignment of one episode: forward filter over all measurements in effective-time
    order, then the RTS smoother. Works without camera (status and/or commands only)."""
    config = config or AlignConfig()
    clocks = clocks or ClockEstimates.nominal(config)
    c, s, g = _columns(commands, status, tags)
    streams.check_overlap({"commands": c.t_due_s, "status": s.t_host_s, "tags": g.t_host_s})
    if len(s) == 0 and len(g) == 0 and len(c) == 0:
        raise DataError("nothing to align: commands, status and tags are all empty")
    model = StateModel(config)
    meas = Measurements.concat([command_measurements(c, config.use_commands),
                                sensor_measurements(s, g, clocks, config)])
    if len(meas) == 0:
        raise DataError("nothing to align: no usable measurement")
    nodes = run_filter(model, meas, None)
    return Track(model, nodes, meas, clocks)


# ------------------------------------------------------------------------------------------
# online


class Aligner:
    """Online alignment: add records as they arrive (in any order), ask for positions at any
    time. A record whose effective time lies before the newest node makes the filter replay from
    the last node before it. `position_at` gives the estimate with all data received so far,
    smoothed back from the newest node (a fixed-lag smoother for times `lag_s` old). History
    older than `history_s` before the newest node is dropped; the filter then continues from the
    posterior at the cut."""

    def __init__(self, config: AlignConfig | None = None,
                 clocks: ClockEstimates | None = None) -> None:
        self.config = config or AlignConfig()
        self.clocks = clocks or ClockEstimates.nominal(self.config)
        self.model = StateModel(self.config)
        self._cmd = streams.command_columns(())
        self._status = streams.status_columns(())
        self._tags = streams.tag_columns(())
        self._meas = Measurements.empty()
        self._nodes = NodeStates.empty(self.model.dim)
        self._anchor: tuple[float, np.ndarray, np.ndarray] | None = None
        self.replays = 0
        self.replayed_nodes = 0
        self.late_dropped = 0

    # -- input ------------------------------------------------------------------------------

    def add(self, commands: Iterable[Any] | None = None, status: Iterable[Any] | None = None,
            tags: Iterable[Any] | None = None) -> None:
        """Add records (any order, duplicates of earlier records are ignored)."""
        c, s, g = _columns(commands, status, tags)
        if len(c) == 0 and len(s) == 0 and len(g) == 0:
            return
        cmd = streams.merge_commands(self._cmd, c)
        st = streams.merge_status(self._status, s)
        tg = streams.merge_tags(self._tags, g)
        streams.check_overlap({"commands": cmd.t_due_s, "status": st.t_host_s,
                               "tags": tg.t_host_s})
        meas = Measurements.concat([command_measurements(cmd, self.config.use_commands),
                                    sensor_measurements(st, tg, self.clocks, self.config)])
        if self._anchor is not None:
            t_cut = self._anchor[0]
            new = sensor_measurements(s, g, self.clocks, self.config)
            self.late_dropped += int(np.count_nonzero(new.t <= t_cut)) + int(
                np.count_nonzero(c.t_due_s <= t_cut))
            keep = meas.t > t_cut
            meas = Measurements(meas.t[keep], meas.kind[keep], meas.z[keep], meas.key[keep])
        self._cmd, self._status, self._tags = cmd, st, tg
        self._update(meas)
        self._prune()

    def _update(self, meas: Measurements) -> None:
        old = self._meas
        m = min(len(old), len(meas))
        same = (old.t[:m] == meas.t[:m]) & (old.kind[:m] == meas.kind[:m]) \
            & np.all(old.z[:m] == meas.z[:m], axis=1)
        diff = np.flatnonzero(~same)
        first = int(diff[0]) if len(diff) else m
        if first == len(meas) and first == len(old):
            return
        t_change = float(meas.t[first]) if first < len(meas) else math.inf
        if first < len(old):
            t_change = min(t_change, float(old.t[first]))
        keep_nodes = int(np.searchsorted(self._nodes.t, t_change, side="left"))
        if keep_nodes < len(self._nodes.t):
            self.replays += 1
            self.replayed_nodes += len(self._nodes.t) - keep_nodes
        head = self._nodes.head(keep_nodes)
        j = int(np.searchsorted(meas.t, head.t[-1], side="right")) if keep_nodes else 0
        rest = Measurements(meas.t[j:], meas.kind[j:], meas.z[j:], meas.key[j:])
        start: tuple[float, np.ndarray, np.ndarray] | None = self._anchor
        if keep_nodes:
            start = (float(head.t[-1]), head.x_post[-1], head.P_post[-1])
        tail = run_filter(self.model, rest, start)
        self._nodes = NodeStates.cat(head, tail)
        self._meas = meas

    def _prune(self) -> None:
        nodes = self._nodes
        if len(nodes.t) < 2:
            return
        cut_t = nodes.t[-1] - self.config.history_s
        k = int(np.searchsorted(nodes.t, cut_t, side="left"))
        if k < 1:
            return
        a = k - 1
        self._anchor = (float(nodes.t[a]), nodes.x_post[a].copy(), nodes.P_post[a].copy())
        self._nodes = nodes.tail(k)
        j = int(np.searchsorted(self._meas.t, nodes.t[a], side="right"))
        m = self._meas
        self._meas = Measurements(m.t[j:], m.kind[j:], m.z[j:], m.key[j:])
        t_anchor = nodes.t[a]
        # records are kept a little longer than their measurements: a late one is recognised
        self._cmd = streams.keep_after(self._cmd, t_anchor - 1.0)
        self._status = streams.keep_after(self._status, t_anchor - 1.0)
        self._tags = streams.keep_after(self._tags, t_anchor - 1.0)

    # -- output -----------------------------------------------------------------------------

    @property
    def newest_s(self) -> float:
        """Effective time of the newest node (nan before any data)."""
        return float(self._nodes.t[-1]) if len(self._nodes.t) else math.nan

    @property
    def newest_sensor_s(self) -> float:
        """Effective time of the newest camera or status measurement (nan if none)."""
        t = self._nodes.t[self._nodes.has_sensor]
        return float(t[-1]) if len(t) else math.nan

    @property
    def span_s(self) -> tuple[float, float]:
        """Effective times of the oldest kept and the newest camera or status measurement."""
        t = self._nodes.t[self._nodes.has_sensor]
        return (float(t[0]), float(t[-1])) if len(t) else (math.nan, math.nan)

    def position_at(self, t_host_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (N, 2) and covariance (N, 2, 2) at host times, from all data so far: smoothed
        back from the newest node to the earliest time asked for (fixed-lag for recent times)."""
        t = _as_times(t_host_s)
        nodes = self._nodes
        if len(nodes.t) == 0:
            raise DataError("the aligner has no data yet")
        if len(t) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2, 2))
        if self._anchor is not None and t.min() < self._anchor[0]:
            raise DataError(
                f"time {t.min():.3f} s is older than the online history (from "
                f"{self._anchor[0]:.3f} s); use align.smooth for whole episodes"
            )
        k0 = max(int(np.searchsorted(nodes.t, t.min(), side="right")) - 1, 0)
        sub = nodes.tail(k0)
        x_s, P_s = rts(self.model, sub)
        return _position(self.model, *estimate_at(self.model, sub, x_s, P_s, t))

    def smoothed(self) -> Track:
        """The RTS smoother over the history kept so far, as a Track."""
        if len(self._nodes.t) == 0:
            raise DataError("the aligner has no data yet")
        return Track(self.model, self._nodes, self._meas, self.clocks)
