"""`hapctl bench align`: alignment quality on a simulated 60 s episode (hapctl.align.kinsim).

Per episode:
- clocks from `estimate_clocks` over the whole episode (offline) and over the first `warmup_s`
  only (online, as a loop that calibrates while it starts);
- offline: `smooth` + `make_windows`; rmse of the window positions (2-D error, all windows,
  flagged ones included) against the true carriage position at the true sample times;
- online: an `Aligner` fed every `step_s` with the records received by then; each sample's
  position is taken once it is `lag_s` old (the fixed-lag estimate), rmse over samples after the
  warm-up;
- forward filter only (causal, no smoothing) for comparison;
- naive: the camera frame nearest by arrival time to each BioTac frame's receive time;
- no camera: status and commands only.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from hapctl.align import kinsim
from hapctl.align.clocks import ClockEstimates, estimate_clocks
from hapctl.align.config import AlignConfig
from hapctl.align.kalman import Aligner, smooth
from hapctl.align.windows import make_windows, range_normaliser


def _rmse(est: np.ndarray, truth: np.ndarray) -> float:
    e = np.sum((est - truth) ** 2, axis=1)
    return float(math.sqrt(np.mean(e))) if len(e) else math.nan


def _upto(records: list, t: float) -> int:
    lo, hi = 0, len(records)
    while lo < hi:
        mid = (lo + hi) // 2
        if records[mid].t_host_s <= t:
            lo = mid + 1
        else:
            hi = mid
    return lo


def run_online(ep: kinsim.Episode, config: AlignConfig, clocks: ClockEstimates,
               t_sample: np.ndarray, step_s: float = 0.1) -> tuple[np.ndarray, float, Aligner]:
    """Feed the episode's records to an Aligner in arrival order, `step_s` at a time; each sample
    time gets the estimate available when it is `config.lag_s` old. Returns (N, 2) positions
    (nan where never asked), the processing time, and the aligner."""
    al = Aligner(config, clocks)
    est = np.full((len(t_sample), 2), np.nan)
    done = np.zeros(len(t_sample), dtype=bool)
    ic = is_ = ig = 0
    t0 = ep.params.host_t0_s
    now = t0
    spent = 0.0
    while now < t0 + ep.params.duration_s + config.lag_s + step_s:
        now += step_s
        jc, js, jg = _upto(ep.commands, now), _upto(ep.status, now), _upto(ep.tags, now)
        tic = time.perf_counter()
        al.add(commands=ep.commands[ic:jc], status=ep.status[is_:js], tags=ep.tags[ig:jg])
        ic, is_, ig = jc, js, jg
        ask = np.flatnonzero(~done & (t_sample <= now - config.lag_s))
        if len(ask) and math.isfinite(al.newest_s):
            est[ask] = al.position_at(t_sample[ask])[0]
            done[ask] = True
        spent += time.perf_counter() - tic
    return est, spent, al


def run_episode(seed: int = 0, duration_s: float = 60.0, warmup_s: float = 15.0,
                config: AlignConfig | None = None) -> dict[str, Any]:
    cfg = config or AlignConfig()
    params = kinsim.KinSimParams(duration_s=duration_s)
    ep = kinsim.simulate(params, seed=seed)
    p = ep.params
    t_dev = np.array([f.t_device_s for f in ep.tactile])
    t_true = ep.tactile_true_host_s

    tic = time.perf_counter()
    clocks = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile, cfg)
    t_clocks = time.perf_counter() - tic
    tic = time.perf_counter()
    track = smooth(ep.commands, ep.status, ep.tags, cfg, clocks)
    t_smooth = time.perf_counter() - tic
    samples = make_windows(ep.tactile, track, clocks, range_normaliser(), cfg)
    # sample i of the windows is frame i + 2 (stride 1)
    idx = np.arange(2, len(ep.tactile), cfg.window_stride)
    truth = ep.truth_at(t_true[idx])
    rmse = _rmse(samples.c, truth)
    rmse_usable = _rmse(samples.c[samples.usable], truth[samples.usable])
    err_axis = np.sqrt(np.mean((samples.c - truth) ** 2, axis=0))
    filt, _ = track.filtered_position_at(samples.t_host_s)
    rmse_filtered = _rmse(filt, truth)
    pred_sd = float(np.sqrt(np.mean(samples.cov[:, 0, 0] + samples.cov[:, 1, 1])))

    # naive: nearest camera frame by arrival time, no latency or clock handling
    cam_t = np.array([g.t_host_s for g in ep.tags])
    cam_p = np.array([[g.x_mm, g.y_mm] for g in ep.tags])
    recv = np.array([f.t_host_s for f in ep.tactile])[idx]
    j = np.clip(np.searchsorted(cam_t, recv), 1, len(cam_t) - 1)
    j = np.where(np.abs(cam_t[j - 1] - recv) <= np.abs(cam_t[j] - recv), j - 1, j)
    rmse_naive = _rmse(cam_p[j], truth)

    # online: clocks from the warm-up only
    w_end = p.host_t0_s + warmup_s
    clocks_w = estimate_clocks([c for c in ep.commands if c.t_host_s <= w_end],
                               [s for s in ep.status if s.t_host_s <= w_end],
                               [g for g in ep.tags if g.t_host_s <= w_end],
                               [f for f in ep.tactile if f.t_host_s <= w_end], cfg)
    t_on = clocks_w.tactile_to_host(t_dev[idx])
    est_on, t_online, al = run_online(ep, cfg, clocks_w, t_on)
    after = (t_true[idx] > w_end) & np.all(np.isfinite(est_on), axis=1)
    rmse_online = _rmse(est_on[after], truth[after])

    # without a camera
    clocks_nc = estimate_clocks(ep.commands, ep.status, None, ep.tactile, cfg)
    track_nc = smooth(ep.commands, ep.status, None, cfg, clocks_nc)
    m_nc, _ = track_nc.position_at(clocks_nc.tactile_to_host(t_dev[idx]))
    rmse_nocam = _rmse(m_nc, truth)

    true_host = ep.tactile_device_to_host(t_dev)
    clock_err = clocks.tactile_to_host(t_dev) - true_host
    off_est_t0 = float(clocks.tactile_offset_at(p.host_t0_s))
    return {
        "seed": seed,
        "duration_s": duration_s,
        "rmse_mm": rmse,
        "online_rmse_mm": rmse_online,
        "filtered_rmse_mm": rmse_filtered,
        "naive_rmse_mm": rmse_naive,
        "no_camera_rmse_mm": rmse_nocam,
        "rmse_usable_mm": rmse_usable,
        "rmse_axis_mm": err_axis.tolist(),
        "predicted_sd_mm": pred_sd,
        "naive_over_rmse": rmse_naive / rmse,
        "camera_sigma_mm": p.camera_sigma_mm,
        "latency_true_ms": 1e3 * p.camera_latency_s,
        "latency_est_ms": 1e3 * clocks.camera_latency_s,
        "latency_online_est_ms": 1e3 * clocks_w.camera_latency_s,
        "status_lag_true_ms": 1e3 * p.status_lag_s,
        "status_lag_est_ms": 1e3 * clocks.status_lag_s,
        "clock_offset_true_ms": 1e3 * p.tactile_offset_s,
        "clock_offset_est_ms": 1e3 * off_est_t0,
        "clock_offset_err_ms": 1e3 * float(np.max(np.abs(clock_err))),
        "clock_drift_true_ppm": p.tactile_drift_ppm,
        "clock_drift_est_ppm": clocks.tactile_drift_ppm,
        "samples": len(samples),
        "usable": int(samples.usable.sum()),
        "flags": samples.flag_counts(),
        "online_samples": int(after.sum()),
        "online_replays": al.replays,
        "clock_warnings": list(clocks.warnings),
        "time_clocks_s": t_clocks,
        "time_smooth_s": t_smooth,
        "time_online_per_s_of_data": t_online / duration_s,
    }


TARGETS = (
    ("offline rmse_mm <= camera_sigma_mm / 2", lambda r: r["rmse_mm"] <= r["camera_sigma_mm"] / 2),
    ("online_rmse_mm <= camera_sigma_mm", lambda r: r["online_rmse_mm"] <= r["camera_sigma_mm"]),
    ("naive_rmse_mm / rmse_mm >= 5", lambda r: r["naive_over_rmse"] >= 5),
    ("|latency_est - latency_true| <= 3 ms",
     lambda r: abs(r["latency_est_ms"] - r["latency_true_ms"]) <= 3),
    ("clock_offset_err_ms <= 2", lambda r: r["clock_offset_err_ms"] <= 2),
)


def run_benchmark(seeds: int = 1, seed0: int = 0, duration_s: float = 60.0,
                  config: AlignConfig | None = None) -> dict[str, Any]:
    """Run `seeds` episodes (seeds seed0, seed0+1, ...). The headline figures are those of the
    first episode; with more than one, `per_seed` lists all and `median`/`worst` summarise."""
    runs = [run_episode(seed0 + k, duration_s, config=config) for k in range(seeds)]
    out = dict(runs[0])
    out["targets"] = {name: bool(f(runs[0])) for name, f in TARGETS}
    out["all_targets_met"] = all(out["targets"].values())
    if seeds > 1:
        keys = ("rmse_mm", "online_rmse_mm", "naive_rmse_mm", "latency_est_ms",
                "clock_offset_err_ms", "naive_over_rmse")
        out["median"] = {k: float(np.median([r[k] for r in runs])) for k in keys}
        out["worst"] = {
            "rmse_mm": max(r["rmse_mm"] for r in runs),
            "online_rmse_mm": max(r["online_rmse_mm"] for r in runs),
            "latency_err_ms": max(abs(r["latency_est_ms"] - r["latency_true_ms"]) for r in runs),
            "clock_offset_err_ms": max(r["clock_offset_err_ms"] for r in runs),
            "naive_over_rmse": min(r["naive_over_rmse"] for r in runs),
        }
        out["targets_met_per_seed"] = [all(f(r) for _, f in TARGETS) for r in runs]
        out["per_seed"] = [{k: r[k] for k in ("seed", *keys)} for r in runs]
    out["note"] = ("kinematic simulation (hapctl.align.kinsim), not PyBullet; timings are wall "
                   "times on a shared machine")
    return out


def with_overrides(config: AlignConfig, **kw: Any) -> AlignConfig:
    return replace(config, **kw)
