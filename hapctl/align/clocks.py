"""Clock and latency estimation, once per run, stored with it (`ClockEstimates.to_dict`).

- Camera latency and status lag, against the gantry's plan: the displacement a stream shows
  between two consecutive records is cross-correlated with the commanded displacement over the
  same interval shifted back by a trial latency L (normalised, summed over both axes). The
  correlation is evaluated on a grid of L (`latency_step_s`) and the peak refined by a parabola
  through the best grid point and its neighbours (a sub-frame peak fit). Displacements rather
  than positions make the estimate blind to a constant calibration offset; using the
  interval of the records themselves (not a resampled grid) makes it unbiased for dropped frames
  and irregular arrival. Without commands the status reports (shifted by the nominal status lag)
  are the reference for the camera.
- BioTac clock: receive time = true host time + a non-negative delivery delay, so the line
  host = a + b * device that matters is a lower envelope of the (device, receive) points. It is
  fitted as a low quantile (`tactile_quantile`) regression: for every slope b the best a is the
  quantile of receive - b * device, and b minimises the pinball loss (convex, found by bounded
  scalar minimisation). Late deliveries (USB stalls, bursts) do not move it; a few early outliers
  cannot either, unlike a minimum.
- Camera clock (`AlignConfig.camera_time = "device"`): the same fit to the tags' exposure stamps
  and arrival times (`camera_quantile`). A tag's arrival is then read off the line at its stamp
  (`ClockEstimates.tag_arrivals`): the arrival it would have had without the host's delivery
  delays. The camera latency is the delay from exposure to that undelayed arrival.
- Status round trip (`AlignConfig.status_time = "query"`): both ends are host times, so no line
  is fitted. The median of arrival minus query over the reports that the driver paired with their
  `?` (`status_rtt_s`) is a typical arrival; a report is timed at its query plus that
  (`ClockEstimates.status_arrivals`), and the status lag is the delay from its sample to then.

A latency that cannot be estimated (too little motion, a weak or boundary peak, a missing stream)
falls back to the nominal value of AlignConfig, and the reason is listed in `warnings`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from hapctl.align import streams
from hapctl.align.config import AlignConfig
from hapctl.errors import DataError


@dataclass(frozen=True)
class ClockEstimates:
    """Latencies and the BioTac clock of one run. Times in seconds, drift in ppm."""

    camera_latency_s: float = math.nan  # mid-exposure to host arrival
    camera_latency_source: str = "none"  # "xcorr" | "nominal" | "none"
    camera_latency_corr: float = math.nan  # normalised correlation at the peak
    status_lag_s: float = math.nan  # machine sample to host arrival
    status_lag_source: str = "none"
    status_lag_corr: float = math.nan
    tactile_offset_s: float = math.nan  # device minus host time at tactile_ref_host_s
    tactile_drift_ppm: float = math.nan  # device clock rate minus host rate (ppm)
    tactile_ref_host_s: float = 0.0
    tactile_source: str = "none"  # "fit" | "none"
    tactile_delay_median_s: float = math.nan  # median receive delay above the fitted line
    tactile_frames: int = 0
    camera_offset_s: float = math.nan  # camera stamp minus undelayed arrival at camera_ref_host_s
    camera_drift_ppm: float = math.nan  # camera clock rate minus host rate (ppm)
    camera_ref_host_s: float = 0.0
    camera_clock_source: str = "none"  # "fit" | "none"
    camera_late_p95_s: float = math.nan  # 95th percentile of the arrivals after the fitted line
    camera_frames: int = 0  # tags the camera clock was fitted to
    status_rtt_s: float = math.nan  # median arrival minus query of the paired status reports
    status_late_p95_s: float = math.nan  # 95th percentile of the arrivals after query + rtt
    status_queried: int = 0  # paired reports the round trip was measured on
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @staticmethod
    def nominal(config: AlignConfig | None = None) -> ClockEstimates:
        """The configured nominal latencies; no tactile clock."""
        c = config or AlignConfig()
        return ClockEstimates(camera_latency_s=c.camera_latency_s,
                              camera_latency_source="nominal", status_lag_s=c.status_lag_s,
                              status_lag_source="nominal")

    def tactile_offset_at(self, t_host_s: float | np.ndarray) -> np.ndarray | float:
        """Device minus host time at the given host time(s)."""
        return self.tactile_offset_s + 1e-6 * self.tactile_drift_ppm * (
            np.asarray(t_host_s) - self.tactile_ref_host_s)

    def tactile_to_host(self, t_device_s: Any) -> np.ndarray:
        """Host time at which a BioTac sample stamped `t_device_s` was taken."""
        if not math.isfinite(self.tactile_offset_s) or not math.isfinite(self.tactile_drift_ppm):
            raise DataError("no BioTac clock estimate: estimate_clocks needs tactile frames")
        return _device_to_host(t_device_s, self.tactile_offset_s, self.tactile_drift_ppm,
                               self.tactile_ref_host_s)

    @property
    def has_camera_clock(self) -> bool:
        return (self.camera_clock_source == "fit" and math.isfinite(self.camera_offset_s)
                and math.isfinite(self.camera_drift_ppm))

    def tag_arrivals(self, tags: streams.TagColumns) -> np.ndarray:
        """The tags' host arrival times without the host's delivery delays: read off the camera
        clock's line at their stamps. Tags without a stamp, and all tags while there is no camera
        clock, keep their arrival times."""
        if not self.has_camera_clock:
            return tags.t_host_s
        stamped = np.isfinite(tags.t_device_s)
        return np.where(stamped, _device_to_host(np.where(stamped, tags.t_device_s, 0.0),
                                                 self.camera_offset_s, self.camera_drift_ppm,
                                                 self.camera_ref_host_s), tags.t_host_s)

    def status_arrivals(self, status: streams.StatusColumns) -> np.ndarray:
        """The status reports' host arrival times without the host's reading delays: their
        query's time plus the median round trip. Reports without a query time, and all reports
        while the round trip is unknown, keep their arrival times."""
        if not math.isfinite(self.status_rtt_s):
            return status.t_host_s
        queried = np.isfinite(status.t_query_s)
        return np.where(queried, status.t_query_s + self.status_rtt_s, status.t_host_s)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["warnings"] = list(self.warnings)
        return out

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> ClockEstimates:
        known = {f.name for f in fields(ClockEstimates)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise DataError(f"unknown clock estimate field {unknown[0]!r}")
        kw = dict(data)
        if "warnings" in kw:
            kw["warnings"] = tuple(kw["warnings"])
        for k, v in list(kw.items()):
            if v is None:  # JSON null for nan
                kw[k] = math.nan
        return ClockEstimates(**kw)


def _device_to_host(t_device_s: Any, offset_s: float, drift_ppm: float, ref_host_s: float) -> np.ndarray:
    """Invert device = host + offset + drift * (host - ref)."""
    d = 1e-6 * drift_ppm
    return (np.asarray(t_device_s, dtype=float) - offset_s + d * ref_host_s) / (1.0 + d)


# ------------------------------------------------------------------------------------------
# latency by cross-correlation of displacements


def command_knots(cmd: streams.CommandColumns) -> tuple[np.ndarray, np.ndarray]:
    """The commanded path as piecewise-linear knots (times, positions (K, 2)): each jog segment
    runs from the previous target to its own, ending at its due time and lasting length / feed
    (or until the previous segment's due time if that is later: the machine never runs ahead)."""
    n = len(cmd)
    if n == 0:
        return np.zeros(0), np.zeros((0, 2))
    if n == 1:
        return cmd.t_due_s.copy(), cmd.pos_mm.copy()
    d = np.diff(cmd.pos_mm, axis=0)
    length = np.linalg.norm(d, axis=1)
    feed = cmd.feed_mm_min[1:] / 60.0
    gap = np.diff(cmd.t_due_s)
    dur = np.minimum(np.where(feed > 0, length / np.maximum(feed, 1e-12), gap), gap)
    start = cmd.t_due_s[1:] - dur
    t = np.empty(2 * n - 1)
    p = np.empty((2 * n - 1, 2))
    t[0], p[0] = cmd.t_due_s[0], cmd.pos_mm[0]
    t[1::2], p[1::2] = start, cmd.pos_mm[:-1]
    t[2::2], p[2::2] = cmd.t_due_s[1:], cmd.pos_mm[1:]
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    return t[keep], p[keep]


@dataclass(frozen=True)
class LatencyFit:
    latency_s: float
    corr: float
    lags_s: np.ndarray
    corr_curve: np.ndarray
    ok: bool
    reason: str = ""


def xcorr_latency(t_rec: np.ndarray, pos: np.ndarray, knots_t: np.ndarray, knots_p: np.ndarray,
                  max_latency_s: float, step_s: float, baseline_s: float) -> LatencyFit:
    """Latency of a position stream (arrival times `t_rec`, positions) against a reference path
    (piecewise-linear knots), by normalised cross-correlation of the stream's mean velocity over
    about `baseline_s` (the displacement between records that far apart, so that noise does not
    swamp it) with the reference's mean velocity over the same interval shifted back by the trial
    latency, with a parabolic sub-step peak fit."""
    lags = np.arange(0.0, max_latency_s + step_s / 2, step_s)
    empty = LatencyFit(math.nan, math.nan, lags, np.full(len(lags), np.nan), False)
    if len(t_rec) < 10 or len(knots_t) < 2:
        return LatencyFit(**{**empty.__dict__, "reason": "too few records"})
    period = float(np.median(np.diff(t_rec)))
    k = max(round(baseline_s / max(period, 1e-9)), 1)
    if len(t_rec) <= k + 10:
        return LatencyFit(**{**empty.__dict__, "reason": "too few records"})
    a0, a1 = t_rec[:-k], t_rec[k:]
    dz = pos[k:] - pos[:-k]
    use = (a1 - a0 > 0) & (a1 - a0 <= 1.5 * k * period + 1e-9)
    use &= (a0 - max_latency_s >= knots_t[0]) & (a1 <= knots_t[-1])
    if use.sum() < 10:
        return LatencyFit(**{**empty.__dict__, "reason": "records do not overlap the commands"})
    a0, a1, dz = a0[use], a1[use], dz[use]
    corr = np.empty(len(lags))
    zz = float(np.sum(dz * dz))
    for i, L in enumerate(lags):
        dc = np.stack([np.interp(a1 - L, knots_t, knots_p[:, j])
                       - np.interp(a0 - L, knots_t, knots_p[:, j]) for j in (0, 1)], axis=1)
        cc = float(np.sum(dc * dc))
        corr[i] = float(np.sum(dz * dc)) / math.sqrt(max(zz * cc, 1e-300))
    k = int(np.argmax(corr))
    peak = float(corr[k])
    if k == 0 or k == len(lags) - 1:
        return LatencyFit(float(lags[k]), peak, lags, corr, False,
                          f"correlation peaks at the edge of [0, {max_latency_s}] s")
    y0, y1, y2 = corr[k - 1], corr[k], corr[k + 1]
    den = y0 - 2 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    return LatencyFit(float(lags[k] + frac * step_s), peak, lags, corr, True)


# ------------------------------------------------------------------------------------------
# device clock by quantile regression


@dataclass(frozen=True)
class ClockFit:
    offset_s: float  # device minus host at ref_host_s
    drift_ppm: float
    ref_host_s: float
    delay_median_s: float


def fit_device_clock(t_device_s: np.ndarray, t_host_s: np.ndarray, quantile: float = 0.05,
                     max_drift_ppm: float = 2000.0, min_delay_s: float = 0.0,
                     fit_drift: bool = True, device: str = "tactile") -> ClockFit:
    """Fit host = a + b * device as the `quantile` line of the receive times (see module doc);
    with `fit_drift` False, b = 1 (the offset alone, for a stretch too short to tell a drift).
    `device` names the clock in the errors."""
    from scipy.optimize import minimize_scalar

    d = np.asarray(t_device_s, dtype=float)
    r = np.asarray(t_host_s, dtype=float)
    if len(d) < 10:
        raise DataError(f"need at least 10 {device} frames to fit the device clock, got {len(d)}")
    d_mean = float(d.mean())
    r_mean = float(r.mean())
    dc = d - d_mean
    rc = r - r_mean
    if float(dc.max() - dc.min()) <= 0:
        raise DataError(f"{device} device time stamps are all equal")

    def pinball(b: float) -> float:
        e = rc - b * dc
        a = float(np.quantile(e, quantile))
        u = e - a
        return float(np.sum(np.where(u >= 0, quantile * u, (quantile - 1) * u)))

    m = 1e-6 * max_drift_ppm
    lo, hi = 1.0 / (1.0 + m), 1.0 / (1.0 - m)
    b = 1.0
    if fit_drift:
        res = minimize_scalar(pinball, bounds=(lo, hi), method="bounded",
                              options={"xatol": 1e-11, "maxiter": 500})
        b = float(res.x)
    if abs(1.0 / b - 1.0) > 0.99 * m:
        raise DataError(
            f"{device} clock drift is beyond {max_drift_ppm:g} ppm: device stamps and receive "
            "times do not fit one clock (wrong units, or a jump)"
        )
    e = rc - b * dc
    # the quantile line is that of the receive times; the samples were taken the least
    # transport delay before it
    a = float(np.quantile(e, quantile)) - min_delay_s
    host_at_mean = r_mean + a  # host time of the sample stamped d_mean
    drift = 1.0 / b - 1.0
    delay_med = float(np.median(e - a))
    return ClockFit(offset_s=d_mean - host_at_mean, drift_ppm=1e6 * drift,
                    ref_host_s=host_at_mean, delay_median_s=delay_med)


def fit_camera_clock(tags: Iterable[Any] | streams.TagColumns, config: AlignConfig | None = None,
                     fit_drift: bool = True) -> tuple[dict[str, Any], str | None]:
    """The camera clock's fields of ClockEstimates, fitted to the tags' stamps and arrivals
    (one point per camera frame), and a warning when it cannot be fitted ({} then). A stretch
    under 10 s fits the offset alone: a camera crystal's drift is tens of ppm, a millisecond over
    a minute, which a few seconds cannot resolve."""
    cfg = config or AlignConfig()
    tg = tags if isinstance(tags, streams.TagColumns) else streams.tag_columns(tags)
    stamped = np.isfinite(tg.t_device_s)
    if not stamped.any():
        return {}, None if not len(tg) else "camera clock not fitted: the tags carry no camera stamps"
    _, first = np.unique(tg.frame_index[stamped], return_index=True)  # several tags, one frame
    td, th = tg.t_device_s[stamped][first], tg.t_host_s[stamped][first]
    if len(td) < 10:
        return {}, f"camera clock not fitted: only {len(td)} stamped frames"
    try:
        cf = fit_device_clock(td, th, cfg.camera_quantile, cfg.max_drift_ppm,
                              fit_drift=fit_drift and float(td[-1] - td[0]) >= 10.0, device="camera")
    except DataError as exc:
        return {}, f"camera clock not fitted: {exc}"
    line = _device_to_host(td, cf.offset_s, cf.drift_ppm, cf.ref_host_s)
    return dict(camera_offset_s=cf.offset_s, camera_drift_ppm=cf.drift_ppm,
                camera_ref_host_s=cf.ref_host_s, camera_clock_source="fit",
                camera_late_p95_s=float(np.percentile(th - line, 95)), camera_frames=len(td)), None


def _last_span(records: list[Any], span_s: float) -> list[Any]:
    """The records received within `span_s` of the newest (by host time; the last 100 are
    searched for it, as records come nearly in order)."""
    t_new = max(float(r.t_host_s) for r in records[-100:])
    return [r for r in records if float(r.t_host_s) >= t_new - span_s]


def refit_camera_clock(clocks: ClockEstimates, tags: Iterable[Any], config: AlignConfig | None = None,
                       span_s: float = 60.0) -> ClockEstimates:
    """`clocks` with the camera clock fitted to the tags of the last `span_s` (with
    `camera_time = "device"`); unchanged when it cannot be fitted (no stamps, too few tags)."""
    cfg = config or AlignConfig()
    recs = list(tags)
    if cfg.camera_time != "device" or not recs:
        return clocks
    try:
        fields, _ = fit_camera_clock(_last_span(recs, span_s), cfg)
    except DataError:  # records a tag column refuses: the clocks stay as they were
        return clocks
    return replace(clocks, **fields) if fields else clocks


def fit_status_clock(status: Iterable[Any] | streams.StatusColumns) -> tuple[dict[str, Any], str | None]:
    """The status round trip's fields of ClockEstimates, measured on the reports that carry the
    time of their query, and a warning when there are too few ({} then)."""
    st = status if isinstance(status, streams.StatusColumns) else streams.status_columns(status)
    queried = np.isfinite(st.t_query_s)
    if not queried.any():  # the simulator's reports: lockstep polling delays nothing
        return {}, None
    if queried.sum() < 10:
        return {}, f"status round trip not measured: only {int(queried.sum())} reports paired with their query"
    rtt = st.t_host_s[queried] - st.t_query_s[queried]
    med = float(np.median(rtt))
    return dict(status_rtt_s=med, status_late_p95_s=float(np.percentile(rtt - med, 95)),
                status_queried=int(queried.sum())), None


def refit_status_clock(clocks: ClockEstimates, status: Iterable[Any], config: AlignConfig | None = None,
                       span_s: float = 60.0) -> ClockEstimates:
    """`clocks` with the status round trip measured on the reports of the last `span_s` (with
    `status_time = "query"`); unchanged when it cannot be (no query times, too few reports)."""
    cfg = config or AlignConfig()
    recs = list(status)
    if cfg.status_time != "query" or not recs:
        return clocks
    try:
        fields_, _ = fit_status_clock(_last_span(recs, span_s))
    except DataError:  # records a status column refuses: the clocks stay as they were
        return clocks
    return replace(clocks, **fields_) if fields_ else clocks


# ------------------------------------------------------------------------------------------


def estimate_clocks(commands: Iterable[Any] | None = None, status: Iterable[Any] | None = None,
                    tags: Iterable[Any] | None = None, tactile: Iterable[Any] | None = None,
                    config: AlignConfig | None = None, fit_drift: bool = True) -> ClockEstimates:
    """Estimate the camera latency, the status lag and the BioTac clock of one run.

    Any stream may be empty or None; what cannot be estimated gets the nominal value from
    `config` (latencies) or stays nan (tactile clock), with the reason in `warnings`. With
    `fit_drift` False the BioTac clock's offset alone is fitted, its drift 0 (`fit_device_clock`).
    With `camera_time = "device"` the camera clock is fitted too (`fit_camera_clock`) and the
    camera latency is measured from the tags' undelayed arrivals."""
    cfg = config or AlignConfig()
    cmd = commands if isinstance(commands, streams.CommandColumns) \
        else streams.command_columns(commands)
    st = status if isinstance(status, streams.StatusColumns) else streams.status_columns(status)
    tg = tags if isinstance(tags, streams.TagColumns) else streams.tag_columns(tags)
    tac = tactile if isinstance(tactile, streams.TactileColumns) \
        else streams.tactile_columns(tactile, cfg.clock_jump_s)
    streams.check_overlap({"commands": cmd.t_due_s, "status": st.t_host_s, "tags": tg.t_host_s,
                           "tactile": tac.t_host_s})
    warnings: list[str] = []
    kt, kp = command_knots(cmd)
    travel = float(np.sum(np.linalg.norm(np.diff(kp, axis=0), axis=1))) if len(kp) > 1 else 0.0
    have_ref = travel >= cfg.min_motion_mm
    if len(cmd) and not have_ref:
        warnings.append(f"commanded travel {travel:.1f} mm is below min_motion_mm: "
                        "latencies not estimated")

    # the status round trip, then the status lag against the commands
    st_clock: dict[str, Any] = {}
    if cfg.status_time == "query" and len(st):
        st_clock, why = fit_status_clock(st)
        if why:
            warnings.append(why)
    t_status = ClockEstimates(**st_clock).status_arrivals(st)
    st_lag, st_src, st_corr = cfg.status_lag_s, "nominal", math.nan
    if len(st) and have_ref:
        fit = xcorr_latency(t_status, st.pos_mm, kt, kp, cfg.max_latency_s, cfg.latency_step_s,
                            cfg.xcorr_baseline_s)
        st_corr = fit.corr
        if fit.ok and fit.corr >= cfg.min_correlation:
            st_lag, st_src = fit.latency_s, "xcorr"
        else:
            warnings.append(f"status lag not estimated ({fit.reason or 'weak correlation'}, "
                            f"peak {fit.corr:.2f}): nominal {cfg.status_lag_s} s used")
    elif not len(st):
        st_src = "none" if not len(st) else st_src

    # the camera clock, then its latency against the commands, or against the status reports
    cam_clock: dict[str, Any] = {}
    if cfg.camera_time == "device" and len(tg):
        cam_clock, why = fit_camera_clock(tg, cfg, fit_drift)
        if why:
            warnings.append(why)
    t_tags = ClockEstimates(**cam_clock).tag_arrivals(tg)
    cam_lat, cam_src, cam_corr = cfg.camera_latency_s, "nominal", math.nan
    if len(tg):
        ref_t, ref_p = (kt, kp) if have_ref else (np.zeros(0), np.zeros((0, 2)))
        if not have_ref and len(st) > 10:
            ref_t, ref_p = t_status - st_lag, st.pos_mm
            travel_st = float(np.sum(np.linalg.norm(np.diff(ref_p, axis=0), axis=1)))
            if travel_st < cfg.min_motion_mm:
                ref_t, ref_p = np.zeros(0), np.zeros((0, 2))
        if len(ref_t) >= 2:
            fit = xcorr_latency(t_tags, tg.pos_mm, ref_t, ref_p, cfg.max_latency_s,
                                cfg.latency_step_s, cfg.xcorr_baseline_s)
            cam_corr = fit.corr
            if fit.ok and fit.corr >= cfg.min_correlation:
                cam_lat, cam_src = fit.latency_s, "xcorr"
            else:
                warnings.append(f"camera latency not estimated ({fit.reason or 'weak correlation'}"
                                f", peak {fit.corr:.2f}): nominal {cfg.camera_latency_s} s used")
        else:
            warnings.append("camera latency not estimated (no moving reference): nominal "
                            f"{cfg.camera_latency_s} s used")
    else:
        cam_src = "none"

    # BioTac clock
    kw: dict[str, Any] = {}
    if len(tac) >= 10:
        cf = fit_device_clock(tac.t_device_s, tac.t_host_s, cfg.tactile_quantile,
                              cfg.max_drift_ppm, cfg.tactile_min_delay_s, fit_drift=fit_drift)
        kw = dict(tactile_offset_s=cf.offset_s, tactile_drift_ppm=cf.drift_ppm,
                  tactile_ref_host_s=cf.ref_host_s, tactile_source="fit",
                  tactile_delay_median_s=cf.delay_median_s, tactile_frames=len(tac))
    elif len(tac):
        warnings.append(f"only {len(tac)} tactile frames: BioTac clock not estimated")

    return ClockEstimates(
        camera_latency_s=cam_lat, camera_latency_source=cam_src, camera_latency_corr=cam_corr,
        status_lag_s=st_lag if len(st) else cfg.status_lag_s,
        status_lag_source=st_src if len(st) else "none", status_lag_corr=st_corr,
        warnings=tuple(warnings), **kw, **cam_clock, **st_clock,
    )


# ------------------------------------------------------------------------------------------
# a re-estimate must not move the labels by more than the filter is unsure of them


@dataclass(frozen=True)
class LatencyCheck:
    """How far a latency re-estimate would move an episode's labels, and whether it was taken."""

    shift_rms_mm: float  # rms displacement of the labels, new latencies against the old
    sd_rms_mm: float  # rms of the filter's position s.d. at the same times
    accepted: bool
    reason: str = ""


def guard_latencies(old: ClockEstimates, new: ClockEstimates, status: Iterable[Any] | None,
                    tags: Iterable[Any] | None, t_host_s: np.ndarray,
                    config: AlignConfig | None = None,
                    commands: Iterable[Any] | None = None) -> tuple[ClockEstimates, LatencyCheck]:
    """Keep `new`'s latencies only if they move the labels at `t_host_s` by at most the filter's
    own uncertainty there (rms against rms); otherwise keep `old`'s latencies (the rest of `new`,
    the BioTac and camera clocks, is kept either way) and say why.

    Both alignments are the offline smoother over the same records (`smooth`), one with each
    pair of latencies, so the shift is what the labels would really move by, whatever the
    weights of the streams in the fusion. A latency that is right moves labels by little (the
    filter already fits the records); one fitted against a reference the machine does not follow
    (GRBL's jog due times, which it runs ~0.1 s behind) moves them by the speed times the error."""
    from hapctl.align.kalman import smooth

    cfg = config or AlignConfig()
    t = np.asarray(t_host_s, dtype=float)

    def moved(a: float, b: float) -> bool:
        return math.isfinite(a) and math.isfinite(b) and abs(a - b) > 1e-12

    if not (moved(old.camera_latency_s, new.camera_latency_s)
            or moved(old.status_lag_s, new.status_lag_s)):
        return new, LatencyCheck(0.0, math.nan, True, "latencies unchanged")
    if len(t) == 0:
        return new, LatencyCheck(math.nan, math.nan, True, "no samples to check against")
    cmd = commands if cfg.use_commands else None
    before = replace(new, camera_latency_s=old.camera_latency_s, status_lag_s=old.status_lag_s)
    try:  # the same clocks, the latencies alone differ
        a = smooth(cmd, status, tags, cfg, before)
        b = smooth(cmd, status, tags, cfg, new)
    except DataError as exc:
        return new, LatencyCheck(math.nan, math.nan, True, f"not checked: {exc}")
    pa, cov = a.position_at(t)
    pb, _ = b.position_at(t)
    shift = float(np.sqrt(np.mean(np.sum((pb - pa) ** 2, axis=1))))
    sd = float(np.sqrt(np.mean(np.maximum(np.linalg.eigvalsh(cov)[:, -1], 0.0))))
    if shift <= sd:
        return new, LatencyCheck(shift, sd, True)
    why = (f"latency re-estimate rejected: camera {new.camera_latency_s:.4f} s, status "
           f"{new.status_lag_s:.4f} s would move the labels by {shift:.2f} mm rms, more than the "
           f"filter's {sd:.2f} mm; kept camera {old.camera_latency_s:.4f} s, status "
           f"{old.status_lag_s:.4f} s")
    kept = replace(new, camera_latency_s=old.camera_latency_s,
                   camera_latency_source=old.camera_latency_source,
                   camera_latency_corr=old.camera_latency_corr, status_lag_s=old.status_lag_s,
                   status_lag_source=old.status_lag_source, status_lag_corr=old.status_lag_corr,
                   warnings=(*new.warnings, why))
    return kept, LatencyCheck(shift, sd, False, why)
