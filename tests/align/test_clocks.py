"""Latency and clock estimation: injected latencies and drifting clocks are recovered."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hapctl.align import AlignConfig, ClockEstimates, estimate_clocks, kinsim
from hapctl.align.clocks import command_knots, fit_device_clock, xcorr_latency
from hapctl.align.streams import command_columns, tactile_columns
from hapctl.errors import DataError
from tests.align.labels import fused_label_rms


def test_xcorr_recovers_a_known_delay_on_exact_data() -> None:
    """Known answer: a smooth reference path and the same path seen 37.3 ms late at 30 Hz."""
    tk = np.arange(0.0, 30.0, 0.01)
    pk = np.column_stack([50 + 40 * np.sin(0.9 * tk) + 10 * np.sin(2.3 * tk),
                          60 + 30 * np.cos(0.7 * tk)])
    t_exp = np.arange(1.0, 29.0, 1 / 30)
    pos = np.column_stack([np.interp(t_exp, tk, pk[:, i]) for i in (0, 1)])
    fit = xcorr_latency(t_exp + 0.0373, pos, tk, pk, 0.3, 0.002, 0.4)
    assert fit.ok
    assert fit.latency_s == pytest.approx(0.0373, abs=1e-4)
    assert fit.corr > 0.999


@pytest.mark.parametrize(("cam_s", "status_s"), [(0.083, 0.027), (0.02, 0.11)])
def test_injected_latencies_are_recovered(cam_s: float, status_s: float) -> None:
    params = kinsim.KinSimParams(duration_s=20.0, camera_latency_s=cam_s, status_lag_s=status_s,
                                 camera_clock_offset_s=1815.4, camera_clock_drift_ppm=-25.0)
    ep = kinsim.simulate(params, seed=21)
    ck = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile)
    assert ck.camera_latency_source == "xcorr" and ck.status_lag_source == "xcorr"
    assert ck.camera_latency_s == pytest.approx(cam_s, abs=0.0015)
    assert ck.status_lag_s == pytest.approx(status_s, abs=0.001)
    assert ck.camera_clock_source == "fit"
    assert ck.warnings == ()


def _tag_timing(ep: kinsim.Episode, ck: ClockEstimates, config: AlignConfig) -> np.ndarray:
    """Error of the tags' effective times (as the filter uses them) against the true exposures."""
    from hapctl.align.kalman import CAMERA, sensor_measurements
    from hapctl.align.streams import status_columns, tag_columns

    p = ep.params
    tg = tag_columns(ep.tags)
    meas = sensor_measurements(status_columns(()), tg, ck, config)
    exposure = p.host_t0_s + (tg.t_device_s - p.camera_clock_offset_s) / (1 + 1e-6 * p.camera_clock_drift_ppm)
    return np.sort(meas.t[meas.kind == CAMERA]) - np.sort(exposure)


def test_camera_stamps_undo_a_starved_hosts_delivery_delays() -> None:
    """A fifth of the frames reach the host up to 0.1 s late (its reader starved by the training;
    a late frame holds up those behind it). Timed by their arrivals, the tags are 20 ms off in
    rms, and the labels fused from them and the status reports 2.5x as far from the truth; timed
    by the camera's stamps through the fitted camera clock, the tags are within a millisecond and
    the labels as good as on an idle host."""

    def run(stall: float, camera_time: str) -> tuple[float, float, ClockEstimates]:
        p = kinsim.KinSimParams(duration_s=30.0, camera_clock_offset_s=1815.4,
                                camera_clock_drift_ppm=-25.0, camera_stall_prob=stall)
        ep = kinsim.simulate(p, seed=1)
        cfg = AlignConfig(camera_time=camera_time, use_commands=False)  # type: ignore[arg-type]
        label_rms, ck = fused_label_rms(ep, cfg)
        return float(np.sqrt(np.mean(_tag_timing(ep, ck, cfg) ** 2))), label_rms, ck

    idle_t, idle_mm, ck_idle = run(0.0, "device")
    arr_t, arr_mm, ck_arr = run(0.2, "arrival")
    dev_t, dev_mm, ck_dev = run(0.2, "device")
    assert ck_dev.camera_clock_source == "fit" and ck_arr.camera_clock_source == "none"
    assert ck_dev.camera_drift_ppm == pytest.approx(-25.0, abs=20.0)  # 0.6 ms over the 30 s
    # how late the host delivered, reported with the clock
    assert ck_idle.camera_late_p95_s < 0.003 < 0.03 < ck_dev.camera_late_p95_s
    assert dev_t < 1e-3 and idle_t < 1e-3
    assert arr_t > 0.01
    assert dev_mm < 1.1 * idle_mm and dev_mm < 0.12
    assert arr_mm > 2.0 * dev_mm, (arr_mm, dev_mm)


def test_tags_without_stamps_keep_their_arrivals(episode: kinsim.Episode) -> None:
    """The benchmark's camera gives no stamps (a capture backend without them): no camera clock,
    a warning, and the tags timed by their arrivals as before; with `camera_time = "arrival"`
    a fitted clock is not used."""
    from hapctl.align.kalman import CAMERA, sensor_measurements
    from hapctl.align.streams import status_columns, tag_columns

    ck = estimate_clocks(episode.commands, episode.status, episode.tags, episode.tactile)
    assert ck.camera_clock_source == "none" and not ck.has_camera_clock
    assert any("no camera stamps" in w for w in ck.warnings)
    tg = tag_columns(episode.tags)
    np.testing.assert_array_equal(ck.tag_arrivals(tg), tg.t_host_s)
    p = kinsim.KinSimParams(duration_s=10.0, camera_clock_offset_s=50.0, camera_stall_prob=0.3)
    ep = kinsim.simulate(p, seed=4)
    ck = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile)
    assert ck.has_camera_clock
    tg = tag_columns(ep.tags)
    meas = sensor_measurements(status_columns(()), tg, ck, AlignConfig(camera_time="arrival"))
    np.testing.assert_allclose(np.sort(meas.t[meas.kind == CAMERA]),
                               np.sort(tg.t_host_s - ck.camera_latency_s))


def test_camera_latency_against_status_when_there_are_no_commands() -> None:
    ep = kinsim.simulate(kinsim.KinSimParams(duration_s=20.0, camera_latency_s=0.07), seed=22)
    ck = estimate_clocks(None, ep.status, ep.tags, None)
    # the status lag is not observable without commands: its nominal value is the reference
    assert ck.status_lag_source == "nominal"
    assert ck.camera_latency_s == pytest.approx(0.07, abs=0.003)


def test_drifting_device_clock_is_recovered(rng: np.random.Generator) -> None:
    """Device clock 300 ppm fast and 1.234 s ahead; delays with a floor, an exponential tail,
    stalls of up to 30 ms and a few frames stamped early (an outlier a minimum would follow)."""
    t_true = 1000.0 + np.arange(6000) * 0.01
    t_dev = (t_true - 1000.0) * (1 + 300e-6) + 1.234 + 1000.0
    delay = 0.0005 + rng.exponential(0.0015, len(t_true))
    stall = rng.random(len(t_true)) < 0.01
    delay[stall] += rng.uniform(0, 0.03, int(stall.sum()))
    recv = t_true + delay
    recv[rng.choice(len(recv), 5, replace=False)] -= 0.02  # early outliers
    fit = fit_device_clock(t_dev, recv, quantile=0.05)
    assert fit.drift_ppm == pytest.approx(300.0, abs=2.0)
    ck = ClockEstimates(tactile_offset_s=fit.offset_s, tactile_drift_ppm=fit.drift_ppm,
                        tactile_ref_host_s=fit.ref_host_s)
    err = ck.tactile_to_host(t_dev) - t_true
    assert np.max(np.abs(err)) < 0.001  # the floor (0.5 ms) plus a quantile of the tail
    assert np.all(err > 0)  # the fit sits on the delays' floor, not below the true times
    # least squares would be biased by the mean delay (several ms with the stalls)
    a, b = np.polyfit(t_dev - t_dev.mean(), recv, 1)[::-1]
    ls_err = a + b * (t_dev - t_dev.mean()) - t_true
    assert np.mean(ls_err) > 3 * np.mean(err)


def test_known_delay_floor_is_subtracted(rng: np.random.Generator) -> None:
    """A link with a 4 ms floor and 0-2 ms of jitter: told the floor, the fit puts the samples
    at their true times; not told, it puts them the floor late (the sign of the correction)."""
    t_true = 50.0 + np.arange(3000) * 0.01
    t_dev = t_true * (1 + 40e-6) + 3.2
    recv = t_true + 0.004 + rng.uniform(0.0, 0.002, len(t_true))
    errs = {}
    for floor in (0.0, 0.004):
        fit = fit_device_clock(t_dev, recv, quantile=0.05, min_delay_s=floor)
        ck = ClockEstimates(tactile_offset_s=fit.offset_s, tactile_drift_ppm=fit.drift_ppm,
                            tactile_ref_host_s=fit.ref_host_s)
        errs[floor] = float(np.median(ck.tactile_to_host(t_dev) - t_true))
        assert fit.delay_median_s == pytest.approx(floor + 0.0009, abs=0.0003)  # above the line
    assert errs[0.0] == pytest.approx(0.004, abs=0.0003)
    assert abs(errs[0.004]) < 0.0003


def test_tactile_clock_from_simulated_frames(episode_far: kinsim.Episode) -> None:
    ep = episode_far
    ck = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile)
    t_dev = np.array([f.t_device_s for f in ep.tactile])
    err = ck.tactile_to_host(t_dev) - ep.tactile_true_host_s
    assert np.max(np.abs(err)) < 0.002
    assert ck.tactile_drift_ppm == pytest.approx(100.0, abs=10.0)
    assert float(ck.tactile_offset_at(5000.0)) == pytest.approx(0.02, abs=0.002)


def test_no_motion_falls_back_to_nominal_with_a_warning() -> None:
    plan = kinsim.constant_velocity_plan((50.0, 50.0), (0.0, 0.0), 30.0)
    ep = kinsim.simulate(kinsim.KinSimParams(duration_s=10.0), seed=3, plan=plan)
    cfg = AlignConfig()
    ck = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile, cfg)
    assert ck.camera_latency_s == cfg.camera_latency_s
    assert ck.camera_latency_source == "nominal"
    assert any("camera latency not estimated" in w for w in ck.warnings)


def test_clock_estimates_round_trip_through_json(episode: kinsim.Episode) -> None:
    ck = estimate_clocks(episode.commands, episode.status, episode.tags, episode.tactile)
    text = json.dumps(ck.to_dict())
    back = ClockEstimates.from_dict(json.loads(text))
    assert json.dumps(back.to_dict()) == text  # field by field, nan (no camera stamps) included
    assert math.isnan(back.camera_offset_s) and back.camera_clock_source == "none"
    # a store that writes JSON null for nan (print_json does) reads back as nan
    d = ClockEstimates.nominal().to_dict()
    d = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}
    back = ClockEstimates.from_dict(d)
    assert math.isnan(back.tactile_offset_s)
    with pytest.raises(DataError, match="no BioTac clock"):
        back.tactile_to_host(np.array([1.0]))
    with pytest.raises(DataError, match="unknown clock estimate field"):
        ClockEstimates.from_dict({"latency": 1.0})


def test_jumping_device_clock_is_rejected(episode: kinsim.Episode) -> None:
    from dataclasses import replace

    frames = list(episode.tactile)
    k = len(frames) // 2
    jumped = frames[:k] + [replace(f, t_device_s=f.t_device_s + 0.5) for f in frames[k:]]
    with pytest.raises(DataError, match=r"device clock jumps by \+0\.500 s"):
        estimate_clocks(tactile=jumped)
    reset = frames[:k] + [replace(f, t_device_s=f.t_device_s - 5.0) for f in frames[k:]]
    with pytest.raises(DataError, match="device clock goes back"):
        tactile_columns(reset)
    # one late delivery (a stall) is not a jump
    late = list(frames)
    late[k] = replace(late[k], t_host_s=late[k].t_host_s + 0.2)
    assert len(tactile_columns(late)) == len(frames)


def test_implausible_drift_is_rejected() -> None:
    t = np.arange(1000) * 0.01
    with pytest.raises(DataError, match="beyond 2000 ppm"):
        fit_device_clock(t * 1.01, t)  # 1 %: wrong units or a broken clock
    with pytest.raises(DataError, match="at least 10"):
        fit_device_clock(t[:5], t[:5])


def test_command_knots_follow_feed_and_due_times() -> None:
    from hapctl.align.kinsim import SimCommand

    cmds = [SimCommand(0.0, 1.0, 10.0, 0.0, 600.0),
            SimCommand(0.1, 2.0, 20.0, 0.0, 600.0),  # 10 mm at 10 mm/s: starts at t = 1
            SimCommand(0.2, 4.0, 25.0, 0.0, 600.0)]  # 5 mm at 10 mm/s: waits until t = 3.5
    t, p = command_knots(command_columns(cmds))
    assert np.allclose(t, [1.0, 2.0, 3.5, 4.0])
    assert np.allclose(p[:, 0], [10.0, 20.0, 20.0, 25.0])


def test_a_latency_that_would_shift_the_labels_is_rejected(episode: kinsim.Episode) -> None:
    """The guard: the status lag of the episode (0.04 s) re-estimated as 0.16 s, as against a
    reference the machine runs 0.12 s behind, would move every label by the speed times 0.12 s;
    it is rejected and reported. A re-estimate within the filter's uncertainty is taken."""
    from dataclasses import replace

    from hapctl.align.clocks import guard_latencies

    ep = episode
    cfg = AlignConfig(use_commands=False)
    old = ClockEstimates.nominal(cfg)
    t = np.asarray(ep.tactile_true_host_s)[200:-200:5]
    bad = replace(old, status_lag_s=old.status_lag_s + 0.12, status_lag_source="xcorr")
    kept, check = guard_latencies(old, bad, ep.status, ep.tags, t, cfg)
    assert not check.accepted
    assert check.shift_rms_mm > 10 * check.sd_rms_mm  # ~0.12 s at tens of mm/s: millimetres
    assert kept.status_lag_s == old.status_lag_s and kept.status_lag_source == "nominal"
    assert any("rejected" in w for w in kept.warnings)
    small = replace(old, camera_latency_s=old.camera_latency_s + 0.001)
    taken, check = guard_latencies(old, small, ep.status, ep.tags, t, cfg)
    assert check.accepted and check.shift_rms_mm <= check.sd_rms_mm
    assert taken.camera_latency_s == small.camera_latency_s
    same, check = guard_latencies(old, old, ep.status, ep.tags, t, cfg)
    assert check.accepted and check.shift_rms_mm == 0.0 and same == old


def test_the_loop_refits_the_camera_clock_on_the_last_minute() -> None:
    """`refit_camera_clock`: the camera clock of the tags of the last `span_s` only (a clock that
    jumped 5 s earlier, before a reconnect, is not mixed in), and the clocks unchanged without
    stamps or with `camera_time = "arrival"`."""
    from dataclasses import replace

    from hapctl.align.clocks import refit_camera_clock

    p = kinsim.KinSimParams(duration_s=30.0, camera_clock_offset_s=100.0, camera_clock_drift_ppm=40.0)
    ep = kinsim.simulate(p, seed=7)
    t_cut = ep.tags[len(ep.tags) // 2].t_host_s
    before = [replace(g, t_device_s=g.t_device_s - 5.0) for g in ep.tags if g.t_host_s < t_cut]
    after = [g for g in ep.tags if g.t_host_s >= t_cut]
    base = ClockEstimates.nominal()
    ck = refit_camera_clock(base, before + after, span_s=after[-1].t_host_s - t_cut)
    assert ck.camera_clock_source == "fit" and ck.camera_frames == len(after)
    exposure = (np.array([g.t_device_s for g in after]) - 100.0) / (1 + 40e-6)
    from hapctl.align.streams import tag_columns

    arrived = ck.tag_arrivals(tag_columns(after)) - p.camera_latency_s
    assert np.max(np.abs(arrived - exposure)) < 1e-3
    assert refit_camera_clock(base, after, AlignConfig(camera_time="arrival")) is base
    no_stamps = [replace(g, t_device_s=math.nan) for g in after]
    assert refit_camera_clock(base, no_stamps) is base
    assert refit_camera_clock(base, []) is base
