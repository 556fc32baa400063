"""Plants: what the loop drives. The loop does not know which one it has.

A plant bundles the devices of `hapctl.devices` (a gantry, a tactile sensor, a pose source) with
a clock and a way to let time pass:

- `SimPlant`: the in-process PyBullet simulator in lockstep (`advance` simulates `dt_s`; fast,
  deterministic).
- `RigPlant`: the rig drivers on real ports, the physical gantry or the virtual rig of
  `hapctl sim serve` (`advance` waits `dt_s` of wall time while the drivers' threads collect).
"""

from __future__ import annotations

import logging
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

    def __post_init__(self) -> None:
        self._deadline = time.monotonic()

    def now(self) -> float:
        return time.monotonic()

    def advance(self, dt_s: float) -> None:
        """Wait until `dt_s` after the previous deadline (work done since then counts), and
        raise the first fault a driver thread has recorded."""
        self._deadline = max(self._deadline + dt_s, time.monotonic())
        while True:
            for dev in (self.gantry, self.tactile, self.poses):
                fault = getattr(dev, "fault", None)
                if fault is not None:
                    raise fault
            left = self._deadline - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(left, 0.02))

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
