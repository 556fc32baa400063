"""`hapctl rig check | follow | calibrate` end to end on real ptys: the GRBL emulator
(tests/rig/emulated.py; every port open resets it, as the DTR pulse resets the board), the
fake BioTac bridge and camera server of tests/rig/fakes.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hapctl.cli import main
from sim.grbl import PROJECT_SETTINGS
from tests.rig.emulated import EmulatedGrbl
from tests.rig.fakes import FakeBridge, FakeCameraServer
from tests.rig.polling import wait_for

pytestmark = pytest.mark.pty


def gantry(start: tuple[float, float] = (72.5, 72.5)) -> EmulatedGrbl:
    """The project's X-Carve on a pty (145 mm of travel, homing and soft limits on, 120 mm/s)
    with a quick homing cycle; the carriage at `start`."""
    return EmulatedGrbl(pty=True, start_mm=start, settings={**PROJECT_SETTINGS, 25: 6000.0, 24: 600.0})


def carriage(emu: EmulatedGrbl) -> tuple[float, float]:
    return emu.do(lambda e: e.position_mm)


def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def write_traj(path, t, x, y) -> None:
    vx = np.gradient(x, t)
    vy = np.gradient(y, t)
    rows = ["t_s,x_mm,y_mm,vx_mm_s,vy_mm_s"] + [
        f"{a:.4f},{b:.4f},{c:.4f},{d:.4f},{e:.4f}" for a, b, c, d, e in zip(t, x, y, vx, vy, strict=True)]
    path.write_text("\n".join(rows) + "\n")


@pytest.fixture
def traj(tmp_path):
    t = np.linspace(0, 2.0, 201)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    p = tmp_path / "traj.csv"
    write_traj(p, t, 60 + 40 * s, 50 + 30 * np.sin(np.pi * s))
    return p


def test_check_all_three_devices(capsys) -> None:
    fg, fb = gantry(), FakeBridge()
    srv = FakeCameraServer(lambda: carriage(fg))
    try:
        code = main(["rig", "check", "--gantry", fg.port, "--biotac", fb.port, "--camera", srv.url,
                     "--seconds", "0.8", "--json"])
        out = capsys.readouterr().out
        assert code == 0, out
        s = last_json(out)
        assert s["ok"] and set(s["devices"]) == {"gantry", "biotac", "camera"}
        g = s["devices"]["gantry"]
        assert g["firmware"] == "1.1h" and g["max_rate_mm_min"] == [7200.0, 7200.0] and g["soft_limits"]
        assert any("homing lock" in w for w in g["warnings"])  # in Alarm after the port open's reset
        b = s["devices"]["biotac"]
        assert abs(b["rate_hz"] - 100) < 12 and b["crc_errors"] == 0 and len(b["rest_median_counts"]) == 19
        c = s["devices"]["camera"]
        assert c["width"] == 640 and c["tags_seen"] == [1, 2, 5] and c["fps"] > 15
        assert "firmware Grbl 1.1h" in out and "frames/s" in out
    finally:
        srv.close()
        fb.close()
        fg.stop()


def test_check_reports_a_missing_and_an_unhealthy_device(capsys) -> None:
    fb = FakeBridge(stuck=3)
    try:
        code = main(["rig", "check", "--gantry", "/dev/nonexistent-grbl", "--biotac", fb.port,
                     "--seconds", "0.5", "--json"])
        cap = capsys.readouterr()
        assert code == 1
        s = last_json(cap.out)
        assert not s["devices"]["gantry"]["ok"] and "cannot open serial port" in s["devices"]["gantry"]["reasons"][0]
        assert s["devices"]["biotac"]["stuck"] == [3]
        assert "error: gantry:" in cap.err and "error: biotac:" in cap.err and "stuck" in cap.err
    finally:
        fb.close()
    assert main(["rig", "check"]) == 2
    assert "at least one of" in capsys.readouterr().err


def test_follow_end_to_end(traj, tmp_path, capsys) -> None:
    fg = gantry(start=(20.0, 20.0))
    rec = tmp_path / "rec.csv"
    try:
        code = main(["rig", "follow", "--gantry", fg.port, "--home", "--traj", str(traj), "--record", str(rec),
                     "--safe-feed", "6000", "--json"])
        out = capsys.readouterr().out
        assert code == 0, out
        s = last_json(out)
        assert 40 <= s["segments"] <= 2.0 / 0.015 + 1 and s["status_reports"] >= 15  # 15..50 ms each; 10 Hz
        # the emulator accelerates as GRBL does (measured 0.15-0.63 mm at a load of 5-7 on 2
        # cores; the virtual rig's bound, tests/rig/test_virtual_rig.py)
        assert s["tracking"]["rms_at_lag_mm"] < 1.0 and s["tracking"]["lag_s"] < 0.3
        assert s["final_position_mm"] == pytest.approx([100.0, 50.0], abs=0.01)
        assert carriage(fg) == pytest.approx((100.0, 50.0), abs=0.01)
        # homed first, then the move to the start, at the safe feed
        assert fg.lines().index("$H") < fg.lines().index(fg.jog_lines()[0])
        first = fg.jog_lines()[0]
        assert first.endswith("F6000.0") and "X60.000Y50.000" in first
        lines = rec.read_text().splitlines()
        assert lines[0].startswith("kind,t_host_s") and len(lines) > 60
    finally:
        fg.stop()


def test_follow_refuses_bad_input_without_moving(traj, tmp_path, capsys) -> None:
    fg = gantry(start=(20.0, 20.0))
    try:
        far = tmp_path / "far.csv"
        t = np.linspace(0, 1, 11)
        write_traj(far, t, 60 + 100 * t, 50 + 0 * t)
        assert main(["rig", "follow", "--gantry", fg.port, "--home", "--traj", str(far)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error:") and "outside the workspace" in err and "Traceback" not in err
        assert fg.jog_lines() == []
        bad = tmp_path / "bad.csv"
        bad.write_text("t_s,x_mm\n0,1\n")
        assert main(["rig", "follow", "--gantry", fg.port, "--home", "--traj", str(bad)]) == 2
        assert "lacks column(s) y_mm" in capsys.readouterr().err
        assert main(["rig", "follow", "--gantry", fg.port, "--home", "--traj", str(tmp_path / "none.csv")]) == 2
        assert "not found" in capsys.readouterr().err
        assert main(["rig", "follow", "--gantry", fg.port, "--home", "--traj", str(traj), "--workspace", "1,2"]) == 2
        assert "--workspace" in capsys.readouterr().err
        assert fg.jog_lines() == [] and carriage(fg) == pytest.approx((20.0, 20.0), abs=1e-6)
    finally:
        fg.stop()


def test_follow_fault_stops_and_exits_1(traj, capsys) -> None:
    fg = gantry(start=(60.0, 50.0))
    fg.alarm_after_jogs(10)  # a hard limit switch mid-path
    try:
        code = main(["rig", "follow", "--gantry", fg.port, "--home", "--traj", str(traj)])
        err = capsys.readouterr().err
        assert code == 1 and "error: GrblAlarm: GRBL ALARM:1: Hard limit" in err
        assert wait_for(fg.at_rest) and fg.do(lambda e: e.state) == "Alarm"
        assert b"!" not in fg.realtime_bytes()  # never a feed hold
        assert len(fg.jog_lines()) < 30  # the stream stopped (the path has about 60 segments)
    finally:
        fg.stop()


def test_calibrate_end_to_end(tmp_path, capsys) -> None:
    from rig.calibration import Calibration

    fg = gantry()
    srv = FakeCameraServer(lambda: carriage(fg), offset_mm=(5.0, 5.0))
    out = tmp_path / "cal.toml"
    try:
        code = main(["rig", "calibrate", "--gantry", fg.port, "--home", "--camera", srv.url, "--out", str(out),
                     "--grid", "3x3", "--margin-mm", "15", "--settle-s", "0.05", "--frames", "3", "--feed", "7200",
                     "--json"])
        cap = capsys.readouterr()
        assert code == 0, cap.err
        s = last_json(cap.out)
        assert s["ok"] and s["rms_mm"] < 0.5 and s["points"] == 9 and s["tag_id"] == 5
        assert "residual" in cap.out and "overall: RMS" in cap.out
        assert Calibration.load(out).tag_id == 5
        out2 = tmp_path / "cal2.toml"
        code = main(["rig", "calibrate", "--gantry", fg.port, "--home", "--camera", srv.url, "--out", str(out2),
                     "--grid", "3x3", "--margin-mm", "15", "--settle-s", "0.05", "--frames", "3", "--feed",
                     "7200", "--threshold-mm", "0.00001"])
        cap = capsys.readouterr()
        assert code == 1 and "over the" in cap.err and not out2.exists()
        assert main(["rig", "calibrate", "--gantry", fg.port, "--home", "--camera", srv.url, "--grid", "1x9"]) == 2
    finally:
        srv.close()
        fg.stop()
