"""Lockstep devices over the real PyBullet World: shared checkers, streaming, timing, truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hapctl.devices import check_tactile_frames, check_tag_observations
from sim.devices import GantryConfig, PoseConfig, SimDeviceError, SimRig, TactileConfig
from sim.scenes import load_scene
from sim.world import World, WorldConfig


def make_rig(seed: int = 0, scene: str = "acrylic_shapes", gantry: GantryConfig | None = None,
             **world_kw) -> SimRig:
    world = World(load_scene(scene), WorldConfig(settle_s=0.05, **world_kw), seed=seed)
    return SimRig(world, gantry=gantry, seed=seed)


@pytest.fixture
def rig():
    r = make_rig()
    yield r
    r.close()


def lissajous(x0: float, y0: float, duration: float = 3.0, ax: float = 25.0, ay: float = 12.0, n: int = 301):
    t = np.linspace(0.0, duration, n)
    return t, x0 + ax * np.sin(2 * np.pi * t / duration), y0 + ay * np.sin(4 * np.pi * t / duration)


def test_follow_streams_segments_with_per_segment_feed() -> None:
    rig = make_rig(gantry=GantryConfig(smooth_paths=False, keep_pace=False))  # plain segments on the knots, planned feeds
    x0, y0 = rig.gantry.position_mm()
    t, x, y = lissajous(x0, y0)
    t_start = rig.time_s
    rig.gantry.follow(t, x, y)
    rig.run_until_idle()
    cmds = rig.gantry.drain_commands()
    seg = rig.gantry.config.segment_s
    assert len(cmds) == pytest.approx(t[-1] / seg, abs=1)
    prev = (x0, y0)
    for c in cmds:
        # Each segment ends on a path knot, its feed is its length over its planned duration.
        k = int(np.argmin(np.abs(t_start + t - c.t_due_s)))
        assert (c.x_mm, c.y_mm) == pytest.approx((x[k], y[k]))
        dt = seg if c is not cmds[0] else c.t_due_s - t_start
        assert c.feed_mm_min == pytest.approx(math.dist(prev, (c.x_mm, c.y_mm)) / dt * 60, rel=0.05)
        assert c.t_host_s <= c.t_due_s - seg + rig.gantry.config.lead_s + 1e-9  # sent ahead, within the lead
        prev = (c.x_mm, c.y_mm)
    assert [c.t_host_s for c in cmds] == sorted(c.t_host_s for c in cmds)
    # The carriage ends where the path ends and followed it within a few mm (the lag of
    # accelerating into each streamed segment).
    _tt, xx, yy = rig.truth()
    assert (xx[-1], yy[-1]) == pytest.approx((x[-1], y[-1]), abs=1e-6)
    dev = [np.min(np.hypot(x - a, y - b)) for a, b in zip(xx[::20], yy[::20], strict=True)]
    assert max(dev) < 1.0  # close to the planned curve at all times
    rig.close()


def test_speed_and_acceleration_limits_hold(rig: SimRig) -> None:
    x0, y0 = rig.gantry.position_mm()
    # A plan asking for ~260 mm/s: the carriage must not exceed 120 mm/s per axis.
    t = np.linspace(0, 1.0, 101)
    x = x0 + 40 * np.sin(2 * np.pi * t)
    y = y0 + 40 * np.sin(2 * np.pi * t) * np.cos(2 * np.pi * t)
    rig.gantry.follow(t, x, y)
    rig.run_until_idle()
    tt, xx, yy = rig.truth()
    vx, vy = np.diff(xx) / np.diff(tt), np.diff(yy) / np.diff(tt)
    assert np.abs(vx).max() <= 120 + 1e-6 and np.abs(vy).max() <= 120 + 1e-6
    assert np.abs(vx).max() > 110  # it did run at the limit
    status = rig.gantry.drain_status()
    assert max(s.feed_mm_min for s in status) <= 120 * math.sqrt(2) * 60 + 1e-6


def test_status_reports_at_10_hz_with_lag(rig: SimRig) -> None:
    x0, y0 = rig.gantry.position_mm()
    rig.gantry.move_to(x0 + 30, y0, 3000)
    rig.advance(1.0)
    status = rig.gantry.drain_status()
    lag = rig.gantry.config.report_lag_s
    assert len(status) == pytest.approx(10, abs=1)  # the rig driver's 10 Hz polling
    assert np.diff([s.t_sample_s for s in status]) == pytest.approx(0.1)
    tt, xx, _ = rig.truth()
    for s in status:
        assert s.t_host_s - s.t_sample_s == pytest.approx(lag)
        assert s.t_host_s <= rig.time_s
        assert s.x_mm == pytest.approx(np.interp(s.t_sample_s, tt, xx), abs=1e-6)
    assert {s.state for s in status} <= {"Idle", "Jog"} and "Jog" in {s.state for s in status}
    assert rig.gantry.position_mm() == (status[-1].x_mm, status[-1].y_mm)


def test_move_to_reaches_the_target_at_the_feed(rig: SimRig) -> None:
    x0, y0 = rig.gantry.position_mm()
    rig.gantry.move_to(x0 + 40, y0 - 20, 1800)  # 30 mm/s
    elapsed = rig.run_until_idle()
    length = math.hypot(40, 20)
    # the move, then up to one report period (and its lag) until a report shows it at rest
    cfg = rig.gantry.config
    move_s = length / 30 + 30 / 500
    assert move_s - 0.08 <= elapsed <= move_s + 1.0 / cfg.status_hz + cfg.report_lag_s + 0.08
    rig.advance(0.1)
    assert rig.gantry.position_mm() == pytest.approx((x0 + 40, y0 - 20))
    (cmd,) = rig.gantry.drain_commands()
    assert cmd.feed_mm_min == 1800 and cmd.t_due_s == pytest.approx(length / 30, abs=1e-6)


def test_stop_decelerates_within_limits_and_drops_the_rest(rig: SimRig) -> None:
    x0, y0 = rig.gantry.position_mm()
    rig.gantry.move_to(x0 + 55, y0, 7200)
    rig.advance(0.35)
    assert rig.planner.speed_mm_s == pytest.approx(120)
    x_stop = rig.planner.position_mm[0]
    n_cmds = len(rig.gantry.drain_commands())
    rig.gantry.stop()
    rig.run_until_idle(timeout_s=2)
    travelled = rig.planner.position_mm[0] - x_stop
    assert travelled == pytest.approx(120**2 / (2 * 500), abs=0.2)
    assert rig.planner.position_mm[0] < x0 + 55
    assert n_cmds == 1 and rig.gantry.drain_commands() == []
    # The next path starts from where it stopped.
    rig.advance(0.1)
    here = rig.gantry.position_mm()
    rig.gantry.follow(np.array([0.0, 0.5]), np.array([here[0], here[0] - 10]), np.array([here[1]] * 2))
    rig.run_until_idle()


def test_follow_refuses_bad_paths(rig: SimRig) -> None:
    x0, y0 = rig.gantry.position_mm()
    g = rig.gantry
    with pytest.raises(SimDeviceError, match="start at 0"):
        g.follow(np.array([1.0, 2.0]), np.array([x0, x0]), np.array([y0, y0]))
    with pytest.raises(SimDeviceError, match="increase"):
        g.follow(np.array([0.0, 1.0, 1.0]), np.array([x0] * 3), np.array([y0] * 3))
    with pytest.raises(SimDeviceError, match="outside the workspace"):
        g.follow(np.array([0.0, 1.0]), np.array([x0, 500.0]), np.array([y0, y0]))
    with pytest.raises(SimDeviceError, match="from the machine"):
        g.follow(np.array([0.0, 1.0]), np.array([x0 + 20, x0]), np.array([y0, y0]))
    with pytest.raises(SimDeviceError, match="finite"):
        g.follow(np.array([0.0, 1.0]), np.array([x0, np.nan]), np.array([y0, y0]))
    with pytest.raises(SimDeviceError, match="two points"):
        g.follow(np.array([0.0]), np.array([x0]), np.array([y0]))
    with pytest.raises(SimDeviceError, match="feed_mm_min"):
        g.move_to(x0, y0, 0.0)
    with pytest.raises(SimDeviceError, match="segment_s"):
        GantryConfig(segment_s=0.0)
    with pytest.raises(SimDeviceError, match="latency_s"):
        TactileConfig(latency_s=-1.0)
    with pytest.raises(SimDeviceError, match="noise_mm"):
        PoseConfig(noise_mm=float("nan"))
    assert not g.busy()


def test_tactile_stream_timing_and_truth(rig: SimRig) -> None:
    x0, y0 = rig.gantry.position_mm()
    rig.gantry.move_to(x0 + 20, y0, 1200)
    rig.advance(1.0)
    frames = rig.tactile.drain()
    check_tactile_frames(frames)
    cfg = rig.tactile.config
    assert len(frames) == pytest.approx(100, abs=1)
    assert np.diff([f.seq for f in frames]).tolist() == [1] * (len(frames) - 1)
    delay = np.array([f.t_host_s - f.t_true_s for f in frames])
    assert delay.min() >= cfg.latency_s - 1e-9 and delay.max() <= cfg.latency_s + cfg.jitter_s + 1e-9
    assert all(f.t_host_s <= rig.time_s for f in frames)
    # Device clock: the World's tactile clock (offset and drift against sim time).
    clock = rig.world.tactile_clock
    err = [clock.to_true(f.t_device_s) - f.t_true_s for f in frames]
    assert np.max(np.abs(err)) < 2e-6
    assert all(f.force_n > 1.0 for f in frames)  # resting on the token: preload + spring
    assert all(f.counts.shape == (19,) and f.counts.dtype == np.int64 for f in frames)


def test_pose_observations_noise_latency_drops() -> None:
    r = make_rig(seed=3, camera_drop_prob=0.2)
    try:
        x0, y0 = r.gantry.position_mm()
        r.gantry.move_to(x0 + 30, y0 + 10, 1500)
        r.advance(6.0)
        assert r.poses is not None
        obs = r.poses.drain()
        check_tag_observations(obs)
        n_frames = obs[-1].frame_index + 1
        assert len(obs) / n_frames == pytest.approx(0.8, abs=0.08)  # 20 % dropped
        assert n_frames == pytest.approx(6.0 * 30, abs=3)
        ex = np.array([o.x_mm - o.true_x_mm for o in obs])
        ey = np.array([o.y_mm - o.true_y_mm for o in obs])
        noise = r.poses.config.noise_mm
        assert ex.std() == pytest.approx(noise, rel=0.2) and ey.std() == pytest.approx(noise, rel=0.2)
        assert abs(ex.mean()) < 0.05
        wc = r.world.config
        lat = np.array([o.t_host_s - o.t_exposure_true_s for o in obs])
        assert lat.mean() == pytest.approx(wc.camera_latency_s, abs=0.002)
        assert lat.std() == pytest.approx(wc.camera_latency_jitter_s, rel=0.3)
        clock = r.world.camera_clock
        skew = [clock.to_true(o.t_device_s) - o.t_exposure_true_s for o in obs]
        assert np.max(np.abs(skew)) < 5 * clock.config.jitter_s + 1e-5
        tt, xx, _yy = r.truth()
        for o in obs[::10]:
            assert o.true_x_mm == pytest.approx(np.interp(o.t_exposure_true_s, tt, xx), abs=1e-6)
        assert {o.tag_id for o in obs} == {r.world.tag_layout.carriage_id}
    finally:
        r.close()


def test_lockstep_is_deterministic() -> None:
    def run(seed: int):
        r = make_rig(seed=seed)
        try:
            x0, y0 = r.gantry.position_mm()
            r.gantry.follow(*lissajous(x0, y0, duration=1.0, ax=10, ay=5, n=101))
            r.advance(1.3)
            tac = r.tactile.drain()
            obs = r.poses.drain() if r.poses else []
            return (
                np.array([f.counts for f in tac]),
                [(f.t_host_s, f.t_device_s) for f in tac],
                [(o.x_mm, o.y_mm, o.t_host_s) for o in obs],
                [(c.t_host_s, c.x_mm, c.feed_mm_min) for c in r.gantry.drain_commands()],
                r.truth()[1],
            )
        finally:
            r.close()

    a, b = run(5), run(5)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:4] == b[1:4]
    np.testing.assert_array_equal(a[4], b[4])
    c = run(6)
    assert c[2] != a[2]  # another seed, other noise


@pytest.mark.slow
def test_frame_source_with_the_camera_on() -> None:
    r = make_rig(camera=True)
    try:
        assert r.poses is None and r.frames is not None
        x0, y0 = r.gantry.position_mm()
        r.gantry.move_to(x0 + 20, y0, 3000)
        r.advance(0.5)
        frames = r.frames.drain()
        assert len(frames) >= 10
        wc = r.world.config
        for f in frames:
            assert f.image.shape == (wc.camera_params.height_px, wc.camera_params.width_px)
            assert f.t_host_s <= r.time_s
            assert f.t_host_s - f.t_exposure_true_s == pytest.approx(wc.camera_latency_s, abs=5 * wc.camera_latency_jitter_s + 1e-3)
        assert [f.t_host_s for f in frames] == sorted(f.t_host_s for f in frames)
    finally:
        r.close()


def _lag_behind_plan(smooth: bool) -> float:
    """rms distance (mm) of the carriage from a curvy 120 mm/s plan at the plan's own times."""
    from opt.limits import Limits
    from opt.timing import time_parameterize

    rig = make_rig(gantry=GantryConfig(smooth_paths=smooth))
    try:
        x0, y0 = rig.gantry.position_mm()
        a = np.linspace(0, 4 * np.pi, 400)
        pts = np.column_stack([x0 + 30 * np.sin(a), y0 + 20 * np.sin(2 * a)])
        traj = time_parameterize(pts, Limits(workspace_mm=rig.world.workspace_mm))
        t0 = rig.time_s
        rig.gantry.follow(traj.t, traj.x, traj.y)
        rig.run_until_idle()
        tt, xx, yy = rig.truth()
        err = np.hypot(np.interp(t0 + traj.t, tt, xx) - traj.x, np.interp(t0 + traj.t, tt, yy) - traj.y)
        return float(np.sqrt(np.mean(err**2)))
    finally:
        rig.close()


def test_smooth_streaming_keeps_the_carriage_on_schedule() -> None:
    """GRBL slows at corners between plain segments; curvature-aware segments keep up."""
    smooth, plain = _lag_behind_plan(True), _lag_behind_plan(False)
    assert smooth < 0.5 * plain, (smooth, plain)


@pytest.mark.slow
def test_the_lockstep_gantry_keeps_pace_as_the_rig_driver_does(test_data) -> None:
    """A 30 s ergodic plan at the full limits (tests/data/plans): with opt.segments.PaceKeeper,
    as rig.grbl streams, the executed path stays within 0.5 mm rms of the plan at one constant
    delay (the driver on the virtual rig: 0.32 mm, docs/rig.md; without the keeper the lockstep
    plant gave 2.9 mm at 0.125 s: the delay grows along the path)."""
    from opt.trajectory import read_csv
    from rig.grbl.records import tracking_stats

    plan = read_csv(test_data / "plans" / "ergodic_uniform_30s.csv")
    t, x, y = plan.t - plan.t[0], plan.x, plan.y
    rig = make_rig(scene="leaf")
    try:
        rig.gantry.move_to(float(x[0]), float(y[0]), 6000)
        rig.run_until_idle()
        rig.gantry.drain_status()
        t0 = rig.time_s
        rig.gantry.follow(t, x, y)
        rig.run_until_idle()
        st = tracking_stats(t, x, y, t0, rig.gantry.drain_status())
    finally:
        rig.close()
    assert st.rms_at_lag_mm < 0.5 and st.lag_s < 0.1, st
