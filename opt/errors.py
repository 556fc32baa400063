"""Typed errors of `opt` (built-in subclasses; `hapctl` maps them to user messages)."""

from __future__ import annotations


class OptError(Exception):
    """Base of every error `opt` raises on bad input."""


class TargetError(OptError, ValueError):
    """A target grid is unusable: wrong shape, NaN/inf, negative values, no mass, bad extent."""


class LimitsError(OptError, ValueError):
    """Motion limits or a workspace are invalid (zero/negative limits, empty rectangle)."""


class InfeasibleError(OptError, ValueError):
    """The request cannot be met under the limits (start outside the workspace, an end state
    that cannot be reached in the horizon, a path length that cannot be run in the time)."""


class TrajectoryFileError(OptError, ValueError):
    """A trajectory CSV is missing, malformed or not a trajectory (names the line or column)."""
