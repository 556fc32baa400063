"""GRBL 1.1 gantry: pure protocol (`rig.grbl.protocol`), the device class (`rig.grbl.device`)."""

from rig.grbl.device import (
    Grbl,
    GrblCommand,
    GrblConfig,
    GrblLimits,
    GrblStatus,
    TrackingStats,
    plan_segments,
    tracking_stats,
)
from rig.grbl.errors import (
    GrblAlarm,
    GrblConfigError,
    GrblDisconnected,
    GrblError,
    GrblFault,
    GrblFirmwareError,
    GrblProtocolError,
    GrblTimeout,
    GrblWatchdog,
    PathError,
    WorkspaceError,
)
from rig.grbl.protocol import ALARM_CODES, ERROR_CODES, GrblParseError, parse_line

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
    "GrblLimits",
    "GrblParseError",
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
