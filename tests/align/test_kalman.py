"""The Kalman fusion: model matrices, convergence, smoothing, replay, order independence."""

from __future__ import annotations

import math
import random
from typing import Literal

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise

from hapctl.align import AlignConfig, Aligner, ClockEstimates, estimate_clocks, kinsim, smooth
from hapctl.align.kalman import CAMERA, Measurements, StateModel, run_filter
from hapctl.errors import DataError


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


@pytest.mark.parametrize("model", ["ca", "cv"])
def test_F_and_Q_match_filterpy_and_compose(model: Literal["ca", "cv"]) -> None:
    cfg = AlignConfig(motion_model=model)
    m = StateModel(cfg)
    o = m.order
    for dt in (0.001, 0.033, 0.5):
        q = Q_continuous_white_noise(dim=o, dt=dt, spectral_density=m.q, block_size=2,
                                     order_by_dim=True)
        assert np.allclose(m.Q(dt)[: 2 * o, : 2 * o], q, rtol=1e-12, atol=1e-15)
        assert np.isclose(m.Q(dt)[2 * o, 2 * o], cfg.status_bias_walk_mm2_s * dt)
    a, b = 0.013, 0.041
    assert np.allclose(m.F(a + b), m.F(b) @ m.F(a))
    # exact discretisation: Q(a + b) = F(b) Q(a) F(b)' + Q(b)
    assert np.allclose(m.Q(a + b), m.F(b) @ m.Q(a) @ m.F(b).T + m.Q(b), rtol=1e-10, atol=1e-14)
    assert m.F(np.array([a, b])).shape == (2, m.dim, m.dim)


def _cv_tags(rng: np.random.Generator, v=(40.0, -25.0), sigma=0.3, latency=0.05, n=300):
    from hapctl.align.kinsim import SimTag

    t_exp = np.arange(n) / 30.0
    p = np.array([20.0, 100.0]) + t_exp[:, None] * np.array(v)
    z = p + rng.normal(0, sigma, p.shape)
    tags = [SimTag(float(t + latency), math.nan, i, float(x), float(y), 0)
            for i, (t, (x, y)) in enumerate(zip(t_exp, z, strict=True))]
    return tags, t_exp, p


def test_constant_velocity_estimate_converges_to_truth(rng: np.random.Generator) -> None:
    """Camera only, a constant-velocity model with little process noise: the forward filter's
    error shrinks well below the camera noise, and the velocity converges to the truth."""
    tags, t_exp, p = _cv_tags(rng)
    cfg = AlignConfig(motion_model="cv", accel_psd_mm2_s3=0.01, status_bias_sd_mm=0.0)
    clocks = ClockEstimates(camera_latency_s=0.05)
    track = smooth(tags=tags, config=cfg, clocks=clocks)
    mean, cov = track.filtered_position_at(t_exp)
    err = np.linalg.norm(mean - p, axis=1)
    early, late = err[5:35].mean(), err[-60:].mean()
    assert late < 0.1  # the camera has 0.3 mm per axis
    assert late < 0.5 * early
    sd = np.sqrt(cov[:, 0, 0])
    assert sd[-1] < 0.5 * sd[10]
    x, _ = track.state_at(t_exp[-1:])
    model = track.model
    assert np.allclose(x[0, model.iv], [40.0, -25.0], atol=1.0)
    # the smoothed estimate is better still
    ms, _ = track.position_at(t_exp)
    assert _rmse(ms[30:], p[30:]) < _rmse(mean[30:], p[30:])


def test_camera_measurement_uses_exposure_time_not_arrival(rng: np.random.Generator) -> None:
    tags, t_exp, p = _cv_tags(rng, latency=0.08)
    cfg = AlignConfig(motion_model="cv", accel_psd_mm2_s3=0.01, status_bias_sd_mm=0.0)
    right = smooth(tags=tags, config=cfg, clocks=ClockEstimates(camera_latency_s=0.08))
    wrong = smooth(tags=tags, config=cfg, clocks=ClockEstimates(camera_latency_s=0.0))
    err_right = _rmse(right.position_at(t_exp[30:])[0], p[30:])
    err_wrong = _rmse(wrong.position_at(t_exp[30:])[0], p[30:])
    assert err_right < 0.1
    assert err_wrong > 3.0  # 0.08 s * 47 mm/s


def test_estimate_between_nodes_equals_an_extra_node(episode: kinsim.Episode) -> None:
    """The closed-form estimate at a time between nodes equals the smoother with an extra node
    there (a camera measurement with practically infinite noise)."""
    cfg = AlignConfig()
    clocks = ClockEstimates.nominal(cfg)
    track = smooth(episode.commands[:150], episode.status[:120], episode.tags[:180], cfg, clocks)
    t_q = np.array([3.0123, 4.5678])
    direct, cov = track.position_at(t_q)
    meas = track.measurements
    dummy = 99  # a kind of its own: a camera-like position measurement without information
    big = Measurements(t_q, np.full(2, dummy), np.zeros((2, 2)), np.array([-1.0, -2.0]))
    model = StateModel(cfg)
    model.H[dummy] = model.H[CAMERA]
    model.sigma[dummy] = 1e7
    model.timing[dummy] = 0.0
    nodes = run_filter(model, Measurements.concat([meas, big]), None)
    from hapctl.align.kalman import rts

    xs, Ps = rts(model, nodes)
    k = np.searchsorted(nodes.t, t_q)
    assert np.allclose(nodes.t[k], t_q)
    assert np.allclose(xs[k][:, model.ip], direct, atol=1e-6)
    assert np.allclose(Ps[k][:, model.ip][:, :, model.ip], cov, atol=1e-8)


def test_rts_smoother_beats_the_forward_filter(episode: kinsim.Episode) -> None:
    clocks = estimate_clocks(episode.commands, episode.status, episode.tags, episode.tactile)
    track = smooth(episode.commands, episode.status, episode.tags, AlignConfig(), clocks)
    t = episode.tactile_true_host_s[200:-50]
    truth = episode.truth_at(t)
    smoothed = _rmse(track.position_at(t)[0], truth)
    forward = _rmse(track.filtered_position_at(t)[0], truth)
    assert smoothed < 0.15
    assert smoothed < 0.6 * forward


def _shuffled_with_duplicates(records: list, rnd: random.Random) -> list:
    out = list(records) + rnd.sample(list(records), k=len(records) // 10)
    rnd.shuffle(out)
    return out


def test_out_of_order_and_duplicates_give_the_sorted_answer(episode: kinsim.Episode) -> None:
    cfg = AlignConfig()
    clocks = ClockEstimates.nominal(cfg)
    t = np.linspace(1.0, 19.0, 500)
    ref = smooth(episode.commands, episode.status, episode.tags, cfg, clocks).position_at(t)
    rnd = random.Random(3)
    shuffled = smooth(_shuffled_with_duplicates(episode.commands, rnd),
                      _shuffled_with_duplicates(episode.status, rnd),
                      _shuffled_with_duplicates(episode.tags, rnd), cfg, clocks).position_at(t)
    assert np.array_equal(ref[0], shuffled[0]) and np.array_equal(ref[1], shuffled[1])
    # online, in shuffled chunks with duplicates across chunks: the same answer once all is in
    al = Aligner(cfg, clocks)
    streams = [_shuffled_with_duplicates(episode.commands, rnd),
               _shuffled_with_duplicates(episode.status, rnd),
               _shuffled_with_duplicates(episode.tags, rnd)]
    for k in range(0, max(len(s) for s in streams), 400):
        al.add(commands=streams[0][k:k + 400], status=streams[1][k:k + 400],
               tags=streams[2][k:k + 400])
    online = al.position_at(t)
    assert np.allclose(online[0], ref[0], atol=1e-8)
    assert np.allclose(online[1], ref[1], atol=1e-10)
    assert al.replays > 0


def test_online_in_arrival_order_equals_offline_and_replays_late_frames(
        episode: kinsim.Episode) -> None:
    cfg = AlignConfig()
    clocks = estimate_clocks(episode.commands, episode.status, episode.tags)
    al = Aligner(cfg, clocks)
    recs = sorted([("c", r) for r in episode.commands] + [("s", r) for r in episode.status]
                  + [("g", r) for r in episode.tags], key=lambda kr: kr[1].t_host_s)
    for k in range(0, len(recs), 25):
        chunk = recs[k:k + 25]
        al.add(commands=[r for kind, r in chunk if kind == "c"],
               status=[r for kind, r in chunk if kind == "s"],
               tags=[r for kind, r in chunk if kind == "g"])
    # camera frames are 50 ms late and commands early: the buffer had to replay
    assert al.replays > 10
    t = np.linspace(0.5, 19.5, 300)
    off = smooth(episode.commands, episode.status, episode.tags, cfg, clocks).position_at(t)
    on = al.position_at(t)
    assert np.allclose(on[0], off[0], atol=1e-8)


def test_fixed_lag_estimate_is_close_to_the_smoother(episode: kinsim.Episode) -> None:
    cfg = AlignConfig()
    clocks = estimate_clocks(episode.commands, episode.status, episode.tags)
    al = Aligner(cfg, clocks)
    t_ask = np.arange(2.0, 18.0, 0.01)
    est = np.full((len(t_ask), 2), np.nan)
    now = 0.0
    while now < 19.9:
        now += 0.1
        al.add(commands=[c for c in episode.commands if now - 0.1 < c.t_host_s <= now],
               status=[s for s in episode.status if now - 0.1 < s.t_host_s <= now],
               tags=[g for g in episode.tags if now - 0.1 < g.t_host_s <= now])
        sel = np.flatnonzero(np.isnan(est[:, 0]) & (t_ask <= now - cfg.lag_s))
        if len(sel):
            est[sel] = al.position_at(t_ask[sel])[0]
    truth = episode.truth_at(t_ask)
    off = smooth(episode.commands, episode.status, episode.tags, cfg, clocks).position_at(t_ask)
    assert _rmse(est, truth) < 0.2
    assert _rmse(est, truth) < 1.3 * _rmse(off[0], truth)


def test_history_is_pruned_and_old_queries_refused(episode: kinsim.Episode) -> None:
    cfg = AlignConfig(history_s=3.0, lag_s=0.3)
    clocks = ClockEstimates.nominal(cfg)
    al = Aligner(cfg, clocks)
    for k in range(20):
        lo, hi = k * 1.0, (k + 1) * 1.0
        al.add(commands=[c for c in episode.commands if lo < c.t_host_s <= hi],
               status=[s for s in episode.status if lo < s.t_host_s <= hi],
               tags=[g for g in episode.tags if lo < g.t_host_s <= hi])
    with pytest.raises(DataError, match="older than the online history"):
        al.position_at(np.array([2.0]))
    t = np.linspace(18.0, 19.5, 50)
    truth = episode.truth_at(t)
    assert _rmse(al.position_at(t)[0], truth) < 0.2
    before = al.late_dropped
    al.add(tags=episode.tags[:5])  # far older than the history: counted, not applied
    assert al.late_dropped == before + 5


def test_works_without_camera() -> None:
    ep = kinsim.simulate(kinsim.KinSimParams(duration_s=20.0, calibration_sd_mm=0.0), seed=9)
    clocks = estimate_clocks(ep.commands, ep.status, None, ep.tactile)
    assert clocks.camera_latency_source == "none"
    assert abs(clocks.status_lag_s - 0.04) < 0.002
    track = smooth(ep.commands, ep.status, None, AlignConfig(), clocks)
    t = ep.tactile_true_host_s[100:-50]
    assert _rmse(track.position_at(t)[0], ep.truth_at(t)) < 0.15
    # status alone (no commands) still works
    track2 = smooth(None, ep.status, None, AlignConfig(), clocks)
    assert _rmse(track2.position_at(t)[0], ep.truth_at(t)) < 0.3


def test_host_clock_far_from_zero(episode_far: kinsim.Episode) -> None:
    ep = episode_far
    clocks = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile)
    assert abs(clocks.camera_latency_s - 0.05) < 0.003
    track = smooth(ep.commands, ep.status, ep.tags, AlignConfig(), clocks)
    t = ep.tactile_true_host_s[100:-50]
    assert _rmse(track.position_at(t)[0], ep.truth_at(t)) < 0.15


def test_bad_input_is_rejected(episode: kinsim.Episode) -> None:
    from dataclasses import replace

    cfg = AlignConfig()
    with pytest.raises(DataError, match="nothing to align"):
        smooth([], [], [], cfg)
    bad = list(episode.tags[:50])
    bad[7] = replace(bad[7], x_mm=math.nan)
    with pytest.raises(DataError, match=r"tags record 7: x_mm is not finite"):
        smooth(tags=bad)
    clash = [*episode.status[:50], replace(episode.status[10], x_mm=0.0)]
    with pytest.raises(DataError, match="same t_host_s"):
        smooth(status=clash)
    shifted = [replace(s, t_host_s=s.t_host_s + 1000.0) for s in episode.status]
    with pytest.raises(DataError, match="do not overlap"):
        smooth(episode.commands, shifted, episode.tags)
    track = smooth(status=episode.status)
    with pytest.raises(DataError, match="NaN"):
        track.position_at(np.array([1.0, math.nan]))
    with pytest.raises(DataError, match="no data yet"):
        Aligner(cfg).position_at(np.array([1.0]))
    with pytest.raises(DataError, match="status record 0 lacks field 't_host_s'"):
        smooth(status=[object()])
