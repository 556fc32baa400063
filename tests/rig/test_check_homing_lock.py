"""`rig check` on a machine with homing on: the homing lock after the port open is no failure.
Against the GRBL emulator on a pty (tests/rig/emulated.py)."""

from __future__ import annotations

import pytest

from rig.session import probe_gantry
from sim.grbl import PROJECT_SETTINGS
from tests.rig.emulated import EmulatedGrbl

pytestmark = pytest.mark.pty


def test_the_homing_lock_is_a_warning() -> None:
    emu = EmulatedGrbl(pty=True)  # $22=1: the port open's reset leaves it in Alarm, [MSG:'$H'|'$X' to unlock]
    try:
        r = probe_gantry(emu.port)
    finally:
        emu.stop()
    assert emu.n_opens == 1
    assert r["state"] == "Alarm" and r["homing"]
    assert r["ok"] and not r["reasons"], r
    assert any("homing lock" in w for w in r.get("warnings", [])), r


def test_an_alarm_on_a_machine_without_homing_still_fails() -> None:
    # $22=0 powers up unlocked: this board (no auto-reset on open) is still in the Alarm of a
    # hard limit from before the probe; the probe's soft reset keeps it in Alarm
    emu = EmulatedGrbl(pty=True, dtr_reset=False, settings={**PROJECT_SETTINGS, 20: 0, 22: 0})
    emu.do(lambda e: e.trigger_alarm(1))
    try:
        r = probe_gantry(emu.port)
    finally:
        emu.stop()
    assert not r["homing"] and r["state"] == "Alarm"
    assert not r["ok"] and any("Alarm" in m for m in r["reasons"]), r
