"""The GRBL emulator against GRBL 1.1h's behaviour, read back through `rig.grbl.protocol`.

Every line the emulator sends here goes through `parse_line` (a reply the driver could not
parse fails the test). The behaviours are the firmware's (gnea/grbl 1.1h, file and line in the
comments); the emulator's own unit tests are tests/sim/test_grbl.py.
"""

from __future__ import annotations

import numpy as np
import pytest

import sim.grbl as emu
from rig.grbl import protocol as P
from sim.grbl import PROJECT_SETTINGS, EmulatorConfig, GrblEmulator


class Host:
    """Bytes in, time on, every reply parsed by the driver's protocol module."""

    def __init__(self, g: GrblEmulator) -> None:
        self.g = g
        self.buf = b""
        self.replies: list[P.Reply] = []

    def send(self, data: bytes | str) -> None:
        self.g.receive(data.encode() if isinstance(data, str) else data)

    def run(self, seconds: float, dt: float = 0.001) -> list[P.Reply]:
        for _ in range(max(1, round(seconds / dt))):
            self.g.step(dt)
        self.buf += self.g.read()
        *done, self.buf = self.buf.split(b"\r\n")
        out = [P.parse_line(d) for d in done if d]
        self.replies += out
        return out

    def status(self) -> P.Status:
        self.send("?")
        st = [r for r in self.run(0.001) if isinstance(r, P.Status)]
        assert len(st) == 1
        return st[0]

    def command(self, line: str, timeout_s: float = 5.0) -> list[P.Reply]:
        self.send(line + "\n")
        out: list[P.Reply] = []
        for _ in range(round(timeout_s / 0.001)):
            out += self.run(0.001)
            if any(isinstance(r, P.Ok | P.ErrorReply) for r in out):
                return out
        raise AssertionError(f"no reply to {line!r}: {out}")

    def wait_state(self, state: str, timeout_s: float = 10.0) -> P.Status:
        for _ in range(round(timeout_s / 0.01)):
            st = self.status()
            if st.state == state:
                return st
            self.run(0.01)
        raise AssertionError(f"never reached {state}; last {st}")


def project(**kw) -> Host:
    h = Host(GrblEmulator(EmulatorConfig(settings=dict(PROJECT_SETTINGS), start_mm=(50.0, 50.0),
                                     homed_at_start=True, **kw)))
    h.run(0.001)
    return h


# --- the code tables ------------------------------------------------------------------------



def mpos(st: P.Status) -> tuple[float, ...]:
    """A report's machine position (MPos: the project's $10 reports it)."""
    assert st.mpos is not None, st
    return st.mpos

def test_code_tables_agree_with_each_other_and_with_grbl_1_1h() -> None:
    # report.h / doc/csv: errors 1..38 without 18, 19; alarms 1..10; settings as `$$` prints them
    assert set(P.ERROR_CODES) == set(range(1, 39)) - {18, 19}
    assert set(P.ALARM_CODES) == set(range(1, 11))
    assert "dual axis" in P.ALARM_CODES[10]  # doc/csv/alarm_codes_en_US.csv:11
    assert "2" in P.BUILD_OPTIONS  # ENABLE_DUAL_AXIS, report.c
    emitted_errors = {v for k, v in vars(emu).items() if k.startswith("ERR_")}
    emitted_alarms = {v for k, v in vars(emu).items() if k.startswith("ALARM_") and isinstance(v, int)}
    assert emitted_errors and emitted_errors <= set(P.ERROR_CODES)
    assert emitted_alarms and emitted_alarms <= set(P.ALARM_CODES)
    assert set(emu.default_settings()) == set(P.SETTINGS)
    h = project()
    opts = [r for r in h.command("$I") if isinstance(r, P.BuildOptions)]
    assert opts and set(opts[0].codes) <= set(P.BUILD_OPTIONS)
    assert P.parse_line("[OPT:V2,15,128]") == P.BuildOptions("V2", 15, 128)
    assert P.parse_line("ALARM:10") == P.AlarmReply(10, P.ALARM_CODES[10])


def test_every_reply_of_a_session_parses() -> None:
    h = project()
    for line in ("$$", "$#", "$G", "$I", "$N", "$", "$J=G91X5F3000", "G4P0.01", "$J=X10F0",
                 "$J=G28X0F100", "G2X1", "$99=1", "$J=G91X1000F100"):
        h.command(line)
    h.g.set_pins("XH")
    h.status()
    h.run(0.5)
    h.g.trigger_alarm(1)
    h.send(b"\x18")
    h.run(0.01)
    h.send("$X\n")
    h.run(0.01)
    kinds = {type(r) for r in h.replies}
    assert {P.Setting, P.Parameter, P.ParserState, P.Version, P.BuildOptions, P.StartupLine,
            P.Help, P.Ok, P.ErrorReply, P.AlarmReply, P.Banner, P.Message, P.Status} <= kinds


# --- power-up and defaults ------------------------------------------------------------------


def test_stock_x_carve_defaults() -> None:
    # defaults.h DEFAULTS_X_CARVE_500MM
    h = Host(GrblEmulator(EmulatorConfig(start_mm=(50.0, 50.0))))
    h.run(0.001)
    s = {r.number: r.value for r in h.command("$$") if isinstance(r, P.Setting)}
    assert s[10] == 1 and s[11] == 0.020 and s[20] == 0 and s[21] == 0 and s[22] == 0
    assert s[110] == s[111] == 8000 and s[120] == s[121] == 500 and s[3] == 3
    st = h.status()
    assert st.state == "Idle"  # homing off: no alarm lock
    assert st.planner_free is None and st.rx_free is None  # $10=1: no Bf:


def test_power_up_clears_the_machine_position_and_homing_finds_it() -> None:
    # main.c:47 clears sys_position at power-up; main.c:66 HOMING_INIT_LOCK -> Alarm with $22=1
    g = GrblEmulator(EmulatorConfig(settings=dict(PROJECT_SETTINGS), start_mm=(60.0, 40.0)))
    h = Host(g)
    h.run(0.001)
    assert any(isinstance(r, P.Message) and "unlock" in r.text for r in h.replies)
    st = h.status()
    assert st.state == "Alarm" and st.mpos == (0.0, 0.0, 0.0)
    assert g.position_mm == pytest.approx((60.0, 40.0)) and not g.position_known
    assert isinstance(h.command("$J=G91X1F100")[-1], P.ErrorReply)  # error:8, locked
    assert isinstance(h.command("$H", timeout_s=20.0)[-1], P.Ok)
    # limits.c:377: with HOMING_FORCE_SET_ORIGIN the homed position is 0 at the switches
    assert g.position_known and g.position_mm == pytest.approx((0.0, 0.0))
    assert h.status().mpos == (0.0, 0.0, 0.0)
    # a DTR reset (port open) loses it again, wherever the carriage is
    h.command("$J=G90G53X30Y20F3000")
    h.wait_state("Idle")
    g.power_on()
    h.run(0.001)
    assert h.status().mpos == (0.0, 0.0, 0.0) and g.position_mm == pytest.approx((30.0, 20.0))


def test_soft_reset_keeps_the_position() -> None:
    # main.c: the reset loop (main.c:71) does not clear sys_position, only power-up does
    h = project()
    h.send(b"\x18")
    h.run(0.01)
    assert h.status().mpos == (50.0, 50.0, 0.0)


# --- feed hold and jog cancel ----------------------------------------------------------------


def test_hold_complete_parses_no_line_until_resume_then_runs_the_buffered_jog() -> None:
    h = project()
    h.send("!")
    h.run(0.01)
    st = h.status()
    assert (st.state, st.substate) == ("Hold", 0)  # protocol.c:273 idle -> hold complete
    h.send("$J=G91X5F3000\n")
    assert not [r for r in h.run(0.5) if isinstance(r, P.Ok | P.ErrorReply)]  # protocol.c:546
    assert mpos(h.status())[0] == 50.0
    h.send("~")
    out = h.run(0.01)
    assert [r for r in out if isinstance(r, P.Ok)]
    assert h.status().state == "Jog"
    h.wait_state("Idle")
    assert mpos(h.status())[0] == pytest.approx(55.0)


def test_feed_hold_during_a_jog_cancels_it_and_never_holds() -> None:
    # protocol.c:268 (jog cancel on a hold), 287 (JOG never becomes HOLD)
    h = project()
    h.command("$J=G91X60F6000")
    h.run(0.2)
    h.send("!")
    h.run(0.01)
    assert h.status().state == "Jog"
    assert mpos(h.wait_state("Idle"))[0] < 110.0


def _cancel_run(second_cancel: bool) -> tuple[float, list[P.Reply], float]:
    h = project()
    h.command("$J=G91X80F6000")
    h.run(0.3)
    h.send(b"\x85")
    h.send("$J=G91Y10F3000\n")  # buffered behind the cancel
    h.run(0.002)
    if second_cancel:
        h.send(b"\x85")  # protocol.c:264: already cancelling, nothing happens
    during = h.run(0.05)
    # the cancel ends, then the buffered jog is parsed and runs
    for _ in range(400):
        out = h.run(0.005)
        during += out
        if any(isinstance(r, P.Ok) for r in during):
            break
    x_stop = mpos(h.status())[0]
    h.wait_state("Idle")
    return x_stop, during, mpos(h.status())[1]


def test_jog_cancel_blocks_parsing_until_it_completes_then_runs_buffered_jogs() -> None:
    x_stop, during, y_end = _cancel_run(second_cancel=False)
    assert 50.0 < x_stop < 130.0
    assert [r for r in during if isinstance(r, P.Ok)]  # the buffered jog was accepted after the cancel
    assert y_end == pytest.approx(60.0)
    x2, _, y2 = _cancel_run(second_cancel=True)
    assert x2 == pytest.approx(x_stop) and y2 == pytest.approx(60.0)


def test_jog_cancel_outside_a_jog_does_nothing() -> None:
    # serial.c:160: 0x85 only acts in the Jog state
    h = project()
    h.command("G1G91X20F3000")
    h.run(0.1)
    h.send(b"\x85")
    h.run(0.01)
    assert h.status().state == "Run"
    assert mpos(h.wait_state("Idle"))[0] == pytest.approx(70.0)


# --- error codes, soft limits, pins ---------------------------------------------------------


@pytest.mark.parametrize("line, code", [
    ("$J=G91X10F0", 22),  # gcode.c:664 feed rate undefined
    ("$J=G91X10", 22),  # gcode.c:393 no F word
    ("$J=G28X0F100", 16),  # gcode.c:857 non-modal other than G53
    ("$J=G28X0", 22),  # the F check comes first
    ("$J=G30X0F100", 16),
    ("$J=G4P1F100", 16),
    ("$J=G1X1F100", 16),  # gcode.c:856 a motion mode
    ("$J=G53X10F100", 0),
])
def test_jog_error_codes(line: str, code: int) -> None:
    h = project()
    reply = h.command(line)[-1]
    assert reply == (P.Ok() if code == 0 else P.ErrorReply(code, P.ERROR_CODES[code]))


def test_soft_limits_compare_in_float32() -> None:
    # system.c:342: float32 target against -max_travel, no tolerance; 99.8 + 0.3 rounds up
    h = Host(GrblEmulator(EmulatorConfig(workspace_mm=(0.0, 0.0, 100.1, 100.1), start_mm=(50.0, 50.0),
                                     settings=dict(PROJECT_SETTINGS), homed_at_start=True)))
    h.run(0.001)
    assert np.float32(99.8) + np.float32(0.3) > np.float32(100.1)
    assert isinstance(h.command("G10L2P1X0.3")[-1], P.Ok)
    assert h.command("$J=G90X99.8F1000")[-1] == P.ErrorReply(15, P.ERROR_CODES[15])
    assert h.command("$J=G90X99.79F1000")[-1] == P.Ok()
    assert h.command("$J=G90G53X100.1F1000")[-1] == P.Ok()  # the bound itself is inside


def test_pins_are_reported_and_the_hold_pin_holds() -> None:
    # report.c:571-598 Pn: letters; the hold button sets EXEC_FEED_HOLD like `!`
    h = project()
    h.g.set_pins("Y")
    assert h.status().pins == "Y"
    h.command("G1G91X20F3000")
    h.run(0.1)
    h.g.set_pins("YH")
    h.run(0.5)
    st = h.status()
    assert (st.state, st.substate, st.pins) == ("Hold", 0, "YH")
    h.g.set_pins("")
    assert h.status().pins is None
