"""`hapctl rig run`: the closed loop on the rig drivers, end to end against `hapctl sim serve`
(GRBL emulator and BioTac bridge on pseudo-terminals, the camera as a TCP frame stream), and
its bad input without any device."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hapctl.cli import main

HAPCTL = Path(sys.executable).parent / "hapctl"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
WORKSPACE = (7.5, 7.5, 137.5, 137.5)  # the leaf scene's reachable workspace (the virtual travel)
DRIVER_WORKSPACE = (7.55, 7.55, 137.45, 137.45)  # the driver's: 0.05 mm inside the soft limits
# the labels' rms distance from the virtual rig's truth, per episode: measured 0.12-0.38 mm on an
# idle machine and with both cores busy besides, 1.84 mm once while torch jobs shared the
# machine (the stream stalled: tracking 2.8 mm), 3.1 mm with `make test-slow` on two workers.
# Those were tags timed by their arrivals; timed by the camera's stamps (`[align] camera_time`),
# 0.25-0.35 mm with two torch processes saturating both cores. Labels 120 ms off at this speed are ~8 mm off
LABEL_RMS_MM = 1.0

SHORT = """
[loop]
strategy = "active"
budget_mm = {budget}
seed = 2

[planner]
horizon_s = 6.0
knots = 60
control_intervals = 30
"""


def last_json(text: str) -> dict:
    return json.loads(text.strip().splitlines()[-1])


def control(ends: dict, command: str) -> dict:
    host, port = ends["control"].removeprefix("tcp://").rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=5) as s:
        s.sendall(command.encode() + b"\n")
        return json.loads(s.makefile().readline())


def write_rig_toml(path: Path, ends: dict, budget_mm: float, calibration: str = "cal.toml",
                   extra: str = "") -> Path:
    path.write_text(f"""
[rig]
gantry_port = "{ends['gantry']}"
biotac_port = "{ends['biotac']}"
camera = "{ends['camera']}"
calibration = "{calibration}"
scene = "leaf (virtual rig)"
on_alarm = "home"  # a port open resets the board (DTR) and GRBL's position with it: $H
# this machine's 2 cores run the simulated rig, the loop, its planner process and other jobs:
# host stalls of a few tenths of a second happen, which the stream watchdog's default (0.5 s)
# treats as faults. The host watchdog keeps its default (5 s): the loop polls the gantry between
# training steps and blocks of its maps (`RigPlant.service`), and every episode's longest
# silence (`host_gap_max_s`) is asserted below
stream_watchdog_s = 1.5
{extra}
""" + SHORT.format(budget=budget_mm))
    return path


@pytest.fixture(scope="module")
def truth_log(tmp_path_factory) -> Path:
    """Where the virtual rig logs every BioTac sample's ground truth (`--truth`)."""
    return tmp_path_factory.mktemp("truth") / "truth.csv"


@pytest.fixture(scope="module")
def serve_args(truth_log: Path) -> tuple[str, ...]:
    # with the homing lock: every port open needs $H
    return ("--scene", "leaf", "--seed", "5", "--truth", str(truth_log))


@pytest.fixture(scope="module")
def calibrated(serve, tmp_path_factory) -> Path:
    """A calibration made with the rig tools against the virtual rig (which powers up in Alarm)."""
    d = tmp_path_factory.mktemp("rig")
    out = subprocess.run([str(HAPCTL), "rig", "calibrate", "--gantry", serve["gantry"], "--camera",
                          serve["camera"], "--grid", "3x3", "--frames", "3", "--settle-s", "0.2",
                          "--home", "--out", str(d / "cal.toml"), "--json"],
                         capture_output=True, text=True, env=ENV, timeout=120)
    assert out.returncode == 0, out.stderr
    assert last_json(out.stdout)["rms_mm"] < 0.5
    return d


def rig_run(*args: str, timeout_s: float = 150.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(HAPCTL), "rig", "run", *args], capture_output=True, text=True,
                          env=ENV, timeout=timeout_s)


@pytest.mark.slow
@pytest.mark.pty
def test_two_episodes_on_the_virtual_rig(serve, calibrated, truth_log) -> None:
    from hapctl.runs import load
    from hapctl.study.diagnostics import truth_labels

    cfg = write_rig_toml(calibrated / "rig.toml", serve, budget_mm=650.0)
    # and the consolidation after the last episode, while the machine rests
    cfg.write_text(cfg.read_text().replace("[loop]\n", "[loop]\nconsolidate_max_steps = 1000\n"))
    run_dir = calibrated / "run"
    t0 = time.monotonic()
    out = rig_run("--config", str(cfg), "--out", str(run_dir), "--json", "--no-report")
    wall = time.monotonic() - t0
    assert out.returncode == 0, out.stderr
    s = last_json(out.stdout)
    assert s["episodes"] == 2 and s["plant"] == "rig", s
    assert s["path_mm"] == pytest.approx(650.0) and len(s["path_mm_by_episode"]) == 2
    assert s["salience_auc"] is None and s["test_mse"] is None  # no ground truth on a rig
    assert 0.3 < s["duty_cycle"] <= 1.0 and s["samples"] > 500
    assert s["final_state"] == "Idle", s
    # the virtual machine agrees: at rest, inside the workspace
    st = control(serve, "status")["gantry"]
    assert st["state"] == "Idle" and st["speed_mm_s"] == pytest.approx(0.0, abs=1e-6)
    x0, y0, x1, y1 = WORKSPACE
    assert x0 <= st["x_mm"] <= x1 and y0 <= st["y_mm"] <= y1

    run = load(run_dir)
    assert run.complete and len(run.episodes) == 2 and not run.problems
    assert run.consolidated is not None and run.consolidated.entropy is not None
    assert 0 < s["consolidated"]["steps"] <= 1000
    assert s["consolidated"]["n_samples"] == s["samples"]
    assert run.scene_meta["plant"] == "rig" and run.scene_meta["workspace_mm"] == pytest.approx(list(DRIVER_WORKSPACE))
    assert run.config["rig"]["gantry_port"] == serve["gantry"]
    assert run.config["planner"]["end_at_rest"] is True
    for ep in run.episodes:
        m = ep.metrics
        for key in ("path_mm", "cum_path_mm", "duration_s", "duty_cycle", "train_steps",
                    "plan_solve_s", "n_samples"):
            assert key in m, key
        assert m["train_steps"] > 0
        # the loop's longest silence towards the gantry's driver while the episode moved (it polls
        # every 0.25 s): 0.30-0.44 s in the deploying notebook's run (docs/deploy.md). Before the
        # loop polled from inside its work, that run went 4.4 s on an idle machine, and over the
        # 5 s watchdog in CI
        assert 0.2 < m["host_gap_max_s"] < 2.0, m
        smp = ep.samples
        assert len(smp["c"]) >= 0.6 * 100 * m["duration_s"]  # most 100 Hz frames became samples
        assert np.mean(smp["usable"]) > 0.8
        c = smp["c"][smp["usable"]]
        assert np.all((c[:, 0] >= x0 - 1) & (c[:, 0] <= x1 + 1) & (c[:, 1] >= y0 - 1) & (c[:, 1] <= y1 + 1))
        info = run.raw_info(ep.index)
        assert info.closed and not info.truncated
        # the simulated camera stamps its frames: the loop timed the tags by a fitted camera clock
        assert ep.alignment["clocks"]["camera_clock_source"] == "fit", ep.alignment["clocks"]
        # the driver paired the status reports with their queries: timed by them
        assert ep.alignment["clocks"]["status_queried"] > 0.9 * info.counts["/gantry/status"], \
            ep.alignment["clocks"]
        for topic in ("/gantry/command", "/gantry/status", "/camera/tag", "/biotac/frame"):
            assert info.counts.get(topic, 0) > 0, topic
        raw = run.raw(ep.index, ["/gantry/status", "/biotac/frame"])
        status = raw["/gantry/status"]
        # every frame the simulated BioTac made reached the store (seq has no gap); how many it
        # made depends on the physics keeping real time: on a slow shared machine it ran at 0.81x
        # (682 frames, 6.81 s of device time in an 8.39 s episode), so that bound is loose
        seq = raw["/biotac/frame"]["seq"]
        assert info.counts["/biotac/frame"] == len(seq) == int(seq.max() - seq.min()) + 1
        assert len(seq) >= 0.6 * 100 * m["duration_s"]
        # aligned positions agree with the gantry's own reports at the sample times; the
        # readings carried over from the last episode's end (the machine still decelerating
        # there at full limits) need that episode's reports too
        st_t, st_x, st_y = status["t_host_s"], status["x_mm"], status["y_mm"]
        if ep.index > 0:
            prev = run.raw(ep.index - 1, ["/gantry/status"])["/gantry/status"]
            st_t = np.concatenate([prev["t_host_s"], st_t])
            st_x = np.concatenate([prev["x_mm"], st_x])
            st_y = np.concatenate([prev["y_mm"], st_y])
        t = smp["t_host_s"][smp["usable"]]
        sx = np.interp(t, st_t, st_x)
        sy = np.interp(t, st_t, st_y)
        d = np.hypot(c[:, 0] - sx, c[:, 1] - sy)
        assert np.median(d) < 3.0 and np.percentile(d, 95) < 8.0, (np.median(d), np.percentile(d, 95))
    # the labels against the virtual rig's ground truth, matched by frame seq (`--truth`): the
    # whole real-time chain (clock fits, latencies, fusion, the camera calibration)
    time.sleep(0.5)  # the log is flushed every 0.2 s
    labels = truth_labels(run_dir, truth_log)
    for r in labels:
        assert r["found_share"] > 0.99, r
        assert r["label_error_rms_mm"] < LABEL_RMS_MM, labels
    # the first plan was not cut by the budget: it ends at rest (the driver starts paths from rest)
    p0 = run.episodes[0].plan
    assert np.hypot(p0["vx_mm_s"][-1], p0["vy_mm_s"][-1]) < 1e-6
    # planned at the machine's full limits, and GRBL kept on the plan's clock
    assert s["plan_vmax_mm_s"] == pytest.approx(120.0) and s["plan_amax_mm_s2"] == pytest.approx(500.0)
    # executed against planned at one constant delay; the GRBL driver runs in its own process.
    # Measured 0.63-0.81 mm here, 1.65 once when CI shared the 2 cores with other work: the
    # virtual rig, the driver, the planner and the training all compete for them, so this bound
    # catches a broken stream (GRBL slowing at every junction put it ~7 mm off), not the schedule. The
    # issue's 1.5 mm bar is `rig follow`'s (tests/rig/test_virtual_rig.py, docs/deploy.md).
    assert s["tracking_rms_mm"] is not None and s["tracking_rms_mm"] < 3.0, s
    print(f"rig run: {wall:.1f} s wall, duty cycle {s['duty_cycle']:.3f}, paths {s['path_mm_by_episode']}, "
          f"tracking {s['tracking_rms_mm']:.2f} mm at {s['delay_s']:.3f} s, label error against the truth "
          f"{[round(r['label_error_rms_mm'], 2) for r in labels]} mm rms")


@pytest.mark.slow
@pytest.mark.pty
def test_an_alarm_mid_run_stops_the_machine_and_keeps_the_episodes(serve, calibrated) -> None:
    """Last in this module: the alarm leaves the virtual machine in Alarm."""
    from hapctl.runs import load

    cfg = write_rig_toml(calibrated / "rig-long.toml", serve, budget_mm=5000.0)
    run_dir = calibrated / "run-alarm"
    proc = subprocess.Popen([str(HAPCTL), "rig", "run", "--config", str(cfg), "--out", str(run_dir),
                             "--json", "--no-report"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # until episode 0 is saved and episode 1 has begun
            if (run_dir / "run.toml").exists() and len(load(run_dir).episodes) >= 1:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        else:
            pytest.fail("episode 0 was not saved within 90 s")
        time.sleep(1.5)
        control(serve, "alarm 1")
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, (out, err)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: gantry: GrblAlarm"), err
    assert "the machine was stopped" in lines[0] and "--resume" in lines[0]
    st = control(serve, "status")["gantry"]
    assert st["speed_mm_s"] == pytest.approx(0.0, abs=1e-6)  # stopped, not coasting on
    run = load(run_dir)
    assert not run.complete and len(run.episodes) >= 1
    assert "GrblAlarm" in run.log_text  # the fault is in the run's log too
    assert run.raw_info(0).closed


# -- bad input, no device needed ---------------------------------------------------------------


def good_calibration(path: Path) -> Path:
    from rig.calibration import calibration_from_points

    mm = np.array([[x, y] for x in (10.0, 70.0, 130.0) for y in (10.0, 70.0, 130.0)])
    px = 200.0 + 4.0 * mm  # an exact affine map: zero residual
    calibration_from_points(px, mm, tag_id=0).save(path)
    return path


def one_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


ENDS = {"gantry": "/dev/null", "biotac": "/dev/null", "camera": "tcp://127.0.0.1:9"}


def test_a_missing_rig_field_is_named(tmp_path, capsys) -> None:
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[rig]\ngantry_port = "/dev/ttyACM0"\nbiotac_port = "/dev/ttyACM1"\ncamera = 0\n')
    assert main(["rig", "run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    assert "calibration" in one_error(capsys)
    assert not (tmp_path / "run").exists()


def test_no_rig_table_unknown_and_invalid_fields(tmp_path, capsys) -> None:
    cfg = tmp_path / "rig.toml"
    cfg.write_text(SHORT.format(budget=100.0))
    assert main(["rig", "run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    assert "[rig]" in one_error(capsys)
    write_rig_toml(cfg, ENDS, 100.0, extra="gantry_speed = 3")
    assert main(["rig", "run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    assert "rig.gantry_speed" in one_error(capsys)
    write_rig_toml(cfg, ENDS, 100.0, extra="plan_speed_fraction = 1.5")
    assert main(["rig", "run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    assert "rig.plan_speed_fraction" in one_error(capsys)
    write_rig_toml(cfg, ENDS, 100.0, extra='tag_id = -1')
    assert main(["rig", "run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    assert "rig.tag_id" in one_error(capsys)


def test_a_port_that_does_not_exist(tmp_path, capsys) -> None:
    good_calibration(tmp_path / "cal.toml")
    ends = {**ENDS, "gantry": str(tmp_path / "ttyACM9")}
    cfg = write_rig_toml(tmp_path / "rig.toml", ends, 100.0)
    assert main(["rig", "run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    msg = one_error(capsys)
    assert "gantry" in msg and "ttyACM9" in msg
    assert not (tmp_path / "run").exists()


def test_a_missing_calibration_file(tmp_path, capsys) -> None:
    cfg = write_rig_toml(tmp_path / "rig.toml", ENDS, 100.0, calibration="nowhere.toml")
    assert main(["rig", "run", "--config", str(cfg), "--out", str(tmp_path / "run")]) == 2
    msg = one_error(capsys)
    assert "calibration" in msg and "nowhere.toml" in msg


def test_rig_config_reads_every_table(tmp_path) -> None:
    from hapctl.loop.rig_run import load_rig_run_config

    good_calibration(tmp_path / "cal.toml")
    cfg = write_rig_toml(tmp_path / "rig.toml", ENDS, 650.0,
                         extra="workspace_mm = [10.0, 10.0, 130.0, 130.0]\ntag_id = 3")
    rig, run = load_rig_run_config(cfg, budget_mm=700.0)
    assert rig.calibration == str(tmp_path / "cal.toml")  # relative to the TOML file
    assert rig.workspace_mm == (10.0, 10.0, 130.0, 130.0) and rig.tag_id == 3
    assert rig.camera == "tcp://127.0.0.1:9"
    assert run.planner.horizon_s == 6.0 and run.planner.knots == 60
    assert run.loop.budget_mm == 700.0 and run.loop.seed == 2  # the option over the file
