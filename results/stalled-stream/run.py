"""A host that stalls mid-episode, in lockstep: do the labels follow the plan? (docs/science.md §16)

The lockstep gantry (`sim.devices.SimGantry`) writes a plan's jog segments as the rig driver
does, `lead_s` ahead and within the planner's blocks. Here its host writes nothing for STALL_S of
simulated time from AT_S after the start of every episode's plan (what a loaded host does to the
real stream: GRBL runs its queue dry, stops, and the pace keeper makes up the delay afterwards).
Lines already in flight still arrive. Everything else is `hapctl sim run`; its `--json` line
carries `label_error_rms_mm` per episode (labels against the simulator's truth).

    python results/stalled-stream/run.py AT_S STALL_S [hapctl sim run options]
    python results/stalled-stream/run.py 10 0.6 --scene acrylic_shapes --strategy active \\
        --seed 1 --budget-mm 3600 --out runs/stall --json
"""

import sys

import sim.devices as devices
from hapctl.cli import main

AT_S, STALL_S = float(sys.argv[1]), float(sys.argv[2])
_tick, _follow = devices.SimGantry._tick, devices.SimGantry.follow


def tick(self: devices.SimGantry, now: float) -> None:
    t0 = getattr(self, "_stall_t0", None)
    if t0 is not None and AT_S <= now - t0 < AT_S + STALL_S:
        while self._in_flight and self._in_flight[0][0] <= now + 1e-12:  # already on the wire
            _, x, y, feed = self._in_flight.popleft()
            self._planner.queue_line(x, y, feed, kind="jog")
        return
    _tick(self, now)


def follow(self: devices.SimGantry, *args: object, **kwargs: object) -> None:
    self._stall_t0 = self._rig.time_s
    _follow(self, *args, **kwargs)


devices.SimGantry._tick = tick  # type: ignore[method-assign]
devices.SimGantry.follow = follow  # type: ignore[method-assign]
sys.argv = ["hapctl", "sim", "run", *sys.argv[3:]]
main()
