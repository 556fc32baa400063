"""`hapctl rig check | follow | calibrate` end to end against `hapctl sim serve` (the virtual rig:
GRBL 1.1 emulator and BioTac bridge on real pseudo-terminals, the camera as a TCP frame stream).

The drivers run unmodified; the virtual rig runs in real time in its own process."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hapctl.cli import main

ROOT = Path(__file__).resolve().parents[2]
HAPCTL = Path(sys.executable).parent / "hapctl"

pytestmark = [pytest.mark.slow, pytest.mark.pty]


@pytest.fixture(scope="module")
def serve():
    proc = subprocess.Popen(
        [str(HAPCTL), "sim", "serve", "--scene", "leaf", "--seed", "3", "--no-homing-lock"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if not line:
            err = proc.stderr.read() if proc.stderr else ""
            pytest.fail(f"hapctl sim serve printed nothing: {err[-2000:]}")
        ends = json.loads(line)
        assert {"gantry", "biotac", "camera"} <= set(ends)
        yield ends
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
        assert code == 0, f"sim serve exited {code}"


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
