"""`rig check` on a machine with homing on: the homing lock after the port open is no failure."""

from __future__ import annotations

import pytest

from rig.session import probe_gantry
from tests.rig.fakes import FakeGrbl

pytestmark = pytest.mark.pty


def test_the_homing_lock_is_a_warning() -> None:
    fake = FakeGrbl(alarm_at_start=True)  # $22=1, in Alarm with [MSG:'$H'|'$X' to unlock]
    try:
        r = probe_gantry(fake.port)
    finally:
        fake.close()
    assert r["state"] == "Alarm" and r["homing"]
    assert r["ok"] and not r["reasons"], r
    assert any("homing lock" in w for w in r.get("warnings", [])), r


def test_an_alarm_on_a_machine_without_homing_still_fails() -> None:
    fake = FakeGrbl(alarm_at_start=True)
    fake.settings[22] = "0"
    try:
        r = probe_gantry(fake.port)
    finally:
        fake.close()
    assert not r["ok"] and any("Alarm" in m for m in r["reasons"]), r
