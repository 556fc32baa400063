"""The GRBL driver's pure parts, with plain data (no threads, no transport): the limits derived
from `$$` and the work offset, the target and path checks, the character-counting send window,
the planner bound, the interruption rules and the status conversion."""

from __future__ import annotations

import numpy as np
import pytest

from rig.grbl import GrblConfig, PathError, WorkspaceError
from rig.grbl import protocol as P
from rig.grbl.errors import GrblConfigError
from rig.grbl.limits import check_path, check_target, derive_limits
from rig.grbl.records import move_time, status_record
from rig.grbl.window import (
    IDLE_FLUSH_MARGIN_S,
    Pending,
    RateWindow,
    SendWindow,
    drained,
    interruption,
    planner_has_room,
)

# an X-Carve 500 mm homed towards -X -Y ($23=3), 120 mm/s, 500 mm/s^2
SETTINGS = P.MachineSettings({13: 0, 20: 1, 22: 1, 23: 3, 110: 7200.0, 111: 6000.0, 120: 500.0,
                              121: 400.0, 130: 290.0, 131: 290.0})


def status(state: str = "Idle", **kw) -> P.Status:
    fields = {"substate": None, "mpos": (0.0, 0.0, 0.0), "wpos": None} | kw
    return P.Status(state, **fields)


def test_limits_from_settings_and_work_offset() -> None:
    # without HOMING_FORCE_SET_ORIGIN: machine positions in [-travel, 0]; work zero 200 mm in
    lim, env, source = derive_limits(SETTINGS, GrblConfig(), wco=(-200.0, -250.0, 0.0))
    assert env == (-290.0, -290.0, 0.0, 0.0) and source == "$130/$131, $I, $23"
    assert lim.vmax_mm_s == (120.0, 100.0) and lim.amax_mm_s2 == (500.0, 400.0)
    # the token (0..145) against the travel in the work frame (-90..200, -40..250), 0.05 inside
    assert lim.workspace_mm == pytest.approx((0.0, 0.0, 145.0, 145.0))
    lim, _, _ = derive_limits(SETTINGS, GrblConfig(), wco=(-100.0, -250.0, 0.0))
    assert lim.workspace_mm == pytest.approx((0.0, 0.0, 99.95, 145.0))  # the travel ends at x=100
    # HOMING_FORCE_SET_ORIGIN (`Z` in $I) with $23=3: [0, travel]
    lim, env, _ = derive_limits(SETTINGS, GrblConfig(), force_origin=True, wco=(10.0, 10.0, 0.0))
    assert env == (0.0, 0.0, 290.0, 290.0)
    assert lim.workspace_mm == pytest.approx((0.0, 0.0, 145.0, 145.0))
    # a position only the mirrored box explains: the firmware was built the other way
    _, env, source = derive_limits(SETTINGS, GrblConfig(), wco=(0.0, -200.0, 0.0), work_xy_mm=(150.0, -20.0))
    assert env == (0.0, -290.0, 290.0, 0.0) and source == "inferred from the machine position"


def test_limits_refuse_a_workspace_outside_the_travel_and_zero_rates() -> None:
    with pytest.raises(GrblConfigError, match="outside the machine's travel"):
        derive_limits(SETTINGS, GrblConfig(workspace_mm=(0.0, 0.0, 300.0, 100.0)), wco=(-290.0, -290.0, 0.0))
    with pytest.raises(GrblConfigError, match="does not overlap"):
        derive_limits(SETTINGS, GrblConfig(), wco=(0.0, 0.0, 0.0))  # travel entirely at x, y < 0
    with pytest.raises(GrblConfigError, match=r"\$110/\$111"):
        derive_limits(P.MachineSettings({**SETTINGS.values, 120: 0.0}), GrblConfig(), wco=(-290.0, -290.0, 0.0))
    # a configured workspace on the edge is kept edge_margin_mm inside it
    lim, _, _ = derive_limits(SETTINGS, GrblConfig(workspace_mm=(0.0, 0.0, 290.0, 100.0)), wco=(-290.0, -290.0, 0.0))
    assert lim.workspace_mm == pytest.approx((0.05, 0.05, 289.95, 100.0))


def test_target_and_path_checks_name_the_point_at_fault() -> None:
    lim, _, _ = derive_limits(SETTINGS, GrblConfig(), wco=(-200.0, -200.0, 0.0))
    check_target(lim, 145.0, 0.0)
    with pytest.raises(WorkspaceError, match=r"target \(145\.100, 0\.000\)"):
        check_target(lim, 145.1, 0.0)
    with pytest.raises(WorkspaceError, match="not finite"):
        check_target(lim, float("nan"), 0.0)
    cfg = GrblConfig()
    t = np.linspace(0.0, 1.0, 11)
    x, y = 10.0 + 50.0 * t, np.full(11, 10.0)
    tt, xx, _ = check_path(lim, cfg, (10.0, 10.0), t, x, y)
    assert np.array_equal(tt, t) and np.array_equal(xx, x)
    with pytest.raises(WorkspaceError, match="path point 10"):
        check_path(lim, cfg, (10.0, 10.0), t, 10.0 + 140.0 * t, y)
    with pytest.raises(PathError, match=r"needs 125\.0 mm/s on y between points 4 and 5"):
        check_path(lim, cfg, (10.0, 10.0), t, x, 10.0 + np.where(t > 0.45, 12.5, 0.0))  # $111: 100 mm/s
    check_path(lim, cfg, (10.0, 10.0), t, x, 10.0 + np.where(t > 0.45, 10.4, 0.0))  # within 5 %
    with pytest.raises(PathError, match=r"t\[3\]=0\.3"):
        check_path(lim, cfg, (10.0, 10.0), np.r_[t[:4], t[3:10]], x, y)
    with pytest.raises(PathError, match=r"1\.41 mm away"):
        check_path(lim, cfg, (9.0, 9.0), t, x, y)
    with pytest.raises(PathError, match="two points"):
        check_path(lim, cfg, (10.0, 10.0), t[:1], x[:1], y[:1])


def test_send_window_counts_characters() -> None:
    w = SendWindow(128)
    assert w.room() == 127  # GRBL's 128-byte buffer, one byte kept free
    for line in ("$J=G90X10Y10F6000", "$J=G90X20Y10F6000", "?"):
        w.append(Pending(line, len(line) + 1, 0.0, "motion" if line.startswith("$J") else "command"))
    assert w.room() == 127 - 18 - 18 - 2 and w.motion_lines() == 2 and w.unresolved()
    w.popleft()  # its ok
    assert w.room() == 127 - 18 - 2
    for p in w:
        p.reply = P.Ok()
    assert not w.unresolved()


@pytest.mark.parametrize(("max_q", "unacked", "free", "acks", "room"), [
    (15, 14, 0, 0, True),  # at GRBL's own 15 blocks: no bound of the driver's
    (8, 7, None, 0, True),  # no Bf: the driver's own count of unanswered jogs
    (8, 8, None, 0, False),
    (8, 2, 10, 0, True),  # 5 in the planner + 2 in flight < 8
    (8, 2, 10, 1, False),  # one more answered since the report: 6 + 2
    (8, 0, 7, 0, False),  # 8 in the planner
])
def test_planner_bound(max_q, unacked, free, acks, room) -> None:
    assert planner_has_room(max_q, 15, unacked, free, acks) is room


def test_rate_window_counts_within_the_window() -> None:
    r = RateWindow(1.0)
    assert [r.add(t) for t in (0.0, 0.5, 0.9, 1.2, 3.0)] == [1, 2, 3, 3, 1]


def test_interruption_rules() -> None:
    idle = status("Idle")
    assert interruption(status("Jog", pins="H"), moving=True, mid_path=False, acked_due_in_s=0.0) \
        == "input pin triggered while moving: feed hold (Pn:H)"
    assert "X limit, Y limit" in str(interruption(status("Jog", pins="XYP"), moving=True, mid_path=True,
                                                  acked_due_in_s=0.0))
    assert interruption(status("Idle", pins="P"), moving=True, mid_path=True, acked_due_in_s=0.0) is None  # probe
    assert interruption(status("Idle", pins="X"), moving=False, mid_path=False, acked_due_in_s=0.0) is None
    assert "Hold:0" in str(interruption(status("Hold", substate=0), moving=True, mid_path=True, acked_due_in_s=0.0))
    assert interruption(status("Hold", substate=0), moving=True, mid_path=False, acked_due_in_s=0.0) is None
    assert "Idle in the middle" in str(interruption(idle, moving=True, mid_path=True,
                                                    acked_due_in_s=IDLE_FLUSH_MARGIN_S + 0.05))
    assert interruption(idle, moving=True, mid_path=True, acked_due_in_s=IDLE_FLUSH_MARGIN_S - 0.05) is None


def test_drained_needs_an_empty_buffer_and_a_free_block() -> None:
    assert drained(status("Idle", planner_free=15, rx_free=128), 128)
    assert not drained(status("Idle", planner_free=15, rx_free=100), 128)
    assert not drained(status("Idle", planner_free=0, rx_free=128), 128)
    assert not drained(status("Hold", substate=0, planner_free=15, rx_free=128), 128)
    assert not drained(status("Idle"), 128)  # no Bf:


def test_status_record_in_the_work_frame() -> None:
    st = status("Jog", mpos=(110.0, 60.0, 0.0), wco=(100.0, 50.0, 0.0), feed=3000.0, planner_free=14, rx_free=100)
    rec, wco = status_record(st, b"<raw>", 7.0, None)
    assert (rec.x_mm, rec.y_mm, rec.feed_mm_min, rec.t_host_s, rec.raw) == (10.0, 10.0, 3000.0, 7.0, "<raw>")
    assert wco == (100.0, 50.0, 0.0) and rec.planner_free == 14 and rec.rx_free == 100
    rec, wco = status_record(status("Idle", mpos=(101.0, 51.0, 0.0)), b"", 8.0, wco)  # no WCO: the last one
    assert (rec.x_mm, rec.y_mm) == (1.0, 1.0)
    rec, _ = status_record(status("Idle", mpos=None, wpos=(1.0, 2.0, 0.0), feed=10.0), b"", 9.0, wco, inches=True)
    assert (rec.x_mm, rec.y_mm, rec.feed_mm_min) == pytest.approx((25.4, 50.8, 254.0))


def test_move_time_is_trapezoidal() -> None:
    assert move_time(0.0, 100.0, 500.0) == 0.0
    assert move_time(100.0, 100.0, 500.0) == pytest.approx(100.0 / 100.0 + 100.0 / 500.0)  # cruise
    assert move_time(5.0, 100.0, 500.0) == pytest.approx(2.0 * np.sqrt(5.0 / 500.0))  # triangle
