"""`RigPlant`'s polls of the drivers between slices of the loop's work, on a fake clock: the
rate, the faults they raise and the longest silence they measure (the rig loop's end-to-end
figure is asserted in tests/loop/test_rig_loop.py)."""

from __future__ import annotations

import numpy as np
import pytest

from hapctl.loop import plants
from hapctl.loop.plants import RigPlant


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def monotonic(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


class Device:
    def __init__(self) -> None:
        self.fault: Exception | None = None
        self.polls = 0

    def busy(self) -> bool:
        self.polls += 1
        if self.fault is not None:
            raise self.fault
        return True


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    clk = Clock()
    monkeypatch.setattr(plants.time, "monotonic", clk.monotonic)
    monkeypatch.setattr(plants.time, "sleep", clk.sleep)
    return clk


def test_service_polls_the_gantry_at_most_every_service_s(clock: Clock) -> None:
    gantry = Device()
    plant = RigPlant(gantry, Device(), Device(), service_s=0.25)
    for _ in range(10):  # ten training steps of 20 ms
        clock.t += 0.02
        plant.service()
    assert gantry.polls == 0  # 0.20 s: not yet
    clock.t += 0.06
    plant.service()
    plant.service()
    assert gantry.polls == 1
    clock.t += 0.3
    plant.service()
    assert gantry.polls == 2


def test_advance_polls_while_it_waits(clock: Clock) -> None:
    gantry = Device()
    plant = RigPlant(gantry, Device(), Device(), service_s=0.25)
    plant.advance(1.0)
    assert 3 <= gantry.polls <= 4
    assert plant.take_gap_max_s() == pytest.approx(0.25, abs=0.03)


def test_the_longest_silence_is_measured_and_restarts_when_taken(clock: Clock) -> None:
    plant = RigPlant(Device(), Device(), Device(), service_s=0.25)
    clock.t += 0.3
    plant.service()
    clock.t += 2.0  # work that never serviced: an entropy map without its tick, say
    plant.service()
    clock.t += 0.4
    plant.service()
    assert plant.take_gap_max_s() == pytest.approx(2.0)
    clock.t += 0.1
    assert plant.take_gap_max_s() == pytest.approx(0.1)  # counts from the last take
    clock.t += 3.0  # the current silence counts too
    assert plant.take_gap_max_s() == pytest.approx(3.0)


@pytest.mark.parametrize("which", ["gantry", "tactile", "poses"])
def test_a_driver_fault_is_raised_from_service(clock: Clock, which: str) -> None:
    devices = {"gantry": Device(), "tactile": Device(), "poses": Device()}
    plant = RigPlant(devices["gantry"], devices["tactile"], devices["poses"], service_s=0.25)
    devices[which].fault = RuntimeError(f"{which} faulted")
    plant.service()  # not due: the loop's work goes on
    clock.t += 0.25
    with pytest.raises(RuntimeError, match=f"{which} faulted"):
        plant.service()


def test_a_failed_drift_fit_at_rest_falls_back_to_the_offset_in_real_time(monkeypatch) -> None:
    """`Explorer.calibrate`: one second at rest cannot tell a crystal's drift, and a host stall
    in it fails the drift fit. On a rig the loop then takes the clock's offset alone (drift 0;
    its refits take the drift later), and says so in the run's log; in lockstep the failure is
    raised. The offset agrees with the full fit's to well under a sample period."""
    from types import SimpleNamespace

    import hapctl.align
    from hapctl.align import AlignConfig
    from hapctl.errors import DataError
    from hapctl.loop.config import LoopConfig
    from hapctl.loop.engine import Explorer
    from hapctl.loop.plants import SimPlant
    from sim.scenes import load_scene

    fit = hapctl.align.estimate_clocks
    logs: list[str] = []

    def stalled(tactile=None, config=None, fit_drift=True, **kw):
        if tactile is not None and fit_drift:
            raise DataError("tactile clock drift is beyond 2000 ppm")
        return fit(tactile=tactile, config=config, fit_drift=fit_drift, **kw)

    def calibrated(realtime: bool, stall: bool) -> SimpleNamespace:
        plant = SimPlant.create(load_scene("leaf"), seed=1)
        plant.realtime = realtime  # the fallback is for real time; the plant is lockstep underneath
        ex = SimpleNamespace(plant=plant, cfg=LoopConfig(), parts=SimpleNamespace(align_config=AlignConfig()),
                             store=SimpleNamespace(log=logs.append))
        with monkeypatch.context() as m:
            if stall:
                m.setattr(hapctl.align, "estimate_clocks", stalled)
            Explorer.calibrate(ex)  # type: ignore[arg-type]  # the parts of an Explorer it reads
        plant.close()
        return ex

    full = calibrated(realtime=True, stall=False)
    fallback = calibrated(realtime=True, stall=True)
    assert fallback.clocks.tactile_drift_ppm == 0.0 and fallback.clocks.tactile_source == "fit"
    t = np.array([f.t_device_s for f in full._recent.frames])
    gap = np.abs(full.clocks.tactile_to_host(t) - fallback.clocks.tactile_to_host(t))
    assert gap.max() < 1e-3, gap.max()
    assert len(logs) == 1 and "its offset alone is used" in logs[0]
    with pytest.raises(DataError, match="beyond 2000 ppm"):
        calibrated(realtime=False, stall=True)
