"""The GRBL-like planner: known answers, limits as properties, GRBL's junction rule, hold/cancel."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.motion import (
    LookAhead,
    MotionError,
    MotionLimits,
    PlannerFull,
    junction_speed_sqr,
    trapezoid_time_s,
)


def run(p: LookAhead, dt: float = 0.001, max_s: float = 60.0) -> list[tuple[float, float, float, float, float]]:
    """Step until idle; rows (t, x, y, vx, vy) after each step."""
    rows = []
    t = 0.0
    while p.state != "Idle":
        p.step(dt)
        t += dt
        x, y = p.position_mm
        vx, vy = p.velocity_mm_s
        rows.append((t, x, y, vx, vy))
        assert t < max_s, "motion did not finish"
    return rows


def test_single_move_known_answer() -> None:
    # 100 mm at 120 mm/s, 500 mm/s^2: 0.24 s up, 0.24 s down (28.8 mm), 71.2 mm cruise.
    assert trapezoid_time_s(100, 120, 500) == pytest.approx(0.48 + 71.2 / 120)
    p = LookAhead()
    p.queue_line(100, 0, 7200)
    rows = run(p, dt=0.0005)
    assert rows[-1][0] == pytest.approx(trapezoid_time_s(100, 120, 500), abs=0.001)
    assert p.position_mm == (100, 0)
    speeds = [math.hypot(r[3], r[4]) for r in rows]
    assert max(speeds) == pytest.approx(120.0)


def test_short_move_is_triangular() -> None:
    # 10 mm < 28.8 mm: never reaches 120 mm/s; peak sqrt(a * L) = sqrt(5000).
    p = LookAhead()
    p.queue_line(0, 10, 7200)
    rows = run(p)
    assert max(abs(r[4]) for r in rows) == pytest.approx(math.sqrt(500 * 10), abs=500 * 0.001)
    assert rows[-1][0] == pytest.approx(2 * math.sqrt(10 / 500), abs=0.001)


def test_feed_below_limit_is_respected() -> None:
    p = LookAhead()
    p.queue_line(30, 0, 600)  # 10 mm/s
    rows = run(p)
    assert max(r[3] for r in rows) == pytest.approx(10.0)


def test_diagonal_uses_both_axes_at_their_limits() -> None:
    # Along 45 degrees each axis may run at 120 mm/s: the path speed is 120 * sqrt(2).
    p = LookAhead()
    p.queue_line(100, 100, 100000)
    rows = run(p)
    assert max(r[3] for r in rows) == pytest.approx(120.0)
    assert max(r[4] for r in rows) == pytest.approx(120.0)


def test_per_axis_limits_differ() -> None:
    lim = MotionLimits(vmax_mm_s=(120.0, 30.0), amax_mm_s2=(500.0, 100.0))
    p = LookAhead(lim)
    p.queue_line(40, 40, 100000)  # y limits: 30 mm/s and 100 mm/s^2 along y
    rows = run(p)
    assert max(r[4] for r in rows) == pytest.approx(30.0)
    assert max(r[3] for r in rows) == pytest.approx(30.0)
    ay = np.diff([r[4] for r in rows]) / 0.001
    assert np.max(np.abs(ay)) <= 100.0 * (1 + 1e-6)


def test_junction_deviation_known_answers() -> None:
    a = (500.0, 500.0)
    # 90 degree corner: v^2 = a_j * d * s / (1 - s) with s = sin(45 deg), a_j = 500 / cos(45 deg).
    s = math.sqrt(0.5)
    expected = (500 / s) * 0.01 * s / (1 - s)
    assert junction_speed_sqr((1.0, 0.0), (0.0, 1.0), a, 0.01) == pytest.approx(expected)
    assert junction_speed_sqr((1.0, 0.0), (1.0, 0.0), a, 0.01) == math.inf  # straight on
    assert junction_speed_sqr((1.0, 0.0), (-1.0, 0.0), a, 0.01) == 0.0  # reversal
    assert junction_speed_sqr(None, (1.0, 0.0), a, 0.01) == 0.0  # from rest
    # Gentler corners allow more speed.
    u = (math.cos(0.2), math.sin(0.2))
    assert junction_speed_sqr((1.0, 0.0), u, a, 0.01) > expected


def test_corner_speed_equals_junction_limit() -> None:
    p = LookAhead()
    p.queue_line(50, 0, 7200)
    p.queue_line(50, 50, 7200)
    rows = run(p, dt=0.0002)
    # Speed where the path turns: the minimum of |v| near x = 50, y = 0.
    near = [math.hypot(r[3], r[4]) for r in rows if abs(r[1] - 50) < 0.05 and r[2] < 0.05]
    v_j = math.sqrt(junction_speed_sqr((1, 0), (0, 1), (500, 500), 0.01))
    assert min(near) == pytest.approx(v_j, abs=0.15)
    assert p.position_mm == (50, 50)


def test_many_short_collinear_segments_match_one_move() -> None:
    # Streaming 2 mm segments (as jogs) keeps the planner full: the timing equals one long move.
    p = LookAhead()
    targets = [2.0 * i for i in range(1, 51)]
    t = 0.0
    while targets or p.state != "Idle":
        while targets and p.free_blocks > 0:
            p.queue_line(targets.pop(0), 0, 7200)
        p.step(0.001)
        t += 0.001
    assert t == pytest.approx(trapezoid_time_s(100, 120, 500), abs=0.002)


def test_short_buffer_limits_speed() -> None:
    # With 15 blocks of 0.5 mm queued the machine must be able to stop within 7.5 mm:
    # v <= sqrt(2 a d) = sqrt(7500) < 120 mm/s (GRBL's "always plan to stop").
    p = LookAhead()
    targets = [0.5 * i for i in range(1, 400)]
    vmax = 0.0
    while targets or p.state != "Idle":
        while targets and p.free_blocks > 0:
            p.queue_line(targets.pop(0), 0, 7200)
        p.step(0.001)
        vmax = max(vmax, p.speed_mm_s)
    assert vmax <= math.sqrt(2 * 500 * 15 * 0.5) + 1e-6
    assert vmax > 80


def test_step_size_does_not_change_the_motion() -> None:
    def positions(dt: float) -> list[tuple[float, float]]:
        p = LookAhead()
        for x, y in [(40, 0), (40, 30), (10, 45), (0, 0)]:
            p.queue_line(x, y, 6000)
        out = []
        for _ in range(round(2.0 / dt)):
            p.step(dt)
            if abs((p.time_s / 0.1) - round(p.time_s / 0.1)) < 1e-9:
                out.append(p.position_mm)
        return out

    a, b = positions(0.001), positions(0.025)
    assert len(a) == len(b) == 20
    np.testing.assert_allclose(np.array(a), np.array(b), atol=1e-6)


def test_full_buffer_and_free_blocks() -> None:
    p = LookAhead()
    assert p.free_blocks == 15
    for i in range(15):
        assert p.queue_line(i + 1.0, 0, 600)
    assert p.free_blocks == 0
    with pytest.raises(PlannerFull):
        p.queue_line(100, 0, 600)
    p.step(0.15)  # at 10 mm/s the first 1 mm block completes and frees its slot
    assert p.free_blocks == 1


def test_zero_length_line_plans_nothing() -> None:
    p = LookAhead(position_mm=(5.0, 5.0))
    assert p.queue_line(5.0, 5.0, 600) is False
    assert p.state == "Idle" and p.free_blocks == 15


def test_jog_cancel_stops_within_deceleration_distance() -> None:
    p = LookAhead()
    for i in range(1, 16):
        p.queue_line(10.0 * i, 0, 7200)
    for _ in range(500):
        p.step(0.001)
    x0, v0 = p.position_mm[0], p.speed_mm_s
    assert v0 == pytest.approx(120.0)
    p.cancel()
    rows = run(p)
    travelled = p.position_mm[0] - x0
    assert travelled == pytest.approx(v0 * v0 / (2 * 500), rel=1e-6)
    assert p.queued == 0 and p.state == "Idle"
    # Deceleration never exceeds the limit.
    vx = np.array([x0] + [r[3] for r in rows])
    assert np.max(-np.diff(vx) / 0.001) <= 500 * (1 + 1e-6)
    # New lines start from where it stopped.
    p.queue_line(0, 0, 7200)
    run(p)
    assert p.position_mm == (0, 0)


def test_cancel_when_idle_is_ignored() -> None:
    p = LookAhead()
    p.cancel()
    assert p.state == "Idle"


def test_feed_hold_and_resume_complete_the_path() -> None:
    p = LookAhead()
    p.queue_line(60, 0, 7200)
    p.queue_line(60, 60, 7200)
    for _ in range(300):
        p.step(0.001)
    x_hold = p.position_mm
    v = p.speed_mm_s
    p.hold()
    for _ in range(1000):
        p.step(0.001)
    assert p.state == "Hold" and p.hold_complete
    d = math.dist(x_hold, p.position_mm)
    assert d == pytest.approx(v * v / 1000, rel=1e-6)
    held = p.position_mm
    for _ in range(100):
        p.step(0.001)
    assert p.position_mm == held  # stays put while held
    p.resume()
    run(p)
    assert p.position_mm == (60, 60)


def test_hold_carries_across_block_ends() -> None:
    # Hold at full speed with 1 mm blocks left: the stop lies several blocks further on.
    p = LookAhead()
    p.queue_line(50, 0, 7200)
    for i in range(1, 14):
        p.queue_line(50.0 + i, 0, 7200)
    while p.position_mm[0] < 40:
        p.step(0.001)
    x0, v0 = p.position_mm[0], p.speed_mm_s
    p.hold()
    for _ in range(1000):
        p.step(0.001)
    assert p.position_mm[0] - x0 == pytest.approx(v0 * v0 / 1000, rel=1e-6)


def test_abort_stops_at_once() -> None:
    p = LookAhead()
    p.queue_line(100, 0, 7200)
    for _ in range(300):
        p.step(0.001)
    x = p.position_mm
    p.abort()
    assert p.state == "Idle" and p.position_mm == x and p.speed_mm_s == 0


def test_feed_override_scales_feed_blocks_not_jogs() -> None:
    p = LookAhead()
    p.queue_line(100, 0, 3000, kind="feed")  # 50 mm/s
    p.set_overrides(feed_pct=50)
    rows = run(p)
    assert max(r[3] for r in rows) == pytest.approx(25.0)
    p.queue_line(0, 0, 3000, kind="jog")
    rows = run(p)
    assert min(r[3] for r in rows) == pytest.approx(-50.0)


def test_bad_limits_are_named() -> None:
    with pytest.raises(MotionError, match="vmax_mm_s"):
        MotionLimits(vmax_mm_s=(120.0, -1.0))
    with pytest.raises(MotionError, match="amax_mm_s2"):
        MotionLimits(amax_mm_s2=(0.0, 500.0))
    with pytest.raises(MotionError, match="planner_blocks"):
        MotionLimits(planner_blocks=0)
    p = LookAhead()
    with pytest.raises(MotionError, match="finite"):
        p.queue_line(float("nan"), 0, 100)
    with pytest.raises(MotionError, match="feed"):
        p.queue_line(1, 0, 0)
    with pytest.raises(MotionError, match="dt_s"):
        p.step(-1)


points = st.lists(
    st.tuples(st.floats(-50, 50, allow_nan=False), st.floats(-50, 50, allow_nan=False)),
    min_size=1,
    max_size=12,
)


@settings(max_examples=20, deadline=None)
@given(points, st.floats(1200, 20000))
def test_limits_hold_on_random_paths(pts: list[tuple[float, float]], feed: float) -> None:
    """Property: per-axis speed within vmax always; per-axis acceleration within amax inside
    blocks; the path ends at the last target and stays on the polyline."""
    p = LookAhead()
    for x, y in pts:
        p.queue_line(x, y, feed)
    dt = 0.002
    length = sum(math.dist(a, b) for a, b in zip([(0.0, 0.0), *pts], pts, strict=False))
    t_max = length / min(feed / 60, 120) + len(pts) + 5
    prev_v = (0.0, 0.0)
    prev_block = p.current_block
    t = 0.0
    while p.state != "Idle":
        p.step(dt)
        t += dt
        vx, vy = p.velocity_mm_s
        assert abs(vx) <= 120 + 1e-6 and abs(vy) <= 120 + 1e-6
        block = p.current_block
        if block is prev_block and block is not None:
            # Same block during the whole step: acceleration along it is limited per axis.
            assert abs(vx - prev_v[0]) / dt <= 500 * (1 + 1e-6) + 1e-6
            assert abs(vy - prev_v[1]) / dt <= 500 * (1 + 1e-6) + 1e-6
            sx, sy = block.start
            ex, ey = block.end
            x, y = p.position_mm
            cross = (ex - sx) * (y - sy) - (ey - sy) * (x - sx)
            assert abs(cross) / max(block.length_mm, 1e-9) < 1e-6
        prev_v, prev_block = (vx, vy), block
        assert t < t_max
    last = pts[-1]
    if math.dist(last, (0, 0)) > 1e-6 or len(pts) > 1:
        assert p.position_mm == pytest.approx(last, abs=1e-6)
