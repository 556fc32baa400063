"""Writing a run directory: `RunStore.create`, `RunStore.resume`, episodes, log, summary.

The layout and the crash-safety rules are in docs/run-format.md. In short: the directory becomes
visible only once it holds a complete `run.toml` (it is built under a hidden temporary name next to
its final one and renamed); an episode's artifacts are written and fsynced in a hidden temporary
directory, a `DONE` manifest last, and the directory is then renamed to `episodes/NNN`; only then
is its line appended to `metrics.jsonl`. A half-written episode is therefore never visible as an
episode, and `resume` removes it and renames the raw file of every episode past the last complete
one to `episode_NNN.partial.mcap`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import errno
import fcntl
import io
import json
import math
import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.config import check
from hapctl.errors import ConfigError, DataError
from hapctl.runs import _fs
from hapctl.runs._fs import StoreWriteError
from hapctl.runs.raw import RawWriter, plain

FORMAT_VERSION = 1
META_TABLE = "hapctl_run"
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
EPISODE_DIGITS = 3
CONSOLIDATED = "consolidated"  # the model trained on the whole run after its last episode


@dataclass(frozen=True)
class StoreSettings:
    """How the run store writes (a `[store]` table in a config file maps onto it)."""

    flush_interval_s: float = 0.5
    """Raw data is handed to the OS at least this often, in data time and in wall time (s)."""
    fsync_interval_s: float = 1.0
    """Raw files are fsynced (durable against a power cut) at least this often (s)."""
    frame_interval_s: float = 1.0
    """Camera frames are kept at most once per this interval (s)."""
    min_free_mb: float = 256.0
    """A run does not start, or resume, with less free space than this on its disk (MB)."""

    def __post_init__(self) -> None:
        for name in ("flush_interval_s", "fsync_interval_s", "frame_interval_s"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, f"store.{name}", f"must be a positive number of seconds, got {value!r}")
        check(self.flush_interval_s <= 1.0, "store.flush_interval_s", "must be at most 1 s (crash safety)")
        check(math.isfinite(self.min_free_mb) and self.min_free_mb >= 0, "store.min_free_mb", f"must be >= 0, got {self.min_free_mb!r}")


def episode_name(k: int) -> str:
    return f"{k:0{EPISODE_DIGITS}d}"


def raw_name(k: int) -> str:
    return f"episode_{episode_name(k)}.mcap"


def _now_utc() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def _json_bytes(obj: Any, where: str) -> bytes:
    return (json.dumps(plain(obj, where), indent=1, allow_nan=False) + "\n").encode()


def _toml_plain(value: Any, where: str) -> Any:
    """Config values as TOML can hold them: None dropped (TOML has no null), numpy to Python."""
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise DataError(f"config {where}: keys must be strings, got {k!r}")
            if v is None:
                continue
            out[k] = _toml_plain(v, f"{where}.{k}" if where else k)
        return out
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _toml_plain(dataclasses.asdict(value), where)
    if isinstance(value, np.ndarray):
        return _toml_plain(value.tolist(), where)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return [_toml_plain(v, where) for v in value if v is not None]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, bool | int | float | str | _dt.datetime | _dt.date):
        return value
    raise DataError(f"config {where}: cannot write a {type(value).__name__} to TOML")


def _find(config: Mapping[str, Any], key: str) -> Any:
    """`config[key]`, or `config[section][key]` in the first section that has it."""
    if key in config and not isinstance(config[key], Mapping):
        return config[key]
    for value in config.values():
        if isinstance(value, Mapping) and key in value and not isinstance(value[key], Mapping):
            return value[key]
    return None


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
    return buf.getvalue()


def _as_mapping(obj: Any, what: str) -> Mapping[str, Any]:
    if isinstance(obj, Mapping):
        return obj
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    raise DataError(f"{what}: expected a dict of arrays, got {type(obj).__name__}")


def _finite_array(value: Any, where: str, ndim: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{where}: not an array ({exc})") from exc
    if arr.dtype.kind not in "biuf":
        raise DataError(f"{where}: must be numeric, got dtype {arr.dtype}")
    if ndim is not None and arr.ndim != ndim:
        raise DataError(f"{where}: expected {ndim}-D, got shape {arr.shape}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise DataError(f"{where}: contains NaN or infinite values")
    return arr


def _check_plan(plan: Any) -> dict[str, np.ndarray]:
    m = _as_mapping(plan, "plan")
    for key in ("t_s", "x_mm", "y_mm"):
        if key not in m:
            raise DataError(f"plan: missing {key!r} (needs t_s, x_mm, y_mm)")
    out = {k: _finite_array(v, f"plan.{k}") for k, v in m.items() if _NAME.match(k) and v is not None}
    n = out["t_s"].shape
    if len(n) != 1:
        raise DataError(f"plan.t_s: expected 1-D, got shape {n}")
    for key in ("x_mm", "y_mm"):
        if out[key].shape != n:
            raise DataError(f"plan.{key}: shape {out[key].shape} differs from plan.t_s {n}")
    return out


def _check_samples(samples: Any) -> dict[str, np.ndarray]:
    m = _as_mapping(samples, "samples")
    for key in ("x", "c", "t_host_s"):
        if key not in m:
            raise DataError(f"samples: missing {key!r} (needs x (N,57), c (N,2), t_host_s (N,))")
    x = _finite_array(m["x"], "samples.x", 2)
    n = x.shape[0]
    c = _finite_array(m["c"], "samples.c", 2)
    t = _finite_array(m["t_host_s"], "samples.t_host_s", 1)
    if c.shape != (n, 2):
        raise DataError(f"samples.c: expected shape ({n}, 2), got {c.shape}")
    if t.shape != (n,):
        raise DataError(f"samples.t_host_s: expected shape ({n},), got {t.shape}")
    out = {"x": x, "c": c, "t_host_s": t}
    for key, value in m.items():
        if key in out or value is None:
            continue
        if not _NAME.match(key):
            raise DataError(f"samples: bad array name {key!r}")
        arr = _finite_array(value, f"samples.{key}")
        if arr.ndim == 0 or arr.shape[0] != n:
            raise DataError(f"samples.{key}: expected {n} rows, got shape {arr.shape}")
        out[key] = arr
    if "flags" not in out:
        out["flags"] = np.zeros(n, dtype=np.uint8)
    return out


def _check_path(path: Any) -> dict[str, np.ndarray]:
    m = _as_mapping(path, "path")
    for key in ("t_s", "x_mm", "y_mm"):
        if key not in m:
            raise DataError(f"path: missing {key!r} (needs t_s, x_mm, y_mm)")
    out = {k: _finite_array(m[k], f"path.{k}", 1) for k in ("t_s", "x_mm", "y_mm")}
    if not out["t_s"].shape == out["x_mm"].shape == out["y_mm"].shape:
        raise DataError("path: t_s, x_mm and y_mm differ in length")
    return out


class _Lock:
    """An exclusive `flock` on RUN_DIR/.lock: one writer per run; released when the process dies."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / ".lock"
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(self._fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
                raise ConfigError(f"run directory {directory} is in use by another process") from exc
            raise
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"{os.getpid()}\n".encode())

    def release(self) -> None:
        if self._fd >= 0:
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1


def _check_extent(grid_extent_mm: Any) -> list[float]:
    """The (x0, y0, x1, y1) a saved grid covers, as floats; DataError when it is not one."""
    ext = [float(v) for v in grid_extent_mm]
    if len(ext) != 4 or not all(math.isfinite(v) for v in ext) or ext[2] <= ext[0] or ext[3] <= ext[1]:
        raise DataError(f"grid_extent_mm: expected (x0, y0, x1, y1) with x1 > x0, y1 > y0, got {grid_extent_mm!r}")
    return ext


def _publish_dir(tmp: Path, final: Path, files: Mapping[str, bytes], done: bytes) -> None:
    """`files`, then the `DONE` manifest, written synced into the hidden directory `tmp`, which
    is then renamed to `final` (replacing what is there): a kill leaves `final` whole or absent.
    Raises OSError (the caller removes `tmp`)."""
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for name, data in files.items():
        _fs.write_synced(tmp / name, data)
    _fs.write_synced(tmp / "DONE", done)
    _fs.fsync_dir(tmp)
    if final.exists():
        shutil.rmtree(final)
    os.rename(tmp, final)


class RunStore:
    """The writer of one run directory. Create it with `RunStore.create` or `RunStore.resume`."""

    def __init__(self, path: Path, settings: StoreSettings, lock: _Lock, last_complete_episode: int) -> None:
        self.path = path
        self.settings = settings
        self._lock: _Lock | None = lock
        self._last = last_complete_episode
        self._writers: dict[int, RawWriter] = {}
        self._log_fd = os.open(path / "log.txt", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    # -- opening --------------------------------------------------------------------------------

    @classmethod
    def create(
        cls,
        path: str | Path,
        config: Mapping[str, Any],
        scene: Mapping[str, np.ndarray],
        scene_meta: Mapping[str, Any],
        overwrite: bool = False,
        *,
        settings: StoreSettings | None = None,
        strategy: str | None = None,
        seed: int | None = None,
        scene_name: str | None = None,
    ) -> RunStore:
        """Create a new run directory at `path` and return its store.

        `config` is the effective configuration (a dict of TOML tables; None values are left out,
        TOML has no null); `scene` maps names to arrays (e.g. height_mm, material, features) and
        `scene_meta` is a JSON-able dict (cell_mm, extent_mm, workspace_mm, ...). `strategy`,
        `seed` and `scene_name` are recorded in run.toml's [hapctl_run] table, looked up in
        `config` when not given. An existing run directory is replaced only with `overwrite=True`,
        and never a non-empty directory that is not a run. Raises ConfigError when the place is
        not writable or its disk has less than `settings.min_free_mb` free, before anything is
        written.
        """
        settings = settings or StoreSettings()
        target = Path(path).absolute()
        if not isinstance(config, Mapping):
            raise DataError(f"config: expected a dict of tables, got {type(config).__name__}")
        if META_TABLE in config:
            raise DataError(f"config: the table name {META_TABLE!r} is reserved for the run store")
        config_plain = _toml_plain(config, "")
        scene_arrays = cls._check_scene(scene)
        meta_bytes = _json_bytes(dict(scene_meta or {}), "scene_meta")
        parent = target.parent
        try:
            if target.exists() and not target.is_dir():
                raise ConfigError(f"run directory {target} exists and is not a directory")
            existing = target.is_dir() and any(target.iterdir())
            if existing:
                if not (target / "run.toml").is_file():
                    raise ConfigError(f"{target} exists, is not empty and is not a run directory: refusing to use it")
                if not overwrite:
                    raise ConfigError(f"run directory {target} exists (overwrite it, or resume it)")
            anchor = _fs.existing_ancestor(parent)
            _fs.check_writable(anchor, "run directory parent")
            _fs.check_free_space(anchor, settings.min_free_mb, "run directory parent")
        except OSError as exc:
            raise ConfigError(f"run directory {target} is not accessible: {exc.strerror or exc}") from exc
        if existing:
            old_lock = _Lock(target)  # refuse to replace a run that another process writes
            old_lock.release()
            # out of the way in one atomic step, then deleted: a kill meanwhile leaves no half-run
            doomed = parent / f".{target.name}.replaced-{os.getpid()}"
            os.rename(target, doomed)
            _fs.fsync_dir(parent)
            shutil.rmtree(doomed, ignore_errors=True)
        parent.mkdir(parents=True, exist_ok=True)
        for pattern in (f".{target.name}.creating-*", f".{target.name}.replaced-*"):
            for stale in parent.glob(pattern):
                shutil.rmtree(stale, ignore_errors=True)
        tmp = parent / f".{target.name}.creating-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        lock = _Lock(tmp)
        try:
            from hapctl import __version__

            (tmp / "scene").mkdir()
            (tmp / "raw").mkdir()
            (tmp / "episodes").mkdir()
            for name, arr in scene_arrays.items():
                _fs.write_synced(tmp / "scene" / f"{name}.npy", _npy_bytes(arr))
            _fs.write_synced(tmp / "scene" / "meta.json", meta_bytes)
            _fs.write_synced(tmp / "metrics.jsonl", b"")
            _fs.write_synced(tmp / "log.txt", f"{_now_utc()} created run (hapctl {__version__})\n".encode())
            meta: dict[str, Any] = {
                "format_version": FORMAT_VERSION,
                "hapctl_version": __version__,
                "created_utc": _now_utc(),
            }
            for key, value in (
                ("strategy", strategy if strategy is not None else _find(config_plain, "strategy")),
                ("seed", seed if seed is not None else _find(config_plain, "seed")),
                ("scene", scene_name if scene_name is not None else _find(config_plain, "scene")),
            ):
                if value is not None:
                    meta[key] = value
            import tomli_w

            text = tomli_w.dumps({META_TABLE: meta, **config_plain})
            for sub in ("scene", "raw", "episodes"):
                _fs.fsync_dir(tmp / sub)
            _fs.write_synced(tmp / "run.toml", text.encode())
            _fs.fsync_dir(tmp)
            if target.is_dir():
                target.rmdir()  # an empty directory: replaced by the rename below
            os.rename(tmp, target)
            _fs.fsync_dir(parent)
        except BaseException:
            lock.release()
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        lock.path = target / ".lock"
        return cls(target, settings, lock, -1)

    @staticmethod
    def _check_scene(scene: Mapping[str, Any] | None) -> dict[str, np.ndarray]:
        out = {}
        for name, value in dict(scene or {}).items():
            if not isinstance(name, str) or not _NAME.match(name):
                raise DataError(f"scene: bad array name {name!r} (letters, digits, _)")
            arr = np.asarray(value)
            if arr.dtype.kind not in "biuf":
                raise DataError(f"scene.{name}: must be a numeric or boolean array, got dtype {arr.dtype}")
            out[name] = arr
        return out

    @classmethod
    def resume(cls, path: str | Path, *, settings: StoreSettings | None = None) -> tuple[RunStore, int]:
        """Reopen a run for writing; return `(store, last_complete_episode)` (-1 when none).

        Repairs what a crash can leave: removes half-written episode directories, renames the raw
        file of every episode after the last complete one to `episode_NNN.partial.mcap` (kept for
        inspection; the episode is run again), rewrites metrics.jsonl from the complete episodes,
        and moves a summary.json aside (summary.previous.json): the run is open again."""
        from hapctl.runs.load import complete_episodes

        settings = settings or StoreSettings()
        target = Path(path).absolute()
        try:
            if not (target / "run.toml").is_file():
                raise ConfigError(f"cannot resume {target}: not a run directory (no run.toml)")
            _fs.check_writable(target, "run directory")
            _fs.check_free_space(target, settings.min_free_mb, "run directory")
        except OSError as exc:
            raise ConfigError(f"run directory {target} is not accessible: {exc.strerror or exc}") from exc
        lock = _Lock(target)
        try:
            episodes_dir = target / "episodes"
            episodes_dir.mkdir(exist_ok=True)
            (target / "raw").mkdir(exist_ok=True)
            complete, _ = complete_episodes(episodes_dir)
            last = len(complete) - 1
            removed = []
            for entry in sorted(episodes_dir.iterdir()):
                if entry.name.isdigit() and int(entry.name) <= last:
                    continue
                if entry.is_dir():
                    shutil.rmtree(entry)
                else:
                    entry.unlink()
                removed.append(entry.name)
            _fs.fsync_dir(episodes_dir)
            renamed = []
            for raw in sorted((target / "raw").glob("episode_*.mcap")):
                m = re.fullmatch(r"episode_(\d+)\.mcap", raw.name)
                if m is None or int(m.group(1)) <= last:
                    continue
                n = 0
                while True:
                    dest = raw.with_name(f"episode_{m.group(1)}.partial{'' if n == 0 else f'.{n}'}.mcap")
                    if not dest.exists():
                        break
                    n += 1
                os.rename(raw, dest)
                renamed.append(dest.name)
            _fs.fsync_dir(target / "raw")
            lines = b"".join(
                (json.dumps(plain(ep_metrics, "metrics"), allow_nan=False) + "\n").encode()
                for ep_metrics in (json.loads((d / "metrics.json").read_text()) for d in complete)
            )
            jsonl = target / "metrics.jsonl"
            if not jsonl.is_file() or jsonl.read_bytes() != lines:
                _fs.write_atomic(jsonl, lines)
            for stale in target.glob(".*.tmp"):  # a write_atomic that was killed
                stale.unlink()
            if (target / "summary.json").exists():
                os.replace(target / "summary.json", target / "summary.previous.json")
                _fs.fsync_dir(target)
        except BaseException:
            lock.release()
            raise
        store = cls(target, settings, lock, last)
        note = f"resumed after episode {last}" if last >= 0 else "resumed with no complete episode"
        if removed:
            note += f"; discarded half-written {', '.join(removed)}"
        if renamed:
            note += f"; kept partial raw data as {', '.join(renamed)}"
        store.log(note)
        return store, last

    # -- writing --------------------------------------------------------------------------------

    @property
    def last_complete_episode(self) -> int:
        """The last episode saved complete (-1 when none): the loop continues with the next one."""
        return self._last

    def check_free_space(self) -> float:
        """Free MB on the run's disk; ConfigError below `settings.min_free_mb`."""
        return _fs.check_free_space(self.path, self.settings.min_free_mb, "run directory")

    def _open(self) -> None:
        if self._lock is None:
            raise DataError(f"run store {self.path} is closed")

    def raw_writer(self, episode: int) -> RawWriter:
        """Open raw/episode_NNN.mcap for the raw streams of `episode` (the next one to run)."""
        self._open()
        k = int(episode)
        if k <= self._last:
            raise DataError(f"episode {k} is complete already (last complete: {self._last})")
        if k in self._writers and not self._writers[k].closed:
            raise DataError(f"the raw writer of episode {k} is open already")
        writer = RawWriter(
            self.path / "raw" / raw_name(k),
            flush_interval_s=self.settings.flush_interval_s,
            fsync_interval_s=self.settings.fsync_interval_s,
            frame_interval_s=self.settings.frame_interval_s,
            metadata={"episode": str(k), "run": self.path.name},
        )
        _fs.fsync_dir(self.path / "raw")
        self._writers[k] = writer
        return writer

    def save_episode(
        self,
        k: int,
        *,
        plan: Mapping[str, Any],
        target: np.ndarray | None,
        entropy: np.ndarray | None,
        samples: Mapping[str, Any],
        checkpoint: bytes | None,
        alignment: Mapping[str, Any],
        metrics: Mapping[str, Any],
        path: Mapping[str, Any] | None = None,
        grid_extent_mm: tuple[float, float, float, float] | None = None,
    ) -> Path:
        """Save the artifacts of completed episode `k` (must be `last_complete_episode + 1`).

        plan: t_s, x_mm, y_mm (+ any other equal-length arrays: vx, vy, ...), the planned path.
        target: the density this episode's plan aimed at; entropy: the model's entropy map after
        this episode (both 2-D grids, rows = y, row 0 at the bottom; None when there is none).
        samples: x (N,57), c (N,2), t_host_s (N,), flags (N,) (+ optional N-row arrays).
        checkpoint: the model's checkpoint bytes. alignment, metrics: JSON-able dicts.
        path: the executed path (t_s, x_mm, y_mm), if the loop has it. grid_extent_mm: the
        (x0, y0, x1, y1) the grids cover, default the scene's extent.
        Written to a hidden temporary directory with a DONE manifest last, then renamed to
        episodes/NNN; the line in metrics.jsonl is appended after. Returns the episode directory.
        """
        self._open()
        k = int(k)
        if k != self._last + 1:
            raise DataError(f"episode {k}: the next episode to save is {self._last + 1}")
        files: dict[str, bytes] = {"plan.npz": _npz_bytes(_check_plan(plan))}
        shape = None
        for name, grid in (("target", target), ("entropy", entropy)):
            if grid is None:
                continue
            arr = _finite_array(grid, name, 2)
            if shape is not None and arr.shape != shape:
                raise DataError(f"{name}: shape {arr.shape} differs from target {shape}")
            shape = arr.shape
            files[f"{name}.npy"] = _npy_bytes(arr)
        files["samples.npz"] = _npz_bytes(_check_samples(samples))
        if checkpoint is not None:
            if not isinstance(checkpoint, bytes | bytearray | memoryview):
                raise DataError(f"checkpoint: expected bytes, got {type(checkpoint).__name__}")
            files["model.pt"] = bytes(checkpoint)
        if path is not None:
            files["path.npz"] = _npz_bytes(_check_path(path))
        files["alignment.json"] = _json_bytes(dict(alignment or {}), "alignment")
        if not isinstance(metrics, Mapping):
            raise DataError(f"metrics: expected a dict, got {type(metrics).__name__}")
        m = {"episode": k, **plain(dict(metrics), "metrics")}
        if m["episode"] != k:
            raise DataError(f"metrics.episode is {m['episode']!r}, saving episode {k}")
        files["metrics.json"] = _json_bytes(m, "metrics")
        done: dict[str, Any] = {"episode": k, "saved_utc": _now_utc(), "files": {n: len(b) for n, b in files.items()}}
        if grid_extent_mm is not None:
            done["grid_extent_mm"] = _check_extent(grid_extent_mm)
        writer = self._writers.get(k)
        if writer is not None and not writer.closed:
            writer.sync()  # the raw data of a complete episode is durable before it is complete
        episodes = self.path / "episodes"
        final = episodes / episode_name(k)
        tmp = episodes / f".tmp-{episode_name(k)}-{os.getpid()}"
        try:  # an existing `final` was left by a crash before resume: never a complete episode
            _publish_dir(tmp, final, files, _json_bytes(done, "DONE"))
            _fs.fsync_dir(episodes)
            _fs.append_synced(self.path / "metrics.jsonl", (json.dumps(m, allow_nan=False) + "\n").encode())
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise StoreWriteError(exc.errno, f"saving episode {k} in {self.path}: {exc.strerror or exc}") from exc
        self._last = k
        self.log(f"episode {k} saved ({sum(len(b) for b in files.values()) / 1e6:.2f} MB)")
        return final

    def save_consolidated(
        self,
        *,
        checkpoint: bytes,
        entropy: np.ndarray | None,
        metrics: Mapping[str, Any],
        grid_extent_mm: tuple[float, float, float, float] | None = None,
    ) -> Path:
        """Save the model consolidated after the last episode (`[loop] consolidate_max_steps`)
        in `consolidated/`, the files of an episode without its plan and samples: model.pt
        (weights only), entropy.npy, metrics.json, DONE last (written in a hidden temporary
        directory, then renamed: a kill leaves it whole or absent). Replaces an earlier one.
        Returns the directory."""
        self._open()
        if self._last < 0:
            raise DataError("consolidated: there is no complete episode to consolidate")
        if not isinstance(checkpoint, bytes | bytearray | memoryview):
            raise DataError(f"checkpoint: expected bytes, got {type(checkpoint).__name__}")
        if not isinstance(metrics, Mapping):
            raise DataError(f"metrics: expected a dict, got {type(metrics).__name__}")
        files: dict[str, bytes] = {"model.pt": bytes(checkpoint)}
        if entropy is not None:
            files["entropy.npy"] = _npy_bytes(_finite_array(entropy, "entropy", 2))
        files["metrics.json"] = _json_bytes(plain(dict(metrics), "metrics"), "metrics")
        done: dict[str, Any] = {"after_episode": self._last, "saved_utc": _now_utc(),
                                "files": {n: len(b) for n, b in files.items()}}
        if grid_extent_mm is not None:
            done["grid_extent_mm"] = _check_extent(grid_extent_mm)
        final = self.path / CONSOLIDATED
        tmp = self.path / f".tmp-{CONSOLIDATED}-{os.getpid()}"
        try:
            _publish_dir(tmp, final, files, _json_bytes(done, "DONE"))
            _fs.fsync_dir(self.path)
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise StoreWriteError(exc.errno, f"saving the consolidated model in {self.path}: {exc.strerror or exc}") from exc
        self.log(f"consolidated model saved after episode {self._last}")
        return final

    def log(self, msg: str) -> None:
        """Append a line to log.txt (UTC time stamp first)."""
        self._open()
        line = f"{_now_utc()} {msg}".rstrip("\n").replace("\n", "\n    ") + "\n"
        try:
            os.write(self._log_fd, line.encode())
        except OSError as exc:
            raise StoreWriteError(exc.errno, f"writing {self.path / 'log.txt'}: {exc.strerror}") from exc

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        """Write summary.json (atomically): the run is complete."""
        self._open()
        for writer in self._writers.values():
            writer.sync() if not writer.closed else None
        dest = self.path / "summary.json"
        try:
            _fs.write_atomic(dest, _json_bytes(dict(summary), "summary"))
        except OSError as exc:
            raise StoreWriteError(exc.errno, f"writing {dest}: {exc.strerror}") from exc
        self.log("summary written: run complete")
        return dest

    def run(self):  # -> hapctl.runs.load.Run
        """The run as `hapctl.runs.load` sees it now."""
        from hapctl.runs.load import load

        return load(self.path)

    def close(self) -> None:
        """Close every raw writer, the log and the lock (idempotent)."""
        if self._lock is None:
            return
        errors: list[BaseException] = []
        for writer in self._writers.values():
            try:
                writer.close()
            except OSError as exc:
                errors.append(exc)
        with contextlib.suppress(OSError):
            os.fsync(self._log_fd)
        os.close(self._log_fd)
        self._lock.release()
        self._lock = None
        if errors:
            raise errors[0]

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
