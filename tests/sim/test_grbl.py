"""The GRBL 1.1 emulator, driven byte by byte as a host would (no pty here; see test_virtual_rig)."""

from __future__ import annotations

import itertools
import math
import re

import pytest

from sim.grbl import (
    BANNER,
    PROJECT_SETTINGS,
    RX_BUFFER_BYTES,
    EmulatorConfig,
    EmulatorConfigError,
    GrblEmulator,
)

STATUS_RE = re.compile(
    r"^<(?P<state>Idle|Run|Hold:[01]|Jog|Alarm|Check|Home|Sleep)\|MPos:(?P<x>-?\d+\.\d{3}),"
    r"(?P<y>-?\d+\.\d{3}),(?P<z>-?\d+\.\d{3})\|Bf:(?P<blocks>\d+),(?P<rx>\d+)\|FS:(?P<f>\d+),(?P<s>\d+)"
    r"(\|WCO:[-\d.,]+)?(\|Ov:\d+,\d+,\d+)?(\|A:[SCFM]+)?>$"
)


class Host:
    """A minimal host: send bytes, advance time, collect reply lines."""

    def __init__(self, g: GrblEmulator):
        self.g = g
        self.buf = b""

    def send(self, data: bytes | str) -> None:
        self.g.receive(data.encode() if isinstance(data, str) else data)

    def run(self, seconds: float, dt: float = 0.001) -> list[str]:
        for _ in range(max(1, round(seconds / dt))):
            self.g.step(dt)
        return self.lines()

    def lines(self) -> list[str]:
        self.buf += self.g.read()
        *done, self.buf = self.buf.split(b"\r\n")
        return [d.decode("latin-1") for d in done]

    def status(self) -> dict:
        self.send("?")
        for line in self.run(0.001):
            m = STATUS_RE.match(line)
            if m:
                return {k: (float(v) if k in "xyzf" else v) for k, v in m.groupdict().items()}
        raise AssertionError("no status report")

    def command(self, line: str, timeout: float = 2.0) -> list[str]:
        """Send a line and wait for its ok/error; returns every line received meanwhile."""
        self.send(line + "\n")
        out: list[str] = []
        t = 0.0
        while t < timeout:
            out += self.run(0.001)
            if any(x == "ok" or x.startswith("error:") for x in out):
                return out
            t += 0.001
        raise AssertionError(f"no reply to {line!r}: {out}")


@pytest.fixture
def host() -> Host:
    h = Host(GrblEmulator(EmulatorConfig(settings=PROJECT_SETTINGS, homed_at_start=True, start_mm=(50.0, 50.0))))
    assert h.lines() == ["", "Grbl 1.1h ['$' for help]"]
    return h


def test_banner_and_homing_lock() -> None:
    g = GrblEmulator(EmulatorConfig(settings=PROJECT_SETTINGS))  # $22=1: power-up in alarm, as GRBL's HOMING_INIT_LOCK
    h = Host(g)
    assert g.read() == BANNER + b"[MSG:'$H'|'$X' to unlock]\r\n"
    assert h.status()["state"] == "Alarm"
    assert h.command("G0X10") == ["error:9"]
    assert h.command("$J=X10F100") == ["error:8"]
    assert h.command("$X") == ["[MSG:Caution: Unlocked]", "ok"]
    assert h.status()["state"] == "Idle"


def test_status_report_fields(host: Host) -> None:
    host.send("?")
    first = host.run(0.001)
    assert len(first) == 1 and STATUS_RE.match(first[0])
    assert first[0] == "<Idle|MPos:50.000,50.000,0.000|Bf:15,128|FS:0,0|WCO:0.000,0.000,0.000>"
    host.send("?")
    second = host.run(0.001)[0]
    assert second.endswith("|Ov:100,100,100>")  # overrides the report after WCO
    reports = []
    for _ in range(20):
        host.send("?")
        reports += host.run(0.001)
    wco = [i for i, r in enumerate(reports) if "WCO:" in r]
    assert wco and all(b - a == 10 for a, b in itertools.pairwise(wco))  # idle refresh


def test_double_query_gives_one_report(host: Host) -> None:
    host.send("???")
    assert len(host.run(0.001)) == 1


def test_settings_listing(host: Host) -> None:
    out = host.command("$$")
    assert out[-1] == "ok"
    settings = dict(line.split("=", 1) for line in out[:-1])
    expected_keys = [0, 1, 2, 3, 4, 5, 6, 10, 11, 12, 13, 20, 21, 22, 23, 24, 25, 26, 27, 30, 31, 32,
                     100, 101, 102, 110, 111, 112, 120, 121, 122, 130, 131, 132]
    assert list(settings) == [f"${k}" for k in expected_keys]
    assert settings["$110"] == settings["$111"] == "7200.000"
    assert settings["$120"] == settings["$121"] == "500.000"
    assert settings["$130"] == settings["$131"] == "145.000"
    assert settings["$20"] == "1" and settings["$22"] == "1"
    assert settings["$11"] == "0.020"  # the stock X-Carve junction deviation


def test_setting_writes_and_their_errors(host: Host) -> None:
    assert host.command("$110=3000") == ["ok"]
    assert host.command("$99=1") == ["error:3"]
    assert host.command("$120=-5") == ["error:4"]
    assert host.command("$0=2") == ["error:6"]
    assert host.command("$22=0") == ["ok"]
    out = host.command("$$")
    assert "$20=0" in out  # disabling homing turns soft limits off
    assert host.command("$20=1") == ["error:10"]
    assert host.command("$abc") == ["error:2"]
    # The new rate limits jogs on X: 3000 mm/min = 50 mm/s.
    host.command("$J=G91X40F7200")
    peak = 0.0
    for _ in range(60):
        host.run(0.01)
        peak = max(peak, host.status()["f"])
    assert peak == pytest.approx(3000, abs=1)


def test_settings_write_loses_bytes_sent_meanwhile() -> None:
    g = GrblEmulator(EmulatorConfig(settings=PROJECT_SETTINGS, homed_at_start=True, eeprom_write_s=0.05))
    h = Host(g)
    h.lines()
    h.send("$24=100\n$25=500\n")  # streamed without waiting: the second line is lost
    out = h.run(0.2)
    assert out == ["ok"]
    assert g.rx_lost_bytes == len("$25=500\n")
    assert g.settings[24] == 100 and g.settings[25] == 750


def test_jog_absolute_incremental_and_units(host: Host) -> None:
    assert host.command("$J=G90X60Y55F6000") == ["ok"]
    host.run(1.0)
    s = host.status()
    assert (s["x"], s["y"], s["state"]) == (60.0, 55.0, "Idle")
    assert host.command("$J=G91X-5Y5F6000") == ["ok"]
    host.run(1.0)
    s = host.status()
    assert (s["x"], s["y"]) == (55.0, 60.0)
    assert host.command("$J=G20G91X1F100") == ["ok"]  # one inch
    host.run(1.0)
    assert host.status()["x"] == pytest.approx(55.0 + 25.4)
    # Jogs do not change the parser's modes: a G-code G1 is still absolute mm.
    assert host.command("G1X50F3000") == ["ok"]
    host.run(1.5)
    assert host.status()["x"] == 50.0


def test_jog_errors(host: Host) -> None:
    assert host.command("$J=X10") == ["error:22"]  # F required
    assert host.command("$J=G1X10F100") == ["error:16"]  # motion words not allowed
    assert host.command("$J=M3X10F100") == ["error:16"]
    assert host.command("$J=X10F100S5") == ["error:36"]
    assert host.command("$JX10F100") == ["error:3"]
    assert host.command("$J=X10F100Q1") == ["error:20"]
    assert host.status()["state"] == "Idle"


@pytest.mark.parametrize(
    ("jog", "ok"),
    [
        ("$J=X145F1000", True),  # the edge of travel is allowed
        ("$J=X145.01F1000", False),
        ("$J=Y-0.5F1000", False),
        ("$J=G91X96F1000", False),  # 50 + 96 > 145
        ("$J=Z1F100", False),  # no Z travel on the XY carriage
        ("$J=G20X5.8F10", False),  # 147.3 mm
    ],
)
def test_soft_limits_refuse_out_of_range_jogs(host: Host, jog: str, ok: bool) -> None:
    out = host.command(jog)
    assert out == (["ok"] if ok else ["error:15"])
    host.run(0.05)
    s = host.status()
    assert s["state"] == ("Jog" if ok else "Idle")
    if not ok:
        assert (s["x"], s["y"]) == (50.0, 50.0)


def test_soft_limit_on_gcode_is_a_critical_alarm(host: Host) -> None:
    host.send("G0X200\n")
    assert host.run(0.01) == ["ALARM:2", "[MSG:Reset to continue]"]
    host.send("?")
    assert host.run(0.01) == []  # no status during a critical alarm
    host.send(b"\x18")
    assert host.run(0.01) == ["", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"]
    assert host.status()["state"] == "Alarm"


def test_positions_are_on_the_step_grid_and_increments_keep_the_unrounded_target(host: Host) -> None:
    """GRBL 1.1h rounds every target to whole steps (planner.c, `lround`; $100 = $101 = 40
    steps/mm here), reports the step counters over steps/mm (report.c), and keeps the programmed
    target unrounded for G91 increments (gcode.c: a jog copies its target to gc_state.position)."""
    assert host.command("$J=G90G53X40.0123Y40.013F3000") == ["ok"]
    host.run(1.0)
    s = host.status()
    assert (s["x"], s["y"]) == (40.0, 40.025)  # lround(1600.492) = 1600, lround(1600.52) = 1601
    assert host.g.position_mm == host.g.machine_position_mm == (40.0, 40.025)  # scene = machine here
    xs = []
    for _ in range(3):  # 40.0223 -> step 1601; 40.0323 -> 1601 (an empty block); 40.0423 -> 1602
        assert host.command("$J=G91X0.01F3000") == ["ok"]
        host.run(0.5)
        xs.append(host.status()["x"])
    assert xs == [40.025, 40.025, 40.05]
    host.command("$100=80")  # the grid follows the setting
    assert host.command("$J=G90G53X40.0123F3000") == ["ok"]
    host.run(0.5)
    assert host.g.machine_position_mm[0] == 40.0125  # lround(3200.984) = 3201 steps of 1/80 mm
    assert host.status()["x"] == 40.013  # reported to 3 decimals (report.c, N_DECIMAL_COORDVALUE_MM)
    # GRBL accepts $100=0 (settings.c refuses only negative values) and the axis can no longer
    # move; the emulator refuses it
    assert host.command("$100=0") == ["error:3"]


def test_jog_moves_at_the_limited_speed(host: Host) -> None:
    host.command("$J=G91X80F100000")  # asks for far more than $110
    samples = []
    for _ in range(50):
        host.run(0.02)
        s = host.status()
        samples.append((host.g.time_s, s["x"], s["f"]))
    assert max(f for _, _, f in samples) == 7200
    # Between two reports in the cruise phase MPos moved 120 mm/s times the interval, to the
    # step grid (0.025 mm at $100 = 40): at most one step over the interval; over the whole
    # cruise the speed is exact.
    cruise = [(t, x) for t, x, f in samples if f == 7200]
    speeds = [(x1 - x0) / (t1 - t0) for (t0, x0), (t1, x1) in itertools.pairwise(cruise)]
    steps = [round(x * 40.0, 6) for _, x in cruise]
    assert all(s == int(s) for s in steps), steps
    assert len(speeds) > 10 and all(v == pytest.approx(120.0, abs=0.025 / 0.02 + 1e-6) for v in speeds[1:-1])
    (t0, x0), (t1, x1) = cruise[1], cruise[-2]
    assert (x1 - x0) / (t1 - t0) == pytest.approx(120.0, abs=0.025 / (t1 - t0) + 1e-6)


def test_jog_cancel_stops_within_deceleration_distance_and_flushes(host: Host) -> None:
    for _i in range(5):
        assert host.command("$J=G91X15F7200") == ["ok"]
    host.run(0.4)
    s0 = host.status()
    assert s0["state"] == "Jog" and s0["f"] == 7200
    host.send(b"\x85")
    out = host.run(0.001)
    s1 = host.status()
    assert s1["state"] == "Jog"  # GRBL reports Jog while the cancel decelerates
    host.run(0.5)
    s2 = host.status()
    assert s2["state"] == "Idle" and s2["blocks"] == "15" and out == []
    v = 120.0
    assert s2["x"] - s0["x"] <= v * v / (2 * 500) + v * 0.003
    assert s2["x"] < 50 + 75  # the queued jogs were dropped
    assert host.command("$J=G91X1F1000") == ["ok"]  # jogging works again


def test_feed_hold_and_resume(host: Host) -> None:
    host.command("G1X100F6000")
    host.run(0.3)
    host.send("!")
    host.run(0.001)
    assert host.status()["state"] == "Hold:1"
    host.run(0.5)
    s = host.status()
    assert s["state"] == "Hold:0" and s["x"] < 100
    host.run(0.5)
    assert host.status()["x"] == s["x"]
    host.send("~")
    host.run(1.0)
    s = host.status()
    assert (s["state"], s["x"]) == ("Idle", 100.0)


def test_hold_during_jog_cancels_it(host: Host) -> None:
    host.command("$J=G91X50F6000")
    host.run(0.2)
    host.send("!")
    host.run(0.5)
    s = host.status()
    assert s["state"] == "Idle" and s["x"] < 100


def test_soft_reset_while_moving_raises_alarm_3(host: Host) -> None:
    host.command("G1X100F6000")
    host.run(0.2)
    host.send(b"\x18")
    assert host.run(0.01) == ["ALARM:3", "", "Grbl 1.1h ['$' for help]", "[MSG:'$H'|'$X' to unlock]"]
    x = host.status()["x"]
    host.run(0.2)
    assert host.status()["x"] == x  # stopped at once


def test_soft_reset_when_idle_keeps_idle(host: Host) -> None:
    host.send(b"\x18")
    assert host.run(0.01) == ["", "Grbl 1.1h ['$' for help]"]
    assert host.status()["state"] == "Idle"


def test_planner_holds_15_blocks_and_withholds_ok(host: Host) -> None:
    oks = 0
    for i in range(16):
        host.send(f"G1X{51 + i}F60\n")
        oks += host.run(0.001).count("ok")
    assert oks == 15  # the 16th line waits for a free block
    assert host.status()["blocks"] == "0"
    out = host.run(1.2)  # 1 mm at 1 mm/s
    assert out.count("ok") == 1


def test_receive_buffer_overrun_loses_bytes(host: Host) -> None:
    for i in range(16):
        host.send(f"G1X{51 + i}F60\n")
    host.run(0.001)
    g = host.g
    assert host.status()["rx"] == "128"
    line = b"G1X80Y50F60\n"  # 12 bytes
    host.send(line * 15)  # 180 bytes into a blocked 128-byte buffer
    assert g.rx_lost_bytes == 180 - RX_BUFFER_BYTES
    s = host.status()  # '?' is real-time: answered with the buffer full
    assert s["rx"] == "0"


def test_realtime_bytes_are_not_buffered(host: Host) -> None:
    host.send("?!~" * 20)
    host.run(0.001)
    assert host.g.rx_lost_bytes == 0
    host.lines()
    assert host.status()["rx"] == "128"


def test_crlf_gives_two_oks(host: Host) -> None:
    host.send("G21\r\n")
    assert host.run(0.001) == ["ok", "ok"]


@pytest.mark.parametrize(
    ("line", "reply"),
    [
        ("G1X10", "error:22"),  # no feed yet
        ("G2X1Y1I1", "error:20"),  # arcs are not emulated
        ("G0G1X1", "error:21"),
        ("G0X1X2", "error:25"),
        ("G4", "error:28"),
        ("#1", "error:1"),
        ("G1X", "error:2"),
        ("G1.5X1", "error:23"),
        ("N99999999G0X1", "error:27"),
        ("G0X1P1", "error:36"),
        ("G1X1F-5", "error:4"),
        ("G" + "0" * 90 + "X1", "error:11"),
        ("g0 x60 (a comment) ; another", "ok"),
        ("", "ok"),
    ],
)
def test_gcode_errors(host: Host, line: str, reply: str) -> None:
    assert host.command(line)[-1] == reply


def test_check_mode(host: Host) -> None:
    assert host.command("$C") == ["[MSG:Enabled]", "ok"]
    assert host.status()["state"] == "Check"
    assert host.command("G1X60F100") == ["ok"]
    assert host.command("G1X60") == ["ok"]
    assert host.command("G5") == ["error:20"]
    host.run(0.5)
    assert host.status()["x"] == 50.0  # nothing moved
    out = host.command("$C") + host.run(0.001)
    assert out == ["[MSG:Disabled]", "ok", "", "Grbl 1.1h ['$' for help]"]  # leaving resets
    assert host.status()["state"] == "Idle"


def test_injected_hard_limit_alarm(host: Host) -> None:
    host.command("G1X100F6000")
    host.run(0.2)
    host.g.trigger_alarm(1)
    assert host.run(0.001) == ["ALARM:1", "[MSG:Reset to continue]"]
    host.send("?")
    assert host.run(0.01) == []
    host.send("$X\n")
    assert host.run(0.01) == []  # only a reset is accepted
    host.send(b"\x18")
    out = host.run(0.01)
    assert out[-1] == "[MSG:'$H'|'$X' to unlock]"
    assert host.command("$X")[-1] == "ok"  # the $X that waited was flushed by the reset


def test_homing(host: Host) -> None:
    g = host.g
    g.settings[24] = 600.0  # a quick locate phase for the test
    host.send("$H\n")
    host.run(0.01)
    host.send("?")
    assert host.run(0.01) == []  # no reports while homing
    t = 0.0
    out: list[str] = []
    while "ok" not in out:
        out += host.run(0.05)
        t += 0.05
        assert t < 20
    seek = math.hypot(50, 50) / (750 / 60)
    assert t == pytest.approx(seek + 2 * 1.0 / 10.0, abs=0.3)
    s = host.status()
    assert (s["state"], s["x"], s["y"]) == ("Idle", 0.0, 0.0)
    assert host.command("$22=0") == ["ok"]
    assert host.command("$H") == ["error:5"]


def test_dwell_waits_for_motion_then_p(host: Host) -> None:
    host.command("G1X60F600")  # 1 s
    host.send("G4P0.5\n")
    t = 0.0
    out: list[str] = []
    while "ok" not in out:
        out += host.run(0.01)
        t += 0.01
    assert t == pytest.approx(1.0 + 0.5 + 0.01, abs=0.05)


def test_inch_reports(host: Host) -> None:
    host.command("$13=1")
    host.send("?")
    line = host.run(0.001)[0]
    assert line.startswith("<Idle|MPos:1.9685,1.9685,0.0000|")


def test_info_commands(host: Host) -> None:
    assert host.command("$I")[-3:] == ["[VER:1.1h.20190830:]", "[OPT:VZ,15,128]", "ok"]
    assert host.command("$G") == ["[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]", "ok"]
    assert host.command("$")[0].startswith("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line")
    assert host.command("$N") == ["$N0=", "$N1=", "ok"]


def test_overrides_change_feed_and_are_reported(host: Host) -> None:
    host.command("G1X100F3000")
    host.send(bytes([0x92] * 5))  # -50 %
    host.run(0.5)
    s = host.status()
    assert s["f"] == pytest.approx(1500, abs=1)
    host.send("?")
    host.run(0.001)


def test_bad_config_is_named() -> None:
    with pytest.raises(EmulatorConfigError, match="workspace_mm"):
        EmulatorConfig(workspace_mm=(0, 0, -1, 10))
    with pytest.raises(EmulatorConfigError, match="start_mm"):
        EmulatorConfig(start_mm=(500.0, 0.0))
    with pytest.raises(EmulatorConfigError, match=r"\$999"):
        EmulatorConfig(settings={999: 1.0})


def test_machine_and_work_coordinates() -> None:
    # A token workspace at 7.5..137.5 mm: machine zero at its corner, G54 puts WPos on the scene.
    g = GrblEmulator(EmulatorConfig(workspace_mm=(7.5, 7.5, 137.5, 137.5), start_mm=(72.5, 72.5), settings=PROJECT_SETTINGS, homed_at_start=True))
    h = Host(g)
    h.lines()
    h.send("?")
    assert h.run(0.001) == ["<Idle|MPos:65.000,65.000,0.000|Bf:15,128|FS:0,0|WCO:-7.500,-7.500,0.000>"]
    assert g.position_mm == (72.5, 72.5)  # the scene frame, for the World
    assert h.command("$#")[0] == "[G54:-7.500,-7.500,0.000]"
    assert h.command("$I")[-2] == "[OPT:VZ,15,128]"  # HOMING_FORCE_SET_ORIGIN: box [0, travel]
    assert h.command("$J=G90X137.5Y7.5F7200") == ["ok"]  # work (scene) coordinates
    h.run(1.0)
    s = h.status()
    assert (s["x"], s["y"]) == (130.0, 0.0)
    assert g.position_mm == (137.5, 7.5)
    assert h.command("$J=G90X137.6F100") == ["error:15"]
    assert h.command("$J=G53X0Y0F7200") == ["ok"]  # machine coordinates
    h.run(1.5)
    assert g.position_mm == (7.5, 7.5)
    # G10 L20: make the current point the work zero; G10 L2 sets an offset outright.
    assert h.command("G10L20P1X0Y0") == ["ok"]
    assert h.command("$#")[0] == "[G54:0.000,0.000,0.000]"
    assert h.command("G10L2P0X-7.5Y-7.5") == ["ok"]
    assert h.command("G10L2P7X0") == ["error:29"]
    assert h.command("G10L2P1") == ["error:26"]
    assert h.command("G10P1X0") == ["error:28"]
    # G55 has its own (zero) offset: G90 targets are then machine positions.
    assert h.command("G55G0X10Y10") == ["ok"]
    h.run(1.0)
    assert g.position_mm == (17.5, 17.5)
    h.send(b"\x18")
    h.run(0.01)
    assert h.command("$G")[0].startswith("[GC:G0 G54 ")  # a reset selects G54 again


def test_scene_machine_origin() -> None:
    g = GrblEmulator(EmulatorConfig(workspace_mm=(7.5, 7.5, 137.5, 137.5), start_mm=(72.5, 72.5),
                                settings=PROJECT_SETTINGS, homed_at_start=True, machine_origin="scene"))
    h = Host(g)
    h.lines()
    assert h.status()["x"] == 72.5
    assert h.command("$I")[-2] == "[OPT:V,15,128]"
    assert h.command("$J=G90X5F1000") == ["error:15"]
    assert h.command("$J=G90X137.5F7200") == ["ok"]
    h.run(1.0)
    assert h.status()["x"] == 137.5 == g.position_mm[0]
