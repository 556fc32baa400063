"""Plants: what the loop drives. The loop does not know which one it has.

A plant bundles the devices of `hapctl.devices` (a gantry, a tactile sensor, a pose source) with
a clock and a way to let time pass:

- `SimPlant`: the in-process PyBullet simulator in lockstep (`advance` simulates `dt_s`; fast,
  deterministic).
- `RigPlant`: the rig drivers on real ports, the physical gantry or the virtual rig of
  `hapctl sim serve` (`advance` waits `dt_s` of wall time while the drivers' threads collect).

Between two `advance` calls the loop does its own work (windowing, training steps, entropy
maps). It calls `service()` between slices of that work, so that on a rig the drivers hear
from it every `service_s` however long the work takes: GRBL's driver stops the machine when the
host loop has been silent for `host_watchdog_s` while it moves.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

from hapctl.devices import Gantry, PoseSource, TactileSensor

log = logging.getLogger(__name__)


class Plant(Protocol):
    @property
    def gantry(self) -> Gantry: ...

    @property
    def tactile(self) -> TactileSensor: ...

    @property
    def poses(self) -> PoseSource: ...

    realtime: bool
    name: str

    def now(self) -> float:
        """Host time (s): simulated time in lockstep, time.monotonic() on a rig."""

    def advance(self, dt_s: float) -> None:
        """Let `dt_s` of plant time pass (simulate it, or wait for it)."""

    def service(self) -> None:
        """Between slices of the loop's own work: raise a fault a driver has recorded and let
        the drivers hear from the loop (nothing to do in lockstep, where no time passes)."""

    def take_gap_max_s(self) -> float:
        """The longest the drivers went without hearing from the loop since the last call (s;
        NaN in lockstep)."""

    def close(self) -> None: ...


@dataclass
class SimPlant:
    """The lockstep simulator: a `sim.devices.SimRig` over a `sim.world.World`."""

    rig: Any  # sim.devices.SimRig
    name: str = "sim"
    realtime: bool = False

    @classmethod
    def create(cls, scene: Any, world_config: Any = None, seed: int = 0,
               gantry_config: Any = None, noise_seed: int | None = None) -> SimPlant:
        from sim.devices import SimRig
        from sim.world import World

        world = World(scene, world_config, seed=seed, noise_seed=noise_seed)
        return cls(SimRig(world, gantry=gantry_config, seed=seed))

    @property
    def gantry(self) -> Gantry:
        return self.rig.gantry

    @property
    def tactile(self) -> TactileSensor:
        return self.rig.tactile

    @property
    def poses(self) -> PoseSource:
        if self.rig.poses is None:
            raise NotImplementedError("camera frames are on: use the AprilTag tracker on rig.frames")
        return self.rig.poses

    def now(self) -> float:
        return float(self.rig.time_s)

    def advance(self, dt_s: float) -> None:
        self.rig.advance(dt_s)

    def service(self) -> None:
        """Nothing: in lockstep no time passes while the loop works."""

    def take_gap_max_s(self) -> float:
        return math.nan

    def truth(self) -> Any:
        return self.rig.truth()

    def close(self) -> None:
        self.rig.close()


@dataclass
class RigPlant:
    """Rig drivers on real ports (physical gantry or `hapctl sim serve`): real time."""

    gantry: Any  # rig.grbl.Grbl
    tactile: Any  # rig.biotac.BiotacReader
    poses: Any  # a tag tracker over a rig.camera.Camera
    name: str = "rig"
    realtime: bool = True
    service_s: float = 0.25  # the loop polls the gantry at least this often (while not blocked)

    def __post_init__(self) -> None:
        self._deadline = time.monotonic()
        self._polled = self._deadline  # when the plant last polled the gantry
        self._gap_from = self._deadline  # since when the current gap counts
        self._gap_max_s = 0.0

    def now(self) -> float:
        return time.monotonic()

    def advance(self, dt_s: float) -> None:
        """Wait until `dt_s` after the previous deadline (work done since then counts), and
        raise the first fault a driver thread has recorded."""
        self._deadline = max(self._deadline + dt_s, time.monotonic())
        while True:
            self._check_faults()
            self.service()
            left = self._deadline - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.02))

    def service(self) -> None:
        """If `service_s` has passed since the last poll: raise a fault a driver has recorded,
        and poll the gantry (a host call: the driver's host watchdog counts the loop's silence
        from the last one). Only the loop calls this, from its own work and from `advance`: a
        loop that hangs still trips the watchdog."""
        now = time.monotonic()
        if now - self._polled < self.service_s:
            return
        self._check_faults()
        self.gantry.busy()  # raises the gantry's latched fault, too
        self._gap_max_s = max(self._gap_max_s, now - self._gap_from)
        self._polled = self._gap_from = now

    def take_gap_max_s(self) -> float:
        """The longest the loop went without polling the gantry since the last call of this
        (s), the current gap included; the next gap counts from now. The gantry's host watchdog
        faults at `host_watchdog_s` of silence while the machine moves."""
        now = time.monotonic()
        gap = max(self._gap_max_s, now - self._gap_from)
        self._gap_max_s, self._gap_from = 0.0, now
        return gap

    def _check_faults(self) -> None:
        for dev in (self.gantry, self.tactile, self.poses):
            fault = getattr(dev, "fault", None)
            if fault is not None:
                raise fault

    def close(self) -> None:
        """Stop the machine (jog cancel), then close the gantry, the sensor and the camera."""
        errors: list[Exception] = []
        try:
            self.gantry.stop()
        except Exception as exc:  # a dead link cannot stop it; closing must still go on
            errors.append(exc)
        for dev in (self.gantry, self.tactile, self.poses):
            try:
                dev.close()
            except Exception as exc:
                errors.append(exc)
        if errors:
            log.warning("closing the rig: %s", "; ".join(str(e) for e in errors))
