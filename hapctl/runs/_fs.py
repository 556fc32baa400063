"""Durable file operations for the run store: fsync, atomic replace, space and permission checks.

Every artifact that must survive a crash is written to its final directory with its data fsynced
before it becomes visible under its final name (`rename` is atomic on POSIX file systems), and the
directory holding the new name is fsynced after the rename.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from pathlib import Path

from hapctl.errors import ConfigError, HapctlError


class StoreWriteError(HapctlError, OSError):
    """Writing the run directory failed while the run was going (disk full, device gone).

    Raised as `StoreWriteError(errno, message)`; `str()` is the message alone."""

    def __str__(self) -> str:
        return str(self.strerror) if self.strerror else super().__str__()


def fsync_dir(path: Path) -> None:
    """Make the entries of directory `path` (new names, renames, removals) durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_synced(path: Path, data: bytes) -> None:
    """Write `data` to a new file `path` and fsync it (no rename: for files inside a temp dir)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Replace `path` by a file holding `data`, atomically: readers see the old or the new file."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]
        os.fsync(fd)
        os.close(fd)
        fd = -1
        os.replace(tmp, path)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(path.parent)


def append_synced(path: Path, data: bytes) -> None:
    """Append `data` to `path` (created if missing) and fsync it."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def existing_ancestor(path: Path) -> Path:
    """The nearest ancestor of `path` (or `path` itself) that exists."""
    p = path.absolute()
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def check_writable(directory: Path, what: str) -> None:
    """Create, fsync and remove a probe file in `directory`, or raise ConfigError saying why.

    A real write, not `os.access`: root ignores permission bits, and a read-only mount, a full
    disk or a quota shows only when something is written.
    """
    try:
        fd, probe = tempfile.mkstemp(prefix=".hapctl-probe-", dir=directory)
    except OSError as exc:
        raise ConfigError(f"{what} {directory} is not writable: {exc.strerror or exc}") from exc
    try:
        os.write(fd, b"probe")
        os.fsync(fd)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise ConfigError(f"{what} {directory}: no space left on the device") from exc
        raise ConfigError(f"{what} {directory} is not writable: {exc.strerror or exc}") from exc
    finally:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(probe)


def check_free_space(directory: Path, min_free_mb: float, what: str) -> float:
    """Return the free space (MB) of the file system holding `directory`; raise ConfigError when it
    is below `min_free_mb`."""
    usage = shutil.disk_usage(directory)
    free_mb = usage.free / 1e6
    if free_mb < min_free_mb:
        raise ConfigError(
            f"{what} {directory}: only {free_mb:.0f} MB free on its disk, the run store needs at "
            f"least {min_free_mb:.0f} MB (store.min_free_mb)"
        )
    return free_mb
