"""Device interfaces: what the loop needs of a gantry, a tactile sensor and a pose source.

`sim` (the PyBullet world) and `rig` (the physical drivers) satisfy these protocols structurally,
without importing hapctl. Records are plain objects with the attributes below; every record
carries the host's monotonic receive (or send) time `t_host_s` and, where the device has one, the
time of the device's own clock `t_device_s`. Device clocks have offset and drift: nothing here
assumes they agree with the host (hapctl.align estimates both).

Positions are in the scene frame (mm, origin at the token's lower-left corner, x right, y up).
In lockstep simulation "host time" is simulated time; on the rig it is `time.monotonic()`.

`check_gantry`, `check_tactile` and `check_poses` are the shared checkers that every
implementation (simulator, virtual rig, physical rig, test fakes) must pass.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

N_ELECTRODES = 19
COUNTS_MAX = 4095  # 12-bit ADC


class GantryCommand(Protocol):
    """One motion command as sent: a jog segment or a setpoint towards (x_mm, y_mm)."""

    t_host_s: float  # host time the command was sent
    t_due_s: float  # host time the plan meant the machine to reach the target
    x_mm: float
    y_mm: float
    feed_mm_min: float


class GantryStatus(Protocol):
    """One status report (GRBL `?` reply, or the simulator's equivalent)."""

    t_host_s: float  # host receive time
    state: str  # "Idle", "Jog", "Run", "Hold", "Alarm", ...
    x_mm: float  # machine position mapped to the scene frame
    y_mm: float
    z_mm: float
    feed_mm_min: float


class TactileFrame(Protocol):
    """One BioTac sample: 19 electrode impedances in 12-bit counts."""

    seq: int  # device sequence number (wraps are unwrapped by the reader)
    t_device_s: float  # the device's own clock
    t_host_s: float  # host receive time
    counts: np.ndarray  # shape (19,), integer counts in 0..4095


class TagObservation(Protocol):
    """The carriage tag's position on the bed, from one camera frame."""

    t_host_s: float  # host receive time of the frame
    t_device_s: float  # capture (mid-exposure) time on the camera's clock; nan if unknown
    frame_index: int
    x_mm: float
    y_mm: float
    tag_id: int


class GantryLimits(Protocol):
    vmax_mm_s: tuple[float, float]  # per axis (x, y)
    amax_mm_s2: tuple[float, float]  # per axis (x, y)
    workspace_mm: tuple[float, float, float, float]  # reachable rectangle x0, y0, x1, y1


@runtime_checkable
class Gantry(Protocol):
    """An XY carriage that follows planned paths under its own speed and acceleration limits."""

    @property
    def limits(self) -> GantryLimits: ...

    def follow(self, t_s: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray) -> None:
        """Start following a planned path (times from 0); returns at once. The first point must be
        the current position."""

    def move_to(self, x_mm: float, y_mm: float, feed_mm_min: float) -> None:
        """Start a straight move at a given feed; returns at once."""

    def busy(self) -> bool:
        """True while a path or move is being executed."""

    def stop(self) -> None:
        """Cancel motion: decelerate to rest within the limits and drop queued commands."""

    def position_mm(self) -> tuple[float, float]:
        """The latest reported position."""

    def drain_commands(self) -> list[GantryCommand]:
        """Commands sent since the last call, oldest first."""

    def drain_status(self) -> list[GantryStatus]:
        """Status reports received since the last call, oldest first."""

    def close(self) -> None: ...


@runtime_checkable
class TactileSensor(Protocol):
    def drain(self) -> list[TactileFrame]:
        """Frames received since the last call, oldest first."""

    def close(self) -> None: ...


@runtime_checkable
class PoseSource(Protocol):
    def drain(self) -> list[TagObservation]:
        """Tag observations since the last call, oldest first."""

    def close(self) -> None: ...


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _nondecreasing(times: Sequence[float]) -> bool:
    return all(b >= a for a, b in itertools.pairwise(times))


def check_gantry(dev: object) -> None:
    """Raise AssertionError naming the first way `dev` breaks the Gantry contract."""
    if not isinstance(dev, Gantry):
        raise AssertionError(f"{type(dev).__name__} lacks Gantry methods")
    lim = dev.limits
    for name in ("vmax_mm_s", "amax_mm_s2"):
        pair = getattr(lim, name)
        if len(pair) != 2 or not all(v > 0 and math.isfinite(v) for v in pair):
            raise AssertionError(f"limits.{name} must be two positive numbers, got {pair!r}")
    x0, y0, x1, y1 = lim.workspace_mm
    if not (x1 > x0 and y1 > y0):
        raise AssertionError(f"limits.workspace_mm is empty: {lim.workspace_mm!r}")
    x, y = dev.position_mm()
    if not _finite(x, y):
        raise AssertionError("position_mm() is not finite")
    status = dev.drain_status()
    commands = dev.drain_commands()
    for rec in status:
        for attr in ("t_host_s", "state", "x_mm", "y_mm", "z_mm", "feed_mm_min"):
            if not hasattr(rec, attr):
                raise AssertionError(f"status record lacks {attr}")
    for cmd in commands:
        for attr in ("t_host_s", "t_due_s", "x_mm", "y_mm", "feed_mm_min"):
            if not hasattr(cmd, attr):
                raise AssertionError(f"command record lacks {attr}")
    if not _nondecreasing([r.t_host_s for r in status]):
        raise AssertionError("status records are not in host-time order")
    if not _nondecreasing([c.t_host_s for c in commands]):
        raise AssertionError("command records are not in host-time order")


def check_tactile_frames(frames: Sequence[TactileFrame]) -> None:
    """Raise AssertionError naming the first frame that breaks the TactileFrame contract."""
    last_seq = None
    for i, f in enumerate(frames):
        counts = np.asarray(f.counts)
        if counts.shape != (N_ELECTRODES,):
            raise AssertionError(f"frame {i}: counts shape {counts.shape}, expected (19,)")
        if not np.issubdtype(counts.dtype, np.integer):
            raise AssertionError(f"frame {i}: counts dtype {counts.dtype} is not integer")
        if counts.min() < 0 or counts.max() > COUNTS_MAX:
            raise AssertionError(f"frame {i}: counts outside 0..4095")
        if not _finite(f.t_device_s, f.t_host_s):
            raise AssertionError(f"frame {i}: non-finite time stamp")
        if last_seq is not None and f.seq <= last_seq:
            raise AssertionError(f"frame {i}: seq {f.seq} does not increase (after {last_seq})")
        last_seq = f.seq
    if not _nondecreasing([f.t_host_s for f in frames]):
        raise AssertionError("tactile frames are not in host-time order")


def check_tactile(dev: object) -> None:
    if not isinstance(dev, TactileSensor):
        raise AssertionError(f"{type(dev).__name__} lacks TactileSensor methods")
    check_tactile_frames(dev.drain())


def check_tag_observations(obs: Sequence[TagObservation]) -> None:
    for i, o in enumerate(obs):
        if not _finite(o.t_host_s, o.x_mm, o.y_mm):
            raise AssertionError(f"observation {i}: non-finite time or position")
    if not _nondecreasing([o.t_host_s for o in obs]):
        raise AssertionError("tag observations are not in host-time order")


def check_poses(dev: object) -> None:
    if not isinstance(dev, PoseSource):
        raise AssertionError(f"{type(dev).__name__} lacks PoseSource methods")
    check_tag_observations(dev.drain())
