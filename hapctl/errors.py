"""The exception tree. User-facing errors derive from `HapctlError` and a built-in type.

The CLI turns any `HapctlError` into one line on stderr and exit code 2; everything else is a bug
and keeps its traceback.
"""

from __future__ import annotations


class HapctlError(Exception):
    """Base of every error hapctl reports to a user."""


class ConfigError(HapctlError, ValueError):
    """A configuration value, file or command-line option is invalid (names the field)."""


class DataError(HapctlError, ValueError):
    """Input data has the wrong shape, NaN, out-of-range values, or is empty."""


class CheckpointError(HapctlError, ValueError):
    """A checkpoint cannot be loaded into the configured model."""


class TrainingDiverged(HapctlError, RuntimeError):
    """Training produced a non-finite loss; the last good checkpoint is kept."""
