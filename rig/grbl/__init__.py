"""GRBL 1.1 gantry: pure protocol (`rig.grbl.protocol`), pure driver parts (`config`,
`records`, `limits`, `window`), and the threaded device class (`rig.grbl.device`)."""

from opt.segments import plan_segments
from rig.grbl.config import GrblConfig
from rig.grbl.device import Grbl
from rig.grbl.errors import (
    GrblAlarm,
    GrblConfigError,
    GrblDisconnected,
    GrblError,
    GrblFault,
    GrblFirmwareError,
    GrblInterrupted,
    GrblPositionUnknown,
    GrblProtocolError,
    GrblTimeout,
    GrblWatchdog,
    PathError,
    WorkspaceError,
)
from rig.grbl.protocol import ALARM_CODES, ERROR_CODES, GrblParseError, parse_line
from rig.grbl.records import GrblCommand, GrblLimits, GrblStatus, TrackingStats, tracking_stats

__all__ = [
    "ALARM_CODES",
    "ERROR_CODES",
    "Grbl",
    "GrblAlarm",
    "GrblCommand",
    "GrblConfig",
    "GrblConfigError",
    "GrblDisconnected",
    "GrblError",
    "GrblFault",
    "GrblFirmwareError",
    "GrblInterrupted",
    "GrblLimits",
    "GrblParseError",
    "GrblPositionUnknown",
    "GrblProtocolError",
    "GrblStatus",
    "GrblTimeout",
    "GrblWatchdog",
    "PathError",
    "TrackingStats",
    "WorkspaceError",
    "parse_line",
    "plan_segments",
    "tracking_stats",
]
