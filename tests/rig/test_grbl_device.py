"""The Grbl device class against the GRBL emulator (`sim.grbl`, tests/rig/emulated.py): in
memory, or on a real pseudo-terminal where a port path is needed (a vanishing port, the driver
in its own process). `FakeGrbl` (tests/rig/fakes.py) only where the emulator cannot be made to
misbehave so: another firmware's banner, a garbage line, an ok that never comes, status reports
that stop.

Every fault test ends in: a stopped machine (the controller received a jog cancel and no feed
hold, and its planner is empty), a clear typed exception, and the records received before the
fault."""

from __future__ import annotations

import itertools
import math
import os
import time
import tty
from collections.abc import Iterator

import numpy as np
import pytest

from hapctl import devices
from rig.grbl import (
    Grbl,
    GrblAlarm,
    GrblConfig,
    GrblConfigError,
    GrblDisconnected,
    GrblError,
    GrblFirmwareError,
    GrblPositionUnknown,
    GrblProtocolError,
    GrblTimeout,
    GrblWatchdog,
    PathError,
    WorkspaceError,
    plan_segments,
    tracking_stats,
)
from rig.transport import SerialTransport
from sim.grbl import PROJECT_SETTINGS, EmulatorConfig
from tests.rig.emulated import EmulatedGrbl
from tests.rig.fakes import FakeGrbl
from tests.rig.polling import wait_for

# The project's X-Carve ($110 = 7200 mm/min, $120 = 500 mm/s^2, homing and soft limits on,
# Bf: in the reports) with a quick homing cycle (seek at 100 mm/s, locate at 10 mm/s).
SETTINGS = {**PROJECT_SETTINGS, 25: 6000.0, 24: 600.0}
START = (10.0, 10.0)


def emulator(*, travel: tuple[float, float] = (200.0, 200.0), settings: dict | None = None,
             start: tuple[float, float] = START, **kw) -> EmulatedGrbl:
    """The emulated X-Carve homed towards -X -Y (machine zero at the lower-left switches, the
    work frame the machine frame) with `travel` mm of soft-limit box; the carriage at `start`."""
    pty = kw.pop("pty", False)
    cfg = EmulatorConfig(workspace_mm=(0.0, 0.0, *travel), start_mm=start,
                         settings={**SETTINGS, **(settings or {})}, **kw)
    return EmulatedGrbl(cfg, pty=pty)


def connect(emu: EmulatedGrbl, *, home: bool = True, at: tuple[float, float] | None = START,
            **cfg) -> Grbl:
    """Connect; then home (the port open reset GRBL's position: the driver moves only after $H)
    and go to `at`."""
    transport = SerialTransport(emu.port) if emu.endpoint is not None else emu
    g = Grbl(transport, GrblConfig(**cfg), port_name=emu.port)
    g.connect()
    if home:
        g.home()
        if at is not None:
            g.move_to(*at, 6000)
            g.wait(5)
    return g


@pytest.fixture
def rig() -> Iterator[tuple[EmulatedGrbl, Grbl]]:
    """The driver on the emulator, homed, at START, with the set-up's records drained."""
    emu = emulator()
    g = connect(emu)
    g.drain_commands()
    g.drain_status()
    yield emu, g
    g.close()
    emu.stop()


def path(duration_s: float = 1.5, start=START, n: int = 151) -> tuple[np.ndarray, ...]:
    t = np.linspace(0.0, duration_s, n)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration_s)  # starts and ends at rest
    return t, start[0] + 40.0 * s, start[1] + 25.0 * s


def assert_stopped(emu: EmulatedGrbl) -> None:
    assert wait_for(lambda: b"\x85" in emu.realtime_bytes()), f"no jog cancel: {emu.realtime_bytes()!r}"
    assert wait_for(emu.at_rest), f"machine still moving: {emu.do(lambda e: e.status_report())}"
    assert b"!" not in emu.realtime_bytes(), "a feed hold leaves GRBL suspended"


def assert_fake_stopped(fake: FakeGrbl) -> None:
    assert wait_for(fake.saw_cancel_without_hold), f"no jog cancel, or a hold: {fake.realtime_bytes()!r}"
    assert wait_for(fake.stopped), f"machine still moving: {fake.state}, {len(fake.blocks)} blocks"


def connect_fake(fake: FakeGrbl, **cfg) -> Grbl:
    g = Grbl(SerialTransport(fake.port), GrblConfig(**cfg), port_name=fake.port)
    g.connect()
    g.home()
    return g


def raise_from_busy(g: Grbl, timeout: float = 5.0) -> BaseException:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            g.busy()
        except Exception as exc:
            return exc
        time.sleep(0.01)
    raise AssertionError("no fault raised")


def carriage(emu: EmulatedGrbl) -> tuple[float, float]:
    """Where the emulated carriage physically is (scene = work frame)."""
    return emu.do(lambda e: e.position_mm)


# --- pure helpers -------------------------------------------------------------------------


def test_plan_segments_known_answer() -> None:
    t = np.array([0.0, 1.0])
    segs = plan_segments(t, np.array([0.0, 60.0]), np.array([0.0, 0.0]), 0.05)
    assert len(segs) == 20
    assert all(f == pytest.approx(3600.0) for *_, f in segs)  # 60 mm/s = 3600 mm/min
    assert segs[-1][1:4] == pytest.approx((1.0, 60.0, 0.0))
    # a standstill in the middle is not sent; the segment after it keeps the plan's timing
    t = np.array([0.0, 0.5, 1.5, 2.0])
    segs = plan_segments(t, np.array([0.0, 10.0, 10.0, 20.0]), np.zeros(4), 0.05)
    assert all(abs(s[3]) < 1e-12 for s in segs)
    ends_xy = np.array([(0.0, 0.0)] + [(s[2], s[3]) for s in segs])
    assert np.hypot(*np.diff(ends_xy, axis=0).T).sum() == pytest.approx(20.0)  # the path, once
    assert [s[4] for s in segs if s[1] - s[0] < 0.06] == pytest.approx([1200.0] * (len(segs) - 1))
    ends = [s[2] for s in segs]
    assert ends == sorted(ends) and ends[-1] == pytest.approx(20.0)
    jump = [s for s in segs if s[1] - s[0] > 0.06]
    assert len(jump) == 1 and jump[0][0] == pytest.approx(0.5) and jump[0][1] == pytest.approx(1.55)


def test_plan_segments_on_the_step_grid_keep_the_plan_s_time() -> None:
    """A slow start streamed as 50 ms segments begins with moves of a few micrometres, which
    GRBL rounds to empty blocks and drops with their time (planner.c `lround`; 0.025 mm steps at
    $100 = 40): the machine then runs ahead of the plan by those segments' time. With the step
    size, `plan_segments` merges them: every segment moves at least one step along some axis, so
    no target rounds onto the one before, and the segments' times still tile the plan."""
    t = np.linspace(0.0, 3.0, 301)
    ramp = 0.5 - 0.5 * np.cos(np.pi * t / 3.0)  # from rest, smoothly: ~3 mm in 3 s
    x, y = 72.5 + 3.0 * ramp * ramp, 72.5 + 1.0 * ramp * ramp
    step = (0.025, 0.025)

    def steps(v: float) -> int:  # C's lround on the grid
        return math.floor(v / 0.025 + 0.5)

    plain = plan_segments(t, x, y, 0.05)
    on_grid = plan_segments(t, x, y, 0.05, step_mm=step)
    for segs, empty in ((plain, True), (on_grid, False)):
        ends = [(x[0], y[0])] + [(s[2], s[3]) for s in segs]
        rounded = [(steps(a), steps(b)) for a, b in ends]
        assert any(p == q for p, q in itertools.pairwise(rounded)) == empty
        assert segs[0][0] == 0.0 and all(a[1] == b[0] for a, b in itertools.pairwise(segs))
        assert segs[-1][2:4] == pytest.approx((x[-1], y[-1]))
    assert len(on_grid) < len(plain)
    assert all(max(abs(b[2] - a[2]), abs(b[3] - a[3])) >= 0.025 for a, b in itertools.pairwise(on_grid))
    with pytest.raises(ValueError, match="step_mm"):
        plan_segments(t, x, y, 0.05, step_mm=(-0.025, 0.025))


def test_tracking_stats_finds_a_pure_delay() -> None:
    class S:
        def __init__(self, t, x, y):
            self.t_host_s, self.x_mm, self.y_mm = t, x, y

    t = np.linspace(0, 2, 201)
    x = 50 + 30 * np.sin(2 * np.pi * t / 2)
    y = 40 + 20 * np.cos(2 * np.pi * t / 2)
    ts = np.arange(0.2, 1.9, 0.05)
    for lag in (0.08, 0.0, -0.035):  # behind the plan, on it, ahead of it
        rep = [S(100.0 + tt, np.interp(tt - lag, t, x), np.interp(tt - lag, t, y)) for tt in ts]
        st = tracking_stats(t, x, y, 100.0, rep)
        assert st.lag_s == pytest.approx(lag, abs=0.003)
        assert st.rms_at_lag_mm < 0.2 and (lag == 0.0 or st.rms_mm > 0.2)
        assert st.n_reports == len(ts)


def test_config_is_validated_by_name() -> None:
    with pytest.raises(GrblConfigError, match="poll_hz"):
        GrblConfig(poll_hz=0)
    with pytest.raises(GrblConfigError, match="workspace_mm"):
        GrblConfig(workspace_mm=(10, 10, 5, 20))
    with pytest.raises(GrblConfigError, match="lookahead_s"):
        GrblConfig(segment_s=0.1, lookahead_s=0.05)
    with pytest.raises(GrblConfigError, match="reset_on_connect"):
        GrblConfig(reset_on_connect="sometimes")


# --- connecting ---------------------------------------------------------------------------


def test_connect_reads_settings_limits_and_passes_the_gantry_checker(rig) -> None:
    emu, g = rig
    assert g.limits.vmax_mm_s == (120.0, 120.0)  # $110 = 7200 mm/min
    assert g.limits.amax_mm_s2 == (500.0, 500.0)
    # the token inside 200 mm of travel, 0.05 mm off the soft-limit edge (float32 in GRBL)
    assert g.limits.workspace_mm == (0.05, 0.05, 145.0, 145.0)
    assert g.envelope_mm == (0.0, 0.0, 200.0, 200.0)
    assert g.position_mm() == (10.0, 10.0) and carriage(emu) == pytest.approx((10.0, 10.0), abs=1e-6)
    assert g.build_options is not None and "Z" in g.build_options.codes
    assert g.settings is not None and g.settings.soft_limits
    devices.check_gantry(g)
    assert not g.busy()


@pytest.mark.pty
def test_unknown_firmware_is_refused() -> None:
    fake = FakeGrbl(banner=b"\r\nGrbl 0.9j ['$' for help]\r\n")  # FakeGrbl: another firmware's banner
    try:
        with pytest.raises(GrblFirmwareError, match=r"0\.9j"):
            connect_fake(fake)
    finally:
        fake.close()


@pytest.mark.pty
def test_a_silent_port_times_out_clearly() -> None:
    master, slave = os.openpty()  # a port with nothing behind it (a wrong device, a dead board)
    tty.setraw(slave)
    port = os.ttyname(slave)
    try:
        g = Grbl(SerialTransport(port), GrblConfig(banner_timeout_s=0.3), port_name=port)
        with pytest.raises(GrblTimeout, match="no GRBL banner"):
            g.connect()
    finally:
        os.close(slave)
        os.close(master)


def test_work_offsets_and_negative_machine_space() -> None:
    """A real X-Carve: machine space [-travel, 0] (no HOMING_FORCE_SET_ORIGIN), homed to the
    -X -Y switches at -200, G54 zero at the token corner; MPos and WPos reports alike."""
    for mask in (3, 2):  # MPos + Bf:, WPos + Bf:
        emu = EmulatedGrbl(EmulatorConfig(workspace_mm=(-200.0, -200.0, 0.0, 0.0), machine_origin="scene",
                                          start_mm=(-170.0, -165.0), settings={**SETTINGS, 10: mask}))
        try:
            # the offset stored as a user sets it (GRBL keeps it in EEPROM), then a power cycle;
            # until then the token lies outside the travel: a workspace in machine coordinates
            g = connect(emu, home=False, workspace_mm=(-190.0, -190.0, -10.0, -10.0))
            g.unlock()
            g.command("G10L2P1X-190Y-195")
            g.close()
            emu.do(lambda e: e.power_on())
            g = connect(emu, at=None)
            assert g.build_options is not None and "Z" not in g.build_options.codes
            assert g.envelope_mm == (-10.0, -5.0, 190.0, 195.0)
            assert g.position_mm() == pytest.approx((-10.0, -5.0), abs=1e-3)  # the switches
            g.move_to(40.0, 50.0, 6000)
            g.wait(5)
            assert g.position_mm() == pytest.approx((40.0, 50.0), abs=1e-3)
            assert emu.do(lambda e: e.machine_position_mm) == pytest.approx((-150.0, -145.0), abs=1e-3)
            g.close()
        finally:
            emu.stop()


def test_soft_limit_box_inferred_when_the_build_options_do_not_say() -> None:
    """Force-origin firmware that does not report `Z` in [OPT:] (the emulator's box [0, 200]
    with MPos = scene): the position decides. The board keeps its position over the port open."""
    emu = EmulatedGrbl(EmulatorConfig(workspace_mm=(0.0, 0.0, 200.0, 200.0), machine_origin="scene",
                                      start_mm=(50.0, 60.0), homed_at_start=True, settings=SETTINGS),
                       dtr_reset=False)
    g = connect(emu, home=False, reset_on_connect="soft")
    try:
        assert g.build_options is not None and "Z" not in g.build_options.codes
        assert g.envelope_mm == (0.0, 0.0, 200.0, 200.0)
        assert "inferred" in g.envelope_source
        assert g.limits.workspace_mm == (0.05, 0.05, 145.0, 145.0)
    finally:
        g.close()
        emu.stop()


def test_workspace_outside_travel_is_refused() -> None:
    emu = emulator(travel=(100.0, 100.0))
    try:
        with pytest.raises(GrblConfigError, match="outside the machine's travel"):
            connect(emu, workspace_mm=(0.0, 0.0, 145.0, 145.0))
    finally:
        emu.stop()


# --- motion -------------------------------------------------------------------------------


def test_follow_streams_short_jogs_with_a_shallow_queue(rig) -> None:
    emu, g = rig
    n0 = len(emu.jog_lines())
    emu.do(lambda e: setattr(emu, "max_queued_blocks", 0))
    t, x, y = path(1.5)
    g.follow(t, x, y)
    g.wait(10)
    cfg = g.config
    jogs = emu.jog_lines()[n0:]
    assert len(jogs) == pytest.approx(1.5 / cfg.segment_s, abs=1)
    assert emu.do(lambda e: e.rx_lost_bytes) == 0 and emu.max_rx_bytes <= cfg.rx_buffer_bytes - 1
    assert 2 <= emu.max_queued_blocks <= cfg.max_queued_blocks  # the firmware's planner
    cmds = g.drain_commands()
    status = g.drain_status()
    assert len(cmds) == len(jogs)
    assert all(c.t_host_s <= c.t_due_s for c in cmds)
    assert all(c.t_ack_s >= c.t_host_s for c in cmds)
    # never more than lookahead of motion sent ahead of the plan's clock
    t0 = cmds[0].t_host_s
    lead = [(c.t_due_s - t0) - (c.t_host_s - t0) for c in cmds]
    assert max(lead) <= cfg.lookahead_s + cfg.segment_s + 0.02
    assert len(status) >= 1.5 * cfg.poll_hz * 0.7
    stats = g.tracking()
    assert stats is not None and stats.n_reports >= 1.5 * cfg.poll_hz * 0.7
    # the emulator starts a jog milliseconds after it arrives: the best lag is 10-15 ms, two or
    # three steps of tracking_stats' 5 ms grid, and one of 0 was seen (a stamp late by as much);
    # never more than what the driver sends ahead
    assert 0.0 <= stats.lag_s < cfg.lookahead_s + 0.1
    assert stats.rms_at_lag_mm < 0.5
    assert g.position_mm() == pytest.approx((x[-1], y[-1]), abs=0.01)
    assert carriage(emu) == pytest.approx((x[-1], y[-1]), abs=0.01)


def nothing_sent_since(emu: EmulatedGrbl, g: Grbl, jogs: list[str]) -> bool:
    """An empty line's ok: every byte written before it has reached the controller; no jog."""
    assert g.query("") == []
    return emu.jog_lines() == jogs


def test_targets_outside_the_workspace_are_refused_before_sending(rig) -> None:
    emu, g = rig
    jogs = emu.jog_lines()
    with pytest.raises(WorkspaceError, match="outside the workspace"):
        g.move_to(150.0, 10.0)
    t, x, y = path(1.0)
    x = x.copy()
    x[60] = 146.0
    with pytest.raises(WorkspaceError, match="path point 60"):
        g.follow(t, x, y)
    assert nothing_sent_since(emu, g, jogs)


@pytest.mark.parametrize("mutate,match", [
    (lambda t, x, y: (t, x * np.nan, y), "NaN"),
    (lambda t, x, y: (t[::-1], x, y), "increase"),
    (lambda t, x, y: (t / 20, x, y), "mm/s on x"),
    (lambda t, x, y: (t, x + 5, y), "move_to"),
    (lambda t, x, y: (t[:1], x[:1], y[:1]), "two points"),
    (lambda t, x, y: (t, x[:-1], y), "one length"),
])
def test_bad_paths_are_refused_before_sending(rig, mutate, match) -> None:
    emu, g = rig
    jogs = emu.jog_lines()
    with pytest.raises(PathError, match=match):
        g.follow(*mutate(*path(1.0)))
    assert nothing_sent_since(emu, g, jogs)


def test_move_to_and_stop(rig) -> None:
    emu, g = rig
    g.move_to(100.0, 100.0, 3000)
    assert g.busy()
    assert wait_for(lambda: g.position_mm()[0] > 15.0)
    g.stop()
    assert wait_for(emu.at_rest)
    assert wait_for(lambda: not g.busy())
    x, y = g.position_mm()
    assert 15.0 < x < 30.0 and x == pytest.approx(y, abs=0.01)
    # the driver's last report is the machine, to the step grid (half of 0.025 mm at $100 = 40)
    assert carriage(emu) == pytest.approx((x, y), abs=0.0125 + 1e-9)
    assert b"\x85" in emu.realtime_bytes() and b"!" not in emu.realtime_bytes()
    assert g.fault is None
    cmd = g.drain_commands()[0]
    assert cmd.x_mm == 100.0 and cmd.feed_mm_min == 3000.0
    assert cmd.t_due_s - cmd.t_host_s == pytest.approx(math.hypot(90, 90) / 50 + 50 / 500, rel=1e-6)
    # the machine is usable again at once
    g.move_to(20.0, 20.0, 6000)
    g.wait(5)
    assert g.position_mm() == pytest.approx((20.0, 20.0), abs=1e-3)


def test_stop_during_follow(rig) -> None:
    emu, g = rig
    t, x, y = path(2.0)
    g.follow(t, x, y)
    assert wait_for(lambda: g.position_mm()[0] > 20.0)
    g.stop()
    assert wait_for(emu.at_rest, 1.0)
    assert wait_for(lambda: not g.busy(), 1.0) and g.fault is None
    assert carriage(emu)[0] < x[-1] - 5.0  # stopped mid-path
    n = len(emu.jog_lines())
    time.sleep(0.3)  # a window in which nothing may be sent
    assert len(emu.jog_lines()) == n


def test_alarm_at_connect_refuses_motion_until_unlocked() -> None:
    emu = emulator()  # $22=1: GRBL powers up in Alarm after the port open (the homing lock)
    g = connect(emu, home=False)
    try:
        assert g.alarm_on_connect and g.state == "Alarm"
        with pytest.raises(GrblAlarm, match=r"\$H"):
            g.move_to(20.0, 20.0)
        assert emu.jog_lines() == []
        g.unlock()
        assert wait_for(lambda: g.state == "Idle")
        # unlocked, but with homing enabled the position after the reset means nothing
        with pytest.raises(GrblPositionUnknown, match=r"home it"):
            g.move_to(20.0, 20.0)
        with pytest.raises(GrblConfigError, match=r"\$22=1"):
            g.confirm_position()
        assert emu.jog_lines() == []
        g.home()
        assert g.position_mm() == (0.0, 0.0) and carriage(emu) == pytest.approx((0.0, 0.0), abs=1e-6)
        g.move_to(20.0, 20.0, 6000)
        g.wait(5)
        assert g.position_mm() == pytest.approx((20.0, 20.0), abs=1e-3)
        g.home()  # homing again goes back to the switches
        assert wait_for(lambda: g.position_mm() == (0.0, 0.0))
    finally:
        g.close()
        emu.stop()


def test_check_mode_and_settings_one_at_a_time(rig) -> None:
    emu, g = rig
    g.check_mode(True)
    assert g.state == "Check"
    g.query("G1X50.000Y50.000F1000.0")  # parsed, not run (GRBL refuses $J= in check mode)
    assert carriage(emu) == pytest.approx(START, abs=1e-6)
    g.check_mode(False)
    assert wait_for(lambda: g.state == "Idle")
    g.set_setting(110, 6000)
    assert g.limits.vmax_mm_s[0] == pytest.approx(100.0)
    assert "$110=6000" in emu.lines() and emu.do(lambda e: e.settings[110]) == 6000.0
    with pytest.raises(ValueError, match=r"\$999"):
        g.set_setting(999, 1)
    with pytest.raises(GrblError) as ei:
        g.command("$GG")
    assert ei.value.code == 3 and "not recognized" in ei.value.meaning
    assert g.fault is None  # a refused command when idle does not latch a fault


# --- faults -------------------------------------------------------------------------------


def test_soft_limit_refusal_by_the_controller() -> None:
    """Our workspace wrongly larger than the machine's travel: GRBL answers error:15."""
    emu = emulator(travel=(40.0, 200.0))
    g = connect(emu, envelope_mm=(0.0, 0.0, 200.0, 200.0))
    try:
        g.follow(*path(1.5))
        exc = raise_from_busy(g)
        assert isinstance(exc, GrblError) and exc.code == 15
        assert "exceeds machine travel" in exc.meaning and "$J=" in exc.line
        assert_stopped(emu)
        assert carriage(emu)[0] <= 40.0 + 1e-6
        assert g.drain_commands() and g.drain_status()
        with pytest.raises(GrblError):
            g.move_to(20, 20)  # latched until cleared
    finally:
        g.close()
        emu.stop()


def test_alarm_during_a_jog() -> None:
    emu = emulator()
    g = connect(emu)
    try:
        n0 = len(emu.jog_lines())
        emu.alarm_after_jogs(n0 + 12)
        g.follow(*path(1.5))
        exc = raise_from_busy(g)
        assert isinstance(exc, GrblAlarm) and exc.code == 1 and "Hard limit" in exc.meaning
        assert wait_for(emu.at_rest) and b"!" not in emu.realtime_bytes()
        cmds, status = g.drain_commands(), g.drain_status()
        assert len(cmds) >= n0 + 12 and len(status) >= 4
        assert all(s.t_host_s <= time.monotonic() for s in status)
        with pytest.raises(GrblAlarm):
            g.wait(1)
        # recovery: a soft reset clears it; the position is not trusted after a hard limit
        g.reset()
        with pytest.raises(GrblAlarm):
            g.move_to(30.0, 30.0, 6000)
        g.home()
        g.move_to(30.0, 30.0, 6000)
        g.wait(5)
        assert g.position_mm() == pytest.approx((30.0, 30.0), abs=1e-3)
    finally:
        g.close()
        emu.stop()


@pytest.mark.pty
def test_disconnect_mid_stream() -> None:
    emu = emulator(pty=True)
    g = connect(emu)
    try:
        n0 = len(emu.jog_lines())
        g.follow(*path(2.0))
        assert wait_for(lambda: len(emu.jog_lines()) >= n0 + 8)
        at_fault = carriage(emu)
        emu.disconnect()
        exc = raise_from_busy(g)
        assert isinstance(exc, GrblDisconnected) and isinstance(exc, ConnectionError)
        assert "link lost" in str(exc)
        # the machine stops on its own within the shallow queue: GRBL plans to rest at its end
        cfg = g.config
        assert wait_for(emu.at_rest)
        x, y = carriage(emu)
        assert 0.0 < math.hypot(x - at_fault[0], y - at_fault[1]) <= cfg.max_queued_blocks * 120.0 * cfg.segment_s
        assert len(g.drain_commands()) >= 7 and g.drain_status()
        with pytest.raises(GrblDisconnected):
            g.move_to(20, 20)
        g.stop()  # does not hang on a dead port
    finally:
        g.close()
        emu.stop()


@pytest.mark.pty
def test_garbage_on_the_line() -> None:
    fake = FakeGrbl()  # FakeGrbl: a garbage line after an ok (the emulator always speaks GRBL)
    fake.garbage_on_jog = 5
    g = connect_fake(fake)
    try:
        g.follow(*path(1.5))
        exc = raise_from_busy(g)
        assert isinstance(exc, GrblProtocolError) and "garbage" in str(exc)
        assert_fake_stopped(fake)
        assert len(g.drain_commands()) >= 5 and g.drain_status()
    finally:
        g.close()
        fake.close()


@pytest.mark.pty
def test_a_missing_ok() -> None:
    # FakeGrbl: an ok that never comes (the emulator answers every line; a lost ok is recovered)
    fake = FakeGrbl()
    fake.drop_ok_on_jog = 5
    g = connect_fake(fake, reply_timeout_s=0.4)
    try:
        g.follow(*path(2.0))
        exc = raise_from_busy(g)
        assert isinstance(exc, GrblTimeout) and "no reply to '$J=" in str(exc)
        assert_fake_stopped(fake)
        assert len(g.drain_commands()) >= 5
    finally:
        g.close()
        fake.close()


def test_a_reset_from_elsewhere_mid_stream(rig) -> None:
    """Another program's soft reset while the machine moves: GRBL aborts with ALARM:3 (a brown-
    out's banner alone: tests/rig/test_grbl_on_emulator.py)."""
    emu, g = rig
    g.follow(*path(1.5))
    assert wait_for(lambda: len(emu.jog_lines()) >= 6)
    emu.do(lambda e: e.receive(b"\x18"))
    exc = raise_from_busy(g)
    assert isinstance(exc, GrblAlarm) and exc.code == 3 and "Reset while in motion" in exc.meaning
    assert wait_for(emu.at_rest) and emu.do(lambda e: e.state) == "Alarm"
    assert g.wait_stopped(1.0) and not g.position_known  # re-home: steps may have been lost
    n = len(emu.jog_lines())
    time.sleep(0.3)  # a window in which nothing more may be sent
    assert len(emu.jog_lines()) == n
    assert g.drain_commands()


def test_every_report_is_paired_with_the_one_query_outstanding(rig) -> None:
    """The driver keeps one `?` outstanding: each report carries its query's time, before its
    arrival, and the next query is sent only after it arrived. (While homing GRBL answers no
    query, grbl/limits.c:320, so the queries the driver gave up on then leave the reports of the
    next `status_timeout_s` unpaired: the test starts after that.)"""
    _, g = rig
    time.sleep(GrblConfig().status_timeout_s)
    g.drain_status()
    g.follow(*path(1.0))
    g.wait(5)
    st = g.drain_status()
    assert len(st) >= 8
    tq = np.array([r.t_query_s for r in st])
    th = np.array([r.t_host_s for r in st])
    assert np.isfinite(tq).all()
    assert (tq < th).all() and (th - tq < 0.2).all()
    assert (tq[1:] >= th[:-1]).all()  # never two outstanding


@pytest.mark.pty
def test_a_lost_status_reply_is_given_up_on_and_the_ambiguous_reports_not_paired() -> None:
    """GRBL drops a `?` (a reset, a garbled byte): after `status_reply_timeout_s` the driver asks
    again; for `status_timeout_s` after that a reply may answer either query, so those reports
    carry no query time, and the ones after are paired again."""
    fake = FakeGrbl()
    g = connect_fake(fake, status_reply_timeout_s=0.15, status_timeout_s=0.35)
    try:
        g.drain_status()
        n0 = len(fake.query_times)
        fake.drop_status_replies = 1
        assert wait_for(lambda: fake.drop_status_replies == 0)
        time.sleep(1.0)
        st = g.drain_status()
        tq = np.array([r.t_query_s for r in st])
        th = np.array([r.t_host_s for r in st])
        lost = np.flatnonzero(np.isnan(tq))
        assert len(lost) >= 1 and np.array_equal(lost, np.arange(lost[0], lost[-1] + 1)), tq
        assert th[lost[-1]] - th[lost[0]] < 0.35  # within status_timeout_s of the give-up
        assert lost[-1] + 3 < len(tq) and np.isfinite(tq[lost[-1] + 1:]).all()
        # the queries came every poll period (0.1 s), except once: the timeout's wait
        gaps = np.diff(fake.query_times[n0 - 1:])
        assert ((gaps > 0.145) & (gaps < 0.2)).sum() == 1, gaps
        assert g.fault is None
    finally:
        g.close()
        fake.close()


@pytest.mark.pty
def test_status_reports_stop_coming() -> None:
    fake = FakeGrbl()  # FakeGrbl: status reports that stop while the rest talks (a hung firmware)
    g = connect_fake(fake, status_timeout_s=0.3)
    try:
        g.follow(*path(2.0))
        assert wait_for(lambda: fake.n_jogs >= 3)
        fake.freeze_status = True
        exc = raise_from_busy(g)
        assert isinstance(exc, GrblTimeout) and "no status report" in str(exc)
        assert_fake_stopped(fake)
        assert g.drain_status()
    finally:
        g.close()
        fake.close()


def test_host_watchdog() -> None:
    emu = emulator()
    g = connect(emu, host_watchdog_s=0.3)
    try:
        g.follow(*path(3.0))
        time.sleep(0.7)  # the host loop "hangs": no calls into the driver (what is tested)
        assert g.fault is not None
        exc = raise_from_busy(g)
        assert isinstance(exc, GrblWatchdog) and "host loop silent" in str(exc)
        assert_stopped(emu)
        assert carriage(emu)[0] < path(3.0)[1][-1] - 5.0
        assert g.drain_commands()
    finally:
        g.close()
        emu.stop()


def test_context_manager_stops_on_exception() -> None:
    emu = emulator()
    g = connect(emu)
    try:
        with pytest.raises(KeyError), g:
            g.follow(*path(3.0))
            assert wait_for(lambda: g.position_mm()[0] > 12.0)
            raise KeyError("the host loop failed")
        assert_stopped(emu)
        n = len(emu.jog_lines())
        time.sleep(0.2)  # a window in which nothing more may be sent
        assert len(emu.jog_lines()) == n
    finally:
        emu.stop()


def grbl_junction_speed(u1: np.ndarray, u2: np.ndarray, accel: float, deviation: float) -> float:
    """GRBL 1.1's junction speed limit between unit vectors u1 -> u2 (planner.c)."""
    cos_theta = -float(np.dot(u1, u2))
    if cos_theta <= -0.999999:
        return math.inf  # straight on
    sin_half = math.sqrt(0.5 * (1.0 - cos_theta))
    return math.sqrt(accel * deviation * sin_half / (1.0 - sin_half))


def test_smoothed_segments_keep_grbl_junctions_above_the_planned_speed() -> None:
    # a circle of 50 mm radius at 80 mm/s: normal acceleration 128 mm/s^2
    R, v = 50.0, 80.0
    T = 2 * math.pi * R / v
    t = np.linspace(0, T, 60)  # coarse knots (~0.1 s), as a planner writes them
    x = 72.5 + R * np.cos(v * t / R)
    y = 72.5 + R * np.sin(v * t / R)
    plain = plan_segments(t, x, y, 0.05)
    smooth = plan_segments(t, x, y, 0.05, smooth=True, junction_accel_mm_s2=500.0,
                           junction_deviation_mm=0.01, workspace_mm=(0, 0, 145, 145))

    def junction_ratio(segs):
        pts = np.array([[x[0], y[0]]] + [[s[2], s[3]] for s in segs])
        d = np.diff(pts, axis=0)
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        return min(grbl_junction_speed(u[i], u[i + 1], 500.0, 0.01) for i in range(len(u) - 1)) / v

    assert junction_ratio(smooth) >= 1.4  # GRBL may keep the planned speed at every corner
    assert junction_ratio(plain) < 1.0  # corners at the knots force it to slow down
    ends = np.array([[s[2], s[3]] for s in smooth])
    assert np.allclose(np.hypot(ends[:, 0] - 72.5, ends[:, 1] - 72.5), R, atol=0.05)
    assert all(0.015 - 1e-9 <= s[1] - s[0] <= 0.05 + 1e-9 for s in smooth[:-1])
    feeds = np.array([s[4] for s in smooth]) / 60
    assert np.allclose(feeds, v, rtol=0.01)


def test_pace_keeper_speeds_up_as_the_delay_grows_and_holds_a_constant_delay() -> None:
    from opt.segments import PaceKeeper

    t = np.linspace(0.0, 4.0, 401)
    x, y = 10.0 + 20.0 * t, 10.0 + 5.0 * np.sin(t)  # 20 mm/s along x
    segs = plan_segments(t, x, y, 0.05)
    pk = PaceKeeper(segs, float(x[0]), float(y[0]), time_constant_s=1.0)
    # the machine 0.05 s behind for the reference window, then 0.15 s behind
    for ts in np.arange(0.05, 1.0, 0.05):
        pk.report(ts, float(np.interp(ts - 0.05, t, x)), float(np.interp(ts - 0.05, t, y)))
    assert pk.factor == 1.0 and pk.reference_delay_s is None  # still measuring the reference
    f = pk.report(1.5, float(np.interp(1.35, t, x)), float(np.interp(1.35, t, y)))
    assert pk.reference_delay_s == pytest.approx(0.05, abs=0.002)
    assert pk.delay_s == pytest.approx(0.15, abs=0.002) and f == pytest.approx(1.10, abs=0.003)
    f = pk.report(2.0, float(np.interp(2.0 - 0.05, t, x)), float(np.interp(1.95, t, y)))
    assert f == pytest.approx(1.0, abs=0.003)  # back on the reference delay
    f = pk.report(2.5, float(np.interp(2.5 - 0.6, t, x)), float(np.interp(1.9, t, y)))
    assert f == 1.15  # clipped (and the search window keeps the estimate near the last one)


@pytest.mark.pty
def test_the_driver_in_its_own_process_forwards_calls_errors_faults_and_logs(caplog) -> None:
    import logging

    from rig.grbl.process import GrblProcess

    emu = emulator(pty=True)  # $22=1: in Alarm after the child's port open (the homing lock)
    try:
        with caplog.at_level(logging.INFO, logger="rig.grbl.device"):
            g = GrblProcess.open(emu.port, GrblConfig())
            try:
                assert g.state == "Alarm" and not g.position_known
                assert g.limits.vmax_mm_s == (120.0, 120.0)
                with pytest.raises(GrblAlarm, match=r"\$H") as info:  # raised in the child
                    g.move_to(20.0, 20.0)
                assert info.value.code is None and "Alarm" in info.value.meaning
                g.home()
                g.move_to(20.0, 20.0, 6000)
                g.wait(5)
                assert g.position_mm() == pytest.approx((20.0, 20.0), abs=1e-3)
                assert g.drain_status() and g.fault is None
                g.move_to(80.0, 80.0, 3000)
                assert wait_for(lambda: emu.do(lambda e: e.state) == "Jog")
                emu.do(lambda e: e.trigger_alarm(1))
                assert wait_for(lambda: g.fault is not None)
                assert isinstance(g.fault, GrblAlarm) and g.fault.code == 1  # a fault as a value
            finally:
                g.close()
        assert "ALARM:1" in caplog.text  # the child's log lines reach the parent's logging
    finally:
        emu.stop()
