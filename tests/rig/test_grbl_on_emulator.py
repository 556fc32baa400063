"""The Grbl driver on the firmware-true emulator, in memory (no pty): homing after the port
open's reset, the queue bound without `Bf:`, fault stops that end at rest and responsive, a
pause mid-path, noisy links, the workspace margin."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest

from rig.grbl import (
    Grbl,
    GrblAlarm,
    GrblConfig,
    GrblError,
    GrblInterrupted,
    GrblPositionUnknown,
    GrblProtocolError,
    PathError,
)
from sim.grbl import PROJECT_SETTINGS, EmulatorConfig
from tests.rig.emulated import EmulatedGrbl
from tests.rig.polling import wait_for


def open_driver(emu: EmulatedGrbl, *, home: bool = True, **cfg) -> Grbl:
    g = Grbl(emu, GrblConfig(reset_on_connect="soft", **cfg), port_name="emulator")
    g.connect()
    if home:
        g.home()
    return g


@pytest.fixture
def rig() -> Iterator[tuple[EmulatedGrbl, Grbl]]:
    # the project's X-Carve but with the stock status mask: no Bf: until the driver asks
    emu = EmulatedGrbl(settings={**PROJECT_SETTINGS, 10: 1, 25: 6000.0, 24: 600.0})
    g = open_driver(emu)
    yield emu, g
    g.close()
    emu.stop()


def path(duration_s: float = 1.5, start=(20.0, 20.0), dx: float = 60.0, dy: float = 30.0):
    t = np.linspace(0.0, duration_s, int(duration_s * 100) + 1)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration_s)
    return t, start[0] + dx * s, start[1] + dy * s


def at_rest_and_responsive(g: Grbl, emu: EmulatedGrbl) -> None:
    assert wait_for(lambda: emu.do(lambda e: e.state) == "Idle"), emu.do(lambda e: e.status_report())
    assert emu.do(lambda e: e.planner.queued) == 0
    assert b"!" not in emu.realtime_bytes()  # never left suspended by a feed hold
    g.clear_fault()
    assert g.query("") == []  # GRBL parses lines again


# --- after the reset: homing ----------------------------------------------------------------


def test_the_port_open_loses_the_position_and_home_finds_it() -> None:
    emu = EmulatedGrbl(settings={**PROJECT_SETTINGS, 25: 6000.0, 24: 600.0}, start_mm=(40.0, 30.0))
    g = open_driver(emu, home=False)
    try:
        assert g.alarm_on_connect and not g.position_known
        g.unlock()
        with pytest.raises(GrblPositionUnknown, match="home it"):
            g.move_to(10.0, 10.0)
        assert emu.jog_lines() == []
        g.home()
        assert g.position_known
        # the virtual carriage was found: GRBL's position is the carriage's again
        assert emu.do(lambda e: e.position_known)
        g.move_to(10.0, 10.0, 3000)
        g.wait(10)
        assert emu.do(lambda e: e.position_mm) == pytest.approx((10.0, 10.0), abs=1e-3)
    finally:
        g.close()
        emu.stop()


def test_without_homing_the_user_confirms_the_position() -> None:
    emu = EmulatedGrbl(settings={10: 1}, start_mm=(40.0, 30.0))  # stock: $22=0, no alarm lock
    g = open_driver(emu, home=False)
    try:
        assert g.state == "Idle" and not g.position_known
        with pytest.raises(GrblPositionUnknown, match="confirm"):
            g.move_to(10.0, 10.0)
        assert g.confirm_position() == pytest.approx((0.0, 0.0))  # MPos 0 after the reset
        g.move_to(10.0, 10.0, 3000)
        g.wait(10)
    finally:
        g.close()
        emu.stop()


# --- Bf: and the queue bound ----------------------------------------------------------------


def test_buffer_state_is_asked_for_and_the_mask_restored_on_close(rig) -> None:
    emu, g = rig
    assert g.settings is not None and int(g.settings.values[10]) == 3
    assert emu.do(lambda e: e.settings[10]) == 3
    seen: list[int] = []
    orig = emu.g.step

    def step(dt: float) -> None:
        orig(dt)
        seen.append(emu.g.planner.queued)

    emu.g.step = step  # type: ignore[method-assign]
    t, x, y = path(1.5)
    g.move_to(float(x[0]), float(y[0]), 3000)
    g.wait(10)
    g.follow(t, x, y)
    g.wait(10)
    assert g.last_status is not None and g.last_status.planner_free is not None
    assert max(seen) <= g.config.max_queued_blocks  # the bound holds on the firmware's planner
    g.close()
    assert emu.do(lambda e: e.settings[10]) == 1


def test_the_mask_is_restored_after_a_hard_limit_alarm_too(rig) -> None:
    """GRBL halted by ALARM:1 answers nothing but a reset (protocol.c): close() resets it (no
    motion: it is halted) and writes $10 back in Alarm; the position is lost."""
    emu, g = rig
    g.move_to(80.0, 60.0, 3000)
    time.sleep(0.3)
    emu.do(lambda e: e.trigger_alarm(1))
    assert wait_for(lambda: g.fault is not None)
    assert isinstance(g.fault, GrblAlarm) and g.fault.code == 1
    assert emu.do(lambda e: e.settings[10]) == 3
    g.close()
    assert emu.do(lambda e: e.settings[10]) == 1
    assert emu.do(lambda e: e.state) == "Alarm" and not g.position_known


# --- fault stops ------------------------------------------------------------------------------


def test_an_error_mid_path_stops_at_rest_with_nothing_buffered_and_no_hold(rig) -> None:
    emu, g = rig
    t, x, y = path(2.0)
    g.move_to(float(x[0]), float(y[0]), 3000)
    g.wait(10)
    # a work offset change mid-path turns the next jogs into soft-limit refusals (error:15)
    g.follow(t, x, y)
    time.sleep(0.6)
    emu.do(lambda e: e._coord_offsets[0].__setitem__(0, -200.0))
    with pytest.raises(GrblError, match="error:15"):
        g.wait(10)
    assert g.wait_stopped(5)
    at_rest_and_responsive(g, emu)


def test_a_held_machine_with_jogs_buffered_is_reset_not_left_held(rig) -> None:
    emu, g = rig
    g.move_to(20.0, 20.0, 3000)
    g.wait(10)
    # `!` at rest: Hold:0, then jogs arrive and stay unparsed in the receive buffer
    emu.do(lambda e: e.receive(b"!"))
    time.sleep(0.05)
    for _ in range(2):
        g.transport.write(b"$J=G91X5F1000\n")
    time.sleep(0.1)
    assert emu.do(lambda e: e.status_report()).startswith("<Hold:0")
    state = g._stop_motion()
    assert state == "Idle"
    assert emu.do(lambda e: e._rx) == bytearray()
    time.sleep(0.3)
    assert emu.do(lambda e: e.position_mm) == pytest.approx((20.0, 20.0), abs=1e-3)  # nothing ran
    assert g.position_known  # reset from rest: GRBL kept its position
    assert g.query("") == []


def test_resume_refuses_while_lines_are_pending(rig) -> None:
    emu, g = rig
    emu.do(lambda e: e.receive(b"!"))
    time.sleep(0.05)
    p = g._send_line("$J=G91X5F1000", "motion")
    with pytest.raises(PathError, match="buffered"):
        g.resume()
    g.reset()
    assert p.done.is_set()


def test_jogs_accepted_after_the_cancel_are_cancelled_too(rig) -> None:
    emu, g = rig
    g.move_to(20.0, 20.0, 3000)
    g.wait(10)
    # a long jog, then more queued behind it in the receive buffer: a single cancel would let
    # the buffered ones start once it completes (protocol.c suspend loop)
    for dx in (50.0, 5.0, 5.0, 5.0):
        g._send_line(f"$J=G91X{dx}F6000", "motion")
    time.sleep(0.3)
    assert g._stop_motion() == "Idle"
    x_stop = emu.do(lambda e: e.position_mm[0])
    time.sleep(0.5)
    assert emu.do(lambda e: e.position_mm[0]) == pytest.approx(x_stop, abs=1e-6)
    assert emu.do(lambda e: e.state) == "Idle"
    assert x_stop < 20.0 + 50.0


# --- the pause button, pins -----------------------------------------------------------------


@pytest.mark.parametrize("pin", ["H", "X"])
def test_a_pin_mid_path_stops_the_run(rig, pin: str) -> None:
    emu, g = rig
    t, x, y = path(2.0)
    g.move_to(float(x[0]), float(y[0]), 3000)
    g.wait(10)
    g.follow(t, x, y)
    time.sleep(0.7)
    emu.do(lambda e: e.set_pins(pin))
    with pytest.raises(GrblInterrupted, match="pin"):
        g.wait(10)
    emu.do(lambda e: e.set_pins(""))
    assert g.wait_stopped(5)
    at_rest_and_responsive(g, emu)
    assert len(emu.jog_lines()) < len(t) / 5  # the stream stopped


def test_a_jog_cancel_from_elsewhere_mid_path_is_an_interruption() -> None:
    # long segments with 1 s queued: the flush leaves accepted jogs due well after the Idle
    emu = EmulatedGrbl(settings={**PROJECT_SETTINGS, 25: 6000.0, 24: 600.0})
    g = open_driver(emu, segment_s=0.2, lookahead_s=1.0, max_queued_blocks=12)
    try:
        t, x, y = path(3.0)
        g.move_to(float(x[0]), float(y[0]), 3000)
        g.wait(10)
        has_room = g._planner_has_room
        t_cancel = [math.inf]

        def paused() -> bool:  # nothing in flight at the cancel, nothing sent for 0.4 s after
            return not (-0.3 < time.monotonic() - t_cancel[0] < 0.4) and has_room()

        g._planner_has_room = paused  # type: ignore[method-assign]
        g.follow(t, x, y)
        time.sleep(0.7)
        t_cancel[0] = time.monotonic() + 0.3
        time.sleep(0.3)
        emu.do(lambda e: e.receive(b"\x85"))  # another program's jog cancel
        with pytest.raises(GrblInterrupted, match="Idle in the middle of the path"):
            g.wait(10)
        assert g.wait_stopped(5)
        at_rest_and_responsive(g, emu)
    finally:
        g.close()
        emu.stop()


def test_idle_after_the_stream_ran_late_is_left_to_the_stream_watchdog(rig) -> None:
    _emu, g = rig
    t, x, y = path(2.0)
    g.move_to(float(x[0]), float(y[0]), 3000)
    g.wait(10)
    has_room = g._planner_has_room
    t_start = time.monotonic()

    def starved() -> bool:  # the host stalls 0.45 s: the queue runs dry, GRBL idles
        return not (0.6 < time.monotonic() - t_start < 1.05) and has_room()

    g._planner_has_room = starved  # type: ignore[method-assign]
    g.follow(t, x, y)
    g.wait(10)  # within the 0.5 s stream watchdog: no fault
    assert any(s.state == "Idle" for s in g._follow_status[5:-5])


# --- noisy links ------------------------------------------------------------------------------


def test_an_occasional_garbled_status_is_skipped(rig) -> None:
    emu, g = rig
    emu.corrupt_status = 2
    time.sleep(0.6)
    assert g.n_bad_status == 2 and g.fault is None
    g.move_to(30.0, 30.0, 3000)
    g.wait(10)


def test_many_garbled_status_reports_are_a_fault(rig) -> None:
    emu, g = rig
    emu.corrupt_status = 10
    with pytest.raises(GrblProtocolError, match="unparseable status"):
        wait_for(lambda: g.busy() and False, 2.0)
    assert g.n_bad_status >= 4


def test_a_lost_ok_is_recovered_from_the_status_reports(rig) -> None:
    emu, g = rig
    emu.drop_ok = 1
    t0 = time.monotonic()
    g.move_to(30.0, 30.0, 3000)
    g.wait(10)
    assert g.n_lost_ok == 1 and g.fault is None
    assert time.monotonic() - t0 < g.config.reply_timeout_s
    g.move_to(35.0, 35.0, 3000)
    g.wait(10)


def test_an_unexpected_reset_sends_nothing_more(rig) -> None:
    emu, g = rig
    t, x, y = path(2.0)
    g.move_to(float(x[0]), float(y[0]), 3000)
    g.wait(10)
    g.follow(t, x, y)
    time.sleep(0.5)
    emu.do(lambda e: e.power_on())  # a brown-out or a second program opening the port
    with pytest.raises(GrblProtocolError, match="reset unexpectedly"):
        g.wait(10)
    n = len(emu.written)
    time.sleep(0.5)
    assert len(emu.written) == n
    assert not g.position_known


# --- the margin -------------------------------------------------------------------------------


def test_the_workspace_edge_never_gives_error_15() -> None:
    # travel 100.1 with a work offset of -0.3: X 99.8 at the edge is 100.100006 in float32
    emu = EmulatedGrbl(EmulatorConfig(workspace_mm=(0.0, 0.0, 100.1, 100.1), start_mm=(50.0, 50.0),
                                 settings={**PROJECT_SETTINGS, 25: 6000.0, 24: 600.0}))
    g = open_driver(emu)
    g.command("G10L2P1X0.3Y0")  # stored like GRBL's EEPROM: the next connection sees it
    g.close()
    emu.do(lambda e: e.power_on())  # the next port open: a DTR reset
    g = open_driver(emu)
    try:
        x1 = g.limits.workspace_mm[2]
        assert x1 == pytest.approx(100.1 - 0.3 - 0.05)
        g.move_to(x1, 10.0, 3000)
        g.wait(10)
        assert g.position_mm()[0] == pytest.approx(x1, abs=1e-3)
        assert math.isclose(g.config.edge_margin_mm, 0.05)
    finally:
        g.close()
        emu.stop()


# --- on the plan's clock ----------------------------------------------------------------------


def _lissajous(duration_s: float = 12.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A curvy path near the limits: up to ~92 mm/s and ~350 mm/s^2 per axis, from and to rest."""
    t = np.linspace(0.0, duration_s, int(duration_s * 10) + 1)
    def up(u: np.ndarray) -> np.ndarray:  # 0 -> 1 over 3 s, smoothly
        return 0.5 - 0.5 * np.cos(np.pi * np.clip(u / 3.0, 0.0, 1.0))

    ramp = up(t) * up(duration_s - t)
    return t, 72.5 + 28.0 * ramp * np.sin(3.3 * t), 72.5 + 22.0 * ramp * np.sin(4.0 * t)


@pytest.mark.slow
def test_the_pace_keeper_holds_the_delay_constant_near_full_limits() -> None:
    rms, stats = {}, {}
    for keep in (False, True):
        emu = EmulatedGrbl(settings={**PROJECT_SETTINGS, 25: 6000.0, 24: 600.0}, start_mm=(72.5, 72.5))
        g = open_driver(emu, keep_pace=keep)
        try:
            g.move_to(72.5, 72.5, 6000)
            g.wait(10)
            g.follow(*_lissajous())
            g.wait(30)
            tr = g.last_tracking
            assert tr is not None and tr.n_reports > 0.8 * tr.duration_s * g.config.follow_poll_hz
            rms[keep] = tr.rms_at_lag_mm
            stats[keep] = tr.as_dict()
        finally:
            g.close()
            emu.stop()
    # measured 1.2 against 2.8 mm; the message has both runs' tracking (lag, reports, maximum)
    assert rms[True] <= 1.5 and rms[True] < 0.7 * rms[False], stats
