"""The pure GRBL 1.1 layer against the message forms of the GRBL 1.1 Interface document."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.grbl import protocol as P

# --- every reply and push message form in the GRBL 1.1 interface document ----------------


def test_ok_and_error_and_alarm() -> None:
    assert P.parse_line("ok") == P.Ok()
    assert P.parse_line(b"ok\r\n") == P.Ok()
    e = P.parse_line("error:15")
    assert isinstance(e, P.ErrorReply) and e.code == 15 and "Jog target exceeds machine travel" in e.meaning
    a = P.parse_line("ALARM:1")
    assert isinstance(a, P.AlarmReply) and a.code == 1 and a.meaning.startswith("Hard limit")


@pytest.mark.parametrize("code", sorted(P.ERROR_CODES))
def test_every_error_code_parses_with_its_meaning(code: int) -> None:
    r = P.parse_line(f"error:{code}")
    assert isinstance(r, P.ErrorReply)
    assert r.code == code and r.meaning == P.ERROR_CODES[code] and len(r.meaning) > 10


@pytest.mark.parametrize("code", sorted(P.ALARM_CODES))
def test_every_alarm_code_parses_with_its_meaning(code: int) -> None:
    r = P.parse_line(f"ALARM:{code}")
    assert isinstance(r, P.AlarmReply) and r.code == code and r.meaning == P.ALARM_CODES[code]


def test_code_tables_are_the_documented_ones() -> None:
    assert sorted(P.ERROR_CODES) == [*range(1, 18), *range(20, 39)]
    assert sorted(P.ALARM_CODES) == list(range(1, 11))  # 10: doc/csv/alarm_codes_en_US.csv
    assert "Homing fail" in P.ALARM_CODES[9]
    assert P.error_meaning(99) == "unknown error code 99"
    assert P.alarm_meaning(42) == "unknown alarm code 42"


@pytest.mark.parametrize("text,version", [
    ("Grbl 1.1h ['$' for help]", "1.1h"),
    ("Grbl 1.1f ['$' for help]", "1.1f"),
    ("Grbl 0.9j ['$' for help]", "0.9j"),
])
def test_banner(text: str, version: str) -> None:
    b = P.parse_line(text)
    assert isinstance(b, P.Banner) and b.version == version
    assert P.supported_version(version) == version.startswith("1.1")


def test_status_report_examples_from_the_document() -> None:
    s = P.parse_line("<Idle|MPos:0.000,0.000,0.000|FS:0.0,0>")
    assert isinstance(s, P.Status)
    assert (s.state, s.substate, s.mpos, s.wpos, s.feed, s.spindle) == ("Idle", None, (0.0, 0.0, 0.0), None, 0.0, 0.0)
    s = P.parse_status("<Hold:0|WPos:-2.500,0.000,11.000|Bf:15,128|F:500|WCO:0.000,1.551,5.664>")
    assert s.state == "Hold" and s.substate == 0 and s.wpos == (-2.5, 0.0, 11.0)
    assert (s.planner_free, s.rx_free, s.feed, s.spindle) == (15, 128, 500.0, None)
    assert s.wco == (0.0, 1.551, 5.664)
    s = P.parse_status("<Run|MPos:1.000,-10.000,5.000|Ln:99999|FS:500,8000|Pn:XYZPDHRS|Ov:100,100,100|A:SFM>")
    assert (s.line_number, s.feed, s.spindle, s.pins, s.overrides, s.accessories) == (
        99999, 500.0, 8000.0, "XYZPDHRS", (100, 100, 100), "SFM")
    s = P.parse_status("<Jog|MPos:1.0,2.0,3.0,4.0|FS:1200,0>")  # a fourth (A) axis
    assert s.mpos == (1.0, 2.0, 3.0, 4.0)


@pytest.mark.parametrize("state", P.STATES)
def test_every_machine_state(state: str) -> None:
    assert P.parse_status(f"<{state}|MPos:0.000,0.000,0.000>").state == state


@pytest.mark.parametrize("head,sub", [("Hold:0", 0), ("Hold:1", 1), ("Door:0", 0), ("Door:1", 1),
                                      ("Door:2", 2), ("Door:3", 3)])
def test_substates(head: str, sub: int) -> None:
    assert P.parse_status(f"<{head}|MPos:0,0,0>").substate == sub


def test_unknown_status_fields_are_kept_not_fatal() -> None:
    s = P.parse_status("<Idle|MPos:0,0,0|FS:0,0|T:1>")
    assert s.extra == (("T", "1"),)


def test_settings_and_startup_lines() -> None:
    assert P.parse_line("$110=7200.000") == P.Setting(110, 7200.0, "7200.000")
    assert P.parse_line("$0=10") == P.Setting(0, 10.0, "10")
    setting = P.parse_line("$11=0.010")
    assert isinstance(setting, P.Setting) and setting.value == pytest.approx(0.01)
    assert P.parse_line("$N0=G54") == P.StartupLine(0, "G54")
    assert P.parse_line("$N1=") == P.StartupLine(1, "")


def test_feedback_messages() -> None:
    assert P.parse_line("[MSG:Reset to continue]") == P.Message("Reset to continue")
    assert P.parse_line("[MSG:'$H'|'$X' to unlock]") == P.Message("'$H'|'$X' to unlock")
    assert P.parse_line("[MSG:Caution: Unlocked]") == P.Message("Caution: Unlocked")
    for text in ("Enabled", "Disabled", "Check Door", "Check Limits", "Pgm End", "Restoring defaults", "Sleeping"):
        assert P.parse_line(f"[MSG:{text}]") == P.Message(text)
    gc = P.parse_line("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0.0 S0]")
    assert isinstance(gc, P.ParserState) and gc.words[0] == "G0" and gc.words[-1] == "S0" and len(gc.words) == 11
    h = P.parse_line("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $C $X $H ~ ! ? ctrl-x]")
    assert isinstance(h, P.Help) and "$J=line" in h.text
    v = P.parse_line("[VER:v1.1f.20170131:Some string]")
    assert v == P.Version("v1.1f.20170131", "Some string")
    assert P.parse_line("[VER:1.1h.20190825:]") == P.Version("1.1h.20190825", "")
    o = P.parse_line("[OPT:VL,16,128]")
    assert o == P.BuildOptions("VL", 16, 128)
    assert P.parse_line("[OPT:VZ+*]") == P.BuildOptions("VZ+*", None, None)
    assert P.parse_line("[echo:G1X0.540Y10.4F100]") == P.Echo("G1X0.540Y10.4F100")


def test_parameter_printout() -> None:
    for name in ("G54", "G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92"):
        r = P.parse_line(f"[{name}:1.000,-2.000,3.500]")
        assert r == P.Parameter(name, (1.0, -2.0, 3.5))
    assert P.parse_line("[TLO:0.000]") == P.Parameter("TLO", (0.0,))
    assert P.parse_line("[PRB:0.000,0.000,0.000:0]") == P.Parameter("PRB", (0.0, 0.0, 0.0), False)
    probe = P.parse_line("[PRB:1.000,2.000,-3.000:1]")
    assert isinstance(probe, P.Parameter) and probe.probe_success is True


def test_startup_line_execution() -> None:
    assert P.parse_line(">G54G20:ok") == P.StartupExecuted("G54G20", None)
    assert P.parse_line(">G54G20:error:20") == P.StartupExecuted("G54G20", 20)
    assert P.parse_line(">:error:7") == P.StartupExecuted("", 7)


# --- malformed lines ---------------------------------------------------------------------


@pytest.mark.parametrize("line", [
    "", "\r\n", "okay", "OK", "error:", "error:x", "error:1.5", "ALARM:", "ALARM:-1",
    "<Idle>", "<Idle|MPos:0,0>", "<Idle|MPos:0,0,0,0,0>", "<Walking|MPos:0,0,0>",
    "<Idle|MPos:0,0,0", "Idle|MPos:0,0,0>", "<Idle|MPos:a,b,c>", "<Idle|MPos:0,0,0|WPos:0,0,0>",
    "<Idle|FS:0,0>", "<Hold:x|MPos:0,0,0>", "<Idle|MPos:0,0,0|Bf:15>", "<Idle|MPos:0,0,0|Bf:1.5,3>",
    "<Idle|MPos:0,0,0|FS:1>", "<Idle|MPos:0,0,0|Pn:Q>", "<Idle|MPos:0,0,0|Ov:100,100>",
    "<Idle|MPos:0,0,0|MPos:1,1,1>", "<Idle|MPos:nan,0,0>", "<Idle|MPos:inf,0,0>", "<Idle|MPos:1e3,0,0>",
    "<Idle|MPos:0,0,0|A:Q>", "<Idle|MPos:0,0,0|garbage>",
    "$110=", "$x=1", "$110=fast", "[MSG]", "[FOO:bar]", "[GC:]", "[OPT:Q,1,2]", "[OPT:V,a]",
    "[PRB:0,0,0]", "[PRB:0,0,0:2]", "[TLO:1,2]", "[G54:1,2]", ">G54", "Grbl 1.1h",
    "Grbl 1.1h ['$' for help] extra", "\x00\xff", "ok\x07", "caf\u00e9",
])
def test_malformed_lines_raise_naming_the_line(line: str) -> None:
    with pytest.raises(P.GrblParseError):
        P.parse_line(line)


def test_non_ascii_bytes_raise() -> None:
    with pytest.raises(P.GrblParseError, match="non-ASCII"):
        P.parse_line(b"\xa5\x5aok")


@given(st.binary(max_size=40))
def test_parse_never_raises_anything_but_parse_error(data: bytes) -> None:
    try:
        P.parse_line(data)
    except P.GrblParseError:
        pass


# --- building lines ----------------------------------------------------------------------


def test_jog_line_forms() -> None:
    assert P.jog_line(10, -1.5, 1200) == "$J=G21G90X10.000Y-1.500F1200.0"
    assert P.jog_line(0.5, None, 100, incremental=True) == "$J=G21G91X0.500F100.0"
    assert P.jog_line(None, 5.0, 300, machine_coords=True) == "$J=G21G90G53Y5.000F300.0"
    assert P.jog_line(-0.0001, 0, 60) == "$J=G21G90X0.000Y0.000F60.0"  # no negative zero
    for bad in (dict(feed_mm_min=0), dict(feed_mm_min=-5), dict(feed_mm_min=math.nan)):
        with pytest.raises(ValueError):
            P.jog_line(1, 1, **bad)
    with pytest.raises(ValueError, match="axis"):
        P.jog_line(None, None, 100)
    with pytest.raises(ValueError):
        P.jog_line(math.inf, 0, 100)
    with pytest.raises(ValueError, match="G53"):
        P.jog_line(1, 1, 100, incremental=True, machine_coords=True)
    with pytest.raises(ValueError, match="longer"):
        P.jog_line(1e60, 1e60, 100)


def test_jog_lines_round_trip_through_a_parser(rng) -> None:
    import re

    for _ in range(200):
        x, y = rng.uniform(-500, 500, 2)
        f = rng.uniform(1, 7200)
        line = P.jog_line(x, y, f)
        words = dict(re.findall(r"([XYF])([-0-9.]+)", line))
        assert float(words["X"]) == pytest.approx(x, abs=5e-4)
        assert float(words["Y"]) == pytest.approx(y, abs=5e-4)
        assert float(words["F"]) == pytest.approx(f, abs=0.05)
        assert len(line) + 1 <= P.LINE_MAX_CHARS


def test_move_and_setting_lines() -> None:
    assert P.move_line(1, 2, 600) == "G21G90G1X1.000Y2.000F600.0"
    assert P.move_line(1, None) == "G21G90G0X1.000"
    assert P.setting_line(110, 7200) == "$110=7200"
    assert P.setting_line(11, 0.01) == "$11=0.010"
    with pytest.raises(ValueError, match=r"\$999"):
        P.setting_line(999, 1)


def test_realtime_bytes_are_the_documented_ones() -> None:
    assert (P.STATUS_QUERY, P.FEED_HOLD, P.CYCLE_START, P.SOFT_RESET, P.JOG_CANCEL) == (
        b"?", b"!", b"~", b"\x18", b"\x85")
    assert len(P.REALTIME_BYTES) == 22


# --- settings ----------------------------------------------------------------------------

DOC_SETTINGS = """$0=10
$1=25
$2=0
$3=0
$4=0
$5=0
$6=0
$10=255
$11=0.010
$12=0.002
$13=0
$20=0
$21=0
$22=0
$23=0
$24=25.000
$25=500.000
$26=250
$27=1.000
$30=1000
$31=0
$32=0
$100=250.000
$101=250.000
$102=250.000
$110=500.000
$111=500.000
$112=500.000
$120=10.000
$121=10.000
$122=10.000
$130=200.000
$131=200.000
$132=200.000"""


def test_settings_printout_from_the_document() -> None:
    replies = [P.parse_line(s) for s in DOC_SETTINGS.splitlines()]
    assert all(isinstance(r, P.Setting) for r in replies)
    ms = P.MachineSettings.from_replies(replies)  # type: ignore[arg-type]
    ms.check_complete()
    assert ms.max_rate_mm_min == (500.0, 500.0)
    assert ms.vmax_mm_s == pytest.approx((500 / 60, 500 / 60))
    assert ms.amax_mm_s2 == (10.0, 10.0)
    assert ms.travel_mm == (200.0, 200.0)
    assert not ms.soft_limits and not ms.homing and not ms.report_inches
    assert ms.junction_deviation_mm == pytest.approx(0.01)
    assert {n for n, *_ in ms.describe()} == set(P.SETTINGS)
    assert all(desc != "unknown setting" for _, _, desc, _ in ms.describe())


def test_xcarve_rate_is_mm_per_min() -> None:
    ms = P.MachineSettings({110: 7200.0, 111: 7200.0, 120: 500.0, 121: 500.0})
    assert ms.vmax_mm_s == (120.0, 120.0)  # 120 mm/s = 7200 mm/min


def test_incomplete_settings_name_the_missing_one() -> None:
    full = {13: 0.0, 20: 1.0, 22: 1.0, 23: 0.0, 110: 7200.0, 111: 7200.0, 120: 500.0,
            121: 500.0, 130: 200.0, 131: 200.0}
    P.MachineSettings(full).check_complete()
    del full[111]
    ms = P.MachineSettings(full)
    with pytest.raises(KeyError, match=r"\$111 \(Y-axis maximum rate\)"):
        ms.check_complete()


def test_machine_envelope_follows_grbl_soft_limit_rules() -> None:
    ms = P.MachineSettings({130: 300.0, 131: 200.0, 23: 0})
    assert P.machine_envelope_mm(ms, force_origin=False) == (-300.0, -200.0, 0.0, 0.0)
    assert P.machine_envelope_mm(ms, force_origin=True) == (-300.0, -200.0, 0.0, 0.0)
    ms = P.MachineSettings({130: 300.0, 131: 200.0, 23: 3})
    assert P.machine_envelope_mm(ms, force_origin=True) == (0.0, 0.0, 300.0, 200.0)
    assert P.machine_envelope_mm(ms, force_origin=False) == (-300.0, -200.0, 0.0, 0.0)
    ms = P.MachineSettings({130: 300.0, 131: 200.0, 23: 1})
    assert P.machine_envelope_mm(ms, force_origin=True) == (0.0, -200.0, 300.0, 0.0)
