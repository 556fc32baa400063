"""Device interfaces: what the loop needs of a gantry, a tactile sensor and a pose source.

`sim` (the PyBullet world) and `rig` (the physical drivers) satisfy these protocols structurally,
without importing hapctl. Records are plain objects with the attributes below (read-only: frozen
dataclasses and named tuples satisfy them as well as plain classes); every record
carries the host's monotonic receive (or send) time `t_host_s` and, where the device has one, the
time of the device's own clock `t_device_s`. Device clocks have offset and drift: nothing here
assumes they agree with the host (hapctl.align estimates both).

Positions are in the scene frame (mm, origin at the token's lower-left corner, x right, y up).
In lockstep simulation "host time" is simulated time; on the rig it is `time.monotonic()`.

`check_gantry`, `check_tactile` and `check_poses` are the shared checkers that every
implementation (simulator, virtual rig, physical rig, test fakes) must pass; they exercise the
device (follow, busy, stop; frames that keep coming) and check the records it produced.
`tests/core/test_conformance.py` runs them over every implementation.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

N_ELECTRODES = 19
COUNTS_MAX = 4095  # 12-bit ADC


class GantryCommand(Protocol):
    """One motion command as sent: a jog segment or a setpoint towards (x_mm, y_mm)."""

    @property
    def t_host_s(self) -> float: ...  # host time the command was sent
    @property
    def t_due_s(self) -> float: ...  # host time the plan meant the machine to reach the target
    @property
    def x_mm(self) -> float: ...
    @property
    def y_mm(self) -> float: ...
    @property
    def feed_mm_min(self) -> float: ...


class GantryStatus(Protocol):
    """One status report (GRBL `?` reply, or the simulator's equivalent)."""

    @property
    def t_host_s(self) -> float: ...  # host receive time
    @property
    def state(self) -> str: ...  # "Idle", "Jog", "Run", "Hold", "Alarm", ...
    @property
    def x_mm(self) -> float: ...  # machine position mapped to the scene frame
    @property
    def y_mm(self) -> float: ...
    @property
    def z_mm(self) -> float: ...
    @property
    def feed_mm_min(self) -> float: ...
    @property
    def t_query_s(self) -> float: ...  # host time of the `?` it answered; nan if not known


class TactileFrame(Protocol):
    """One BioTac sample: 19 electrode impedances in 12-bit counts."""

    @property
    def seq(self) -> int: ...  # device sequence number (wraps are unwrapped by the reader)
    @property
    def t_device_s(self) -> float: ...  # the device's own clock
    @property
    def t_host_s(self) -> float: ...  # host receive time
    @property
    def counts(self) -> np.ndarray: ...  # shape (19,), integer counts in 0..4095


class TagObservation(Protocol):
    """The carriage tag's position on the bed, from one camera frame."""

    @property
    def t_host_s(self) -> float: ...  # host receive time of the frame
    @property
    def t_device_s(self) -> float: ...  # capture (mid-exposure) time on the camera's clock; nan if unknown
    @property
    def frame_index(self) -> int: ...
    @property
    def x_mm(self) -> float: ...
    @property
    def y_mm(self) -> float: ...
    @property
    def tag_id(self) -> int: ...


class GantryLimits(Protocol):
    @property
    def vmax_mm_s(self) -> tuple[float, float]: ...  # per axis (x, y)
    @property
    def amax_mm_s2(self) -> tuple[float, float]: ...  # per axis (x, y)
    @property
    def workspace_mm(self) -> tuple[float, float, float, float]: ...  # reachable rectangle x0, y0, x1, y1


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


def _wait_until(cond: Callable[[], bool], wait: Callable[[float], None], timeout_s: float) -> bool:
    """Let time pass in steps of 50 ms (`wait`: sleep on a real device, advance a lockstep one)
    until cond() holds; False on timeout (counted in waited time, not wall time)."""
    waited = 0.0
    while not cond():
        if waited >= timeout_s:
            return False
        wait(0.05)
        waited += 0.05
    return True


def _check_records(status: Sequence[GantryStatus], commands: Sequence[GantryCommand],
                   workspace: tuple[float, float, float, float], what: str) -> None:
    if not status:
        raise AssertionError(f"no status records during {what}")
    if not commands:
        raise AssertionError(f"no command records for {what}")
    for rec in status:
        for attr in ("t_host_s", "state", "x_mm", "y_mm", "z_mm", "feed_mm_min"):
            if not hasattr(rec, attr):
                raise AssertionError(f"status record lacks {attr}")
        if not _finite(rec.t_host_s, rec.x_mm, rec.y_mm):
            raise AssertionError(f"status record not finite: {rec!r}")
    x0, y0, x1, y1 = workspace
    for cmd in commands:
        for attr in ("t_host_s", "t_due_s", "x_mm", "y_mm", "feed_mm_min"):
            if not hasattr(cmd, attr):
                raise AssertionError(f"command record lacks {attr}")
        if not (x0 - 1e-6 <= cmd.x_mm <= x1 + 1e-6 and y0 - 1e-6 <= cmd.y_mm <= y1 + 1e-6):
            raise AssertionError(f"command target ({cmd.x_mm}, {cmd.y_mm}) outside the workspace")
        if not (cmd.feed_mm_min > 0 and cmd.t_due_s >= cmd.t_host_s - 1e-9):
            raise AssertionError(f"command without a positive feed or due before it was sent: {cmd!r}")
    if not _nondecreasing([r.t_host_s for r in status]):
        raise AssertionError("status records are not in host-time order")
    if not _nondecreasing([c.t_host_s for c in commands]):
        raise AssertionError("command records are not in host-time order")
    if not any(r.state in ("Run", "Jog") for r in status):
        raise AssertionError(f"no status record shows the machine moving during {what}")


def _collect(drain: Callable[[], list[Any]], wait: Callable[[float], None], timeout_s: float,
             what: str) -> list[Any]:
    """Two drains that each return records (the second only what came after the first)."""
    got: list[Any] = []
    for _ in range(2):
        batch: list[Any] = []

        def more(batch: list[Any] = batch) -> bool:
            batch.extend(drain())
            return bool(batch)

        if not _wait_until(more, wait, timeout_s):
            raise AssertionError(f"no {what} within {timeout_s:g} s")
        got += batch
    return got


def check_gantry(dev: object, wait: Callable[[float], None] = time.sleep, timeout_s: float = 15.0) -> None:
    """Raise AssertionError naming the first way `dev` breaks the Gantry contract.

    Exercises the device from where it stands (at rest, position known, 10 mm free towards the
    workspace centre): follows a 1.2 s path of 6 mm (busy() at once, rest at its end within
    0.5 mm), then a 2 s path back that stop() cancels after 0.5 s (rest before its end), and
    checks the records each produced (not empty, complete, in order, inside the workspace, a
    report while moving). `wait(dt)` lets dt seconds pass: a sleep for a real-time device, the
    simulation's advance for a lockstep one."""
    if not isinstance(dev, Gantry):
        raise AssertionError(f"{type(dev).__name__} lacks Gantry methods")
    lim = dev.limits
    for name in ("vmax_mm_s", "amax_mm_s2"):
        pair = getattr(lim, name)
        if len(pair) != 2 or not all(v > 0 and math.isfinite(v) for v in pair):
            raise AssertionError(f"limits.{name} must be two positive numbers, got {pair!r}")
    ws = lim.workspace_mm
    x0, y0, x1, y1 = ws
    if not (x1 > x0 and y1 > y0):
        raise AssertionError(f"limits.workspace_mm is empty: {ws!r}")
    if dev.busy():
        raise AssertionError("the gantry must be at rest when checked")
    px, py = dev.position_mm()
    if not _finite(px, py):
        raise AssertionError("position_mm() is not finite")
    dev.drain_status()
    dev.drain_commands()
    dx, dy = (x0 + x1) / 2 - px, (y0 + y1) / 2 - py
    norm = math.hypot(dx, dy)
    ux, uy = (dx / norm, dy / norm) if norm > 1e-6 else (1.0, 0.0)
    t = np.linspace(0.0, 1.2, 25)
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])  # from rest to rest
    x, y = px + 6.0 * ux * s, py + 6.0 * uy * s
    dev.follow(t, x, y)
    if not dev.busy():
        raise AssertionError("busy() is False right after follow()")
    if not _wait_until(lambda: not dev.busy(), wait, timeout_s):
        raise AssertionError(f"still busy {timeout_s:g} s after a 1.2 s path")
    ex, ey = dev.position_mm()
    if math.hypot(ex - x[-1], ey - y[-1]) > 0.5:
        raise AssertionError(f"a followed path ended at ({ex:.2f}, {ey:.2f}), not at its end "
                             f"({x[-1]:.2f}, {y[-1]:.2f})")
    _check_records(dev.drain_status(), dev.drain_commands(), ws, "a followed path")
    t2 = np.linspace(0.0, 2.0, 41)
    s2 = 0.5 - 0.5 * np.cos(np.pi * t2 / t2[-1])
    dev.follow(t2, ex + (px - ex) * s2, ey + (py - ey) * s2)
    wait(0.5)
    if not dev.busy():
        raise AssertionError("busy() is False in the middle of a 2 s path")
    dev.stop()
    if not _wait_until(lambda: not dev.busy(), wait, 3.0):
        raise AssertionError("still busy 3 s after stop()")
    sx, sy = dev.position_mm()
    if math.hypot(sx - px, sy - py) < 0.5:
        raise AssertionError("stop() after 0.5 s of a 2 s path: the machine still reached its end")
    wait(0.3)
    if math.hypot(*np.subtract(dev.position_mm(), (sx, sy))) > 0.05:
        raise AssertionError("the machine moved on after stop() reported rest")
    _check_records(dev.drain_status(), dev.drain_commands(), ws, "a stopped path")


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


def check_tactile(dev: object, wait: Callable[[float], None] = time.sleep, timeout_s: float = 5.0) -> None:
    """Raise AssertionError naming the first way `dev` breaks the TactileSensor contract: frames
    arrive (within timeout_s of waiting) and pass check_tactile_frames, across two drains."""
    if not isinstance(dev, TactileSensor):
        raise AssertionError(f"{type(dev).__name__} lacks TactileSensor methods")
    got = _collect(dev.drain, wait, timeout_s, "tactile frames")
    check_tactile_frames(got)


def check_tag_observations(obs: Sequence[TagObservation]) -> None:
    for i, o in enumerate(obs):
        if not _finite(o.t_host_s, o.x_mm, o.y_mm):
            raise AssertionError(f"observation {i}: non-finite time or position")
    if not _nondecreasing([o.t_host_s for o in obs]):
        raise AssertionError("tag observations are not in host-time order")


def check_poses(dev: object, wait: Callable[[float], None] = time.sleep, timeout_s: float = 5.0) -> None:
    """Raise AssertionError naming the first way `dev` breaks the PoseSource contract: tag
    observations arrive (within timeout_s of waiting), complete and in order, across two drains."""
    if not isinstance(dev, PoseSource):
        raise AssertionError(f"{type(dev).__name__} lacks PoseSource methods")
    got = _collect(dev.drain, wait, timeout_s, "tag observations")
    for attr in ("t_host_s", "t_device_s", "frame_index", "x_mm", "y_mm", "tag_id"):
        if not all(hasattr(o, attr) for o in got):
            raise AssertionError(f"tag observation lacks {attr}")
    if any(b.frame_index <= a.frame_index for a, b in itertools.pairwise(got)):
        raise AssertionError("tag observations' frame_index does not increase")
    check_tag_observations(got)
