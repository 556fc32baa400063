"""`hapctl rig check | follow | calibrate` end to end against `hapctl sim serve` (the virtual rig:
GRBL 1.1 emulator and BioTac bridge on real pseudo-terminals, the camera as a TCP frame stream).

The drivers run unmodified; the virtual rig runs in real time in its own process."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hapctl.cli import main

pytestmark = [pytest.mark.slow, pytest.mark.pty]


@pytest.fixture(scope="module")
def serve_args() -> tuple[str, ...]:
    return ("--scene", "leaf", "--seed", "3", "--no-homing-lock")


def last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_check_all_devices(serve, capsys) -> None:
    code = main(["rig", "check", "--gantry", serve["gantry"], "--biotac", serve["biotac"],
                 "--camera", serve["camera"], "--seconds", "1.5", "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    s = last_json(cap.out)["devices"]
    assert s["gantry"]["firmware"].startswith("1.1")
    assert s["gantry"]["max_rate_mm_min"] == [7200.0, 7200.0] and s["gantry"]["soft_limits"]
    assert s["biotac"]["rate_hz"] == pytest.approx(100.0, rel=0.1) and s["biotac"]["crc_errors"] == 0
    assert s["camera"]["fps"] > 15 and len(s["camera"]["tags_seen"]) >= 2


def test_calibrate_reaches_half_a_millimetre(serve, tmp_path, capsys) -> None:
    out = tmp_path / "cal.toml"
    code = main(["rig", "calibrate", "--gantry", serve["gantry"], "--camera", serve["camera"],
                 "--home", "--out", str(out), "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    s = last_json(cap.out)
    assert s["ok"] and s["points"] == 25 and s["rms_mm"] < 0.5
    assert out.exists()


def gentle_path(tmp_path: Path, duration_s: float = 8.0) -> Path:
    t = np.linspace(0, duration_s, int(duration_s * 10) + 1)
    ramp = np.minimum(1.0, t / 1.5) * np.minimum(1.0, (duration_s - t) / 1.5)
    x = 72.5 + 40 * ramp * np.sin(2 * np.pi * t / 6)
    y = 72.5 + 35 * ramp * np.sin(2 * np.pi * t / 4)
    p = tmp_path / "traj.csv"
    vx, vy = np.gradient(x, t), np.gradient(y, t)
    np.savetxt(p, np.c_[t, x, y, vx, vy], delimiter=",", header="t_s,x_mm,y_mm,vx_mm_s,vy_mm_s",
               comments="", fmt="%.5f")
    return p


def test_follow_refuses_without_homing_after_the_port_open(serve, tmp_path, capsys) -> None:
    """The port open resets the board (DTR) and GRBL's position with it: no motion without $H."""
    code = main(["rig", "follow", "--gantry", serve["gantry"], "--traj", str(gentle_path(tmp_path))])
    cap = capsys.readouterr()
    assert code == 1 and "GrblPositionUnknown" in cap.err and "--home" in cap.err
    code = main(["rig", "follow", "--gantry", serve["gantry"], "--traj", str(gentle_path(tmp_path)),
                 "--unlock"])
    cap = capsys.readouterr()
    assert code == 1 and "cannot stand in for homing" in cap.err


def test_follow_tracks_a_planned_path(serve, tmp_path, capsys) -> None:
    code = main(["rig", "follow", "--gantry", serve["gantry"], "--traj", str(gentle_path(tmp_path)),
                 "--home", "--json"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    s = last_json(cap.out)
    tr = s["tracking"]
    assert tr["n_reports"] >= 60  # 8 s at 10 Hz
    assert tr["rms_at_lag_mm"] < 1.0 and tr["lag_s"] < 0.3
    assert s["final_position_mm"] == pytest.approx([72.5, 72.5], abs=0.05)


def control(serve: dict, line: str) -> dict:
    host, port = serve["control"].removeprefix("tcp://").rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=5) as s:
        s.sendall(line.encode() + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            buf += s.recv(4096)
    reply = json.loads(buf)
    assert reply["ok"], reply
    return reply


@pytest.fixture
def driver(serve):
    """The GRBL driver on the virtual rig, homed, at rest at the token's centre."""
    from rig.grbl import Grbl

    g = Grbl.open(serve["gantry"])
    try:
        g.home()
        g.move_to(72.5, 72.5, 6000)
        g.wait(10)
        g.drain_status()
        yield g
    finally:
        control(serve, "pins -")
        try:  # park near the switches: the next port open's homing is short
            g.clear_fault()
            if g.state == "Idle" and g.position_known:
                g.move_to(12.0, 12.0, 6000)
                g.wait(5)
        except Exception:
            pass
        g.close()


def a_path(g, duration_s: float = 4.0):
    x0, y0 = g.position_mm()
    t = np.linspace(0.0, duration_s, int(duration_s * 50) + 1)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration_s)
    return t, x0 + 40.0 * s, y0 + 30.0 * s


def stopped_and_responsive(serve: dict, g) -> None:
    """The virtual machine at rest (its true speed 0, not held), and GRBL parses lines."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        st = control(serve, "status")["gantry"]
        if st["speed_mm_s"] == 0.0 and st["state"] in ("Idle", "Alarm"):
            break
        time.sleep(0.05)
    assert st["speed_mm_s"] == 0.0 and st["state"] in ("Idle", "Alarm"), st
    g.clear_fault()
    assert g.query("") == []


@pytest.mark.parametrize(("pins", "what"), [("X", "X limit"), ("H", "feed hold")])
def test_a_pin_mid_path_is_a_fault_that_stops_the_stream(serve, driver, pins, what) -> None:
    """A limit switch ($21=0: no hard-limit alarm) or the pause button (the hold pin: GRBL holds)
    during a path: `Pn:` in the reports, a fault, the machine stopped and responsive."""
    from rig.grbl import GrblInterrupted

    g = driver
    g.follow(*a_path(g))
    time.sleep(1.0)
    control(serve, f"pins {pins}")
    with pytest.raises(GrblInterrupted, match=what):
        g.wait(5)
    assert g.wait_stopped(5)
    control(serve, "pins -")
    x, y = g.position_mm()
    assert not np.allclose((x, y), (112.5, 102.5), atol=1.0)  # it did not run to the end
    stopped_and_responsive(serve, g)


def test_a_noisy_link_skips_garbled_reports_and_recovers_a_lost_ok(serve, driver) -> None:
    g = driver
    n_bad, n_lost = g.n_bad_status, g.n_lost_ok
    control(serve, "garble status 2")  # two unparseable reports: below 3 in 1 s, skipped
    control(serve, "drop ok 1")  # the ok of the next line is lost on the link
    g.follow(*a_path(g, 2.0))
    g.wait(10)
    assert g.fault is None
    assert g.n_bad_status - n_bad == 2
    assert g.n_lost_ok - n_lost == 1  # recovered from reports showing GRBL drained, no timeout
    assert np.allclose(g.position_mm(), (112.5, 102.5), atol=0.1)
    control(serve, "garble status 5")  # more than 3 in 1 s: a noisy link is a fault
    with pytest.raises(Exception, match="unparseable status reports"):
        for _ in range(40):
            g.busy()
            time.sleep(0.05)


def test_an_alarm_mid_path_ends_in_a_stopped_responsive_machine(serve, driver) -> None:
    """ALARM:9 (homing fail, not critical) during a path: a fault, the machine at rest, GRBL
    answering; ALARM:1 (critical) leaves it needing a reset, which reset() gives."""
    from rig.grbl import GrblAlarm

    g = driver
    g.follow(*a_path(g))
    time.sleep(1.0)
    control(serve, "alarm 9")
    with pytest.raises(GrblAlarm):
        g.wait(5)
    assert g.wait_stopped(5)
    stopped_and_responsive(serve, g)


def test_an_alarm_mid_path_stops_with_a_typed_error(serve, tmp_path, capsys) -> None:
    """Last in this module: the alarm leaves the virtual machine needing a reset."""
    host, port = serve["control"].removeprefix("tcp://").rsplit(":", 1)

    def raise_alarm() -> None:
        time.sleep(3.0)
        with socket.create_connection((host, int(port)), timeout=5) as s:
            s.sendall(b"alarm 1\n")
            s.recv(4096)

    th = threading.Thread(target=raise_alarm, daemon=True)
    th.start()
    code = main(["rig", "follow", "--gantry", serve["gantry"], "--traj", str(gentle_path(tmp_path)),
                 "--home"])
    th.join()
    cap = capsys.readouterr()
    assert code == 1 and "GrblAlarm" in cap.err and "ALARM:1" in cap.err
