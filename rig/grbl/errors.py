"""The exception tree of the GRBL driver. Run-time faults are `GrblFault`s (RuntimeErrors);
bad arguments and configurations are ValueErrors."""

from __future__ import annotations


class GrblFault(RuntimeError):
    """A fault of the machine or the link. The driver has already stopped the machine (jog
    cancel until a status report shows it at rest, a soft reset where it was held with lines
    still buffered) when one of these is raised; every record received before the
    fault stays available through drain_status() / drain_commands()."""


class GrblError(GrblFault):
    """The controller refused a line with `error:N`."""

    def __init__(self, code: int, meaning: str, line: str = "") -> None:
        self.code = code
        self.meaning = meaning
        self.line = line
        where = f" for {line!r}" if line else ""
        super().__init__(f"GRBL error:{code}{where}: {meaning}")


class GrblAlarm(GrblFault):
    """The controller raised `ALARM:N` (or reports the Alarm state)."""

    def __init__(self, code: int | None, meaning: str) -> None:
        self.code = code
        self.meaning = meaning
        head = f"GRBL ALARM:{code}" if code is not None else "GRBL in Alarm state"
        super().__init__(f"{head}: {meaning}")


class GrblDisconnected(GrblFault, ConnectionError):
    """The serial link went away (cable, power, the other end closed the port)."""


class GrblTimeout(GrblFault, TimeoutError):
    """An expected reply (a banner, an `ok`, a status report) did not arrive in time."""


class GrblWatchdog(GrblFault):
    """The host stopped feeding or polling for longer than the watchdog allows."""


class GrblProtocolError(GrblFault):
    """Something on the line is not GRBL 1.1 talking normally (garbage, an unexpected reset,
    an `ok` that answers nothing)."""


class GrblPositionUnknown(GrblFault):
    """The machine's position is not known (after a power-up, DTR or unexpected reset, GRBL
    reports wherever it was reset as its position): home it (`$H`) or, on a machine without
    homing, confirm the position (`Grbl.confirm_position`). Nothing was sent."""


class GrblInterrupted(GrblFault):
    """The machine stopped or was held in the middle of a path (an Idle, Hold or Door report,
    or a limit, feed-hold or door pin in `Pn:`): the pause button on the machine stops the run."""


class GrblFirmwareError(GrblFault):
    """The controller is not a GRBL this driver knows (names what it said)."""


class GrblConfigError(ValueError):
    """A driver setting, or a setting of the machine, makes safe operation impossible."""


class WorkspaceError(ValueError):
    """A target or path lies outside the configured workspace; nothing was sent."""


class PathError(ValueError):
    """A path cannot be followed as given (shape, times, speed, start point); nothing was sent."""
