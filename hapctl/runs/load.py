"""Reading a run directory: `load(path) -> Run`, with episodes' arrays loaded lazily.

`load` opens any state a run can be left in: finished, still being written, or killed at any
moment. Only episodes with a valid DONE manifest, numbered 0, 1, 2, ... without a gap, are
episodes; anything else is listed in `Run.problems` and otherwise ignored.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import DataError
from hapctl.runs.raw import RawFileInfo, read_raw
from hapctl.runs.store import CONSOLIDATED, META_TABLE, episode_name, raw_name


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _valid_episode(d: Path, k: int) -> str | None:
    """None if `d` is a complete episode `k`, else why not."""
    done = _read_json(d / "DONE")
    if not isinstance(done, dict):
        return "no DONE manifest (half-written)"
    if done.get("episode") != k:
        return f"DONE names episode {done.get('episode')!r}"
    for name, size in dict(done.get("files", {})).items():
        f = d / name
        if not f.is_file() or f.stat().st_size != size:
            return f"{name} is missing or has the wrong size"
    return None


def complete_episodes(episodes_dir: Path) -> tuple[list[Path], list[str]]:
    """The directories of the complete episodes 0..K (no gap), and notes on everything else."""
    problems: list[str] = []
    numbered: dict[int, Path] = {}
    if episodes_dir.is_dir():
        for entry in sorted(episodes_dir.iterdir()):
            if entry.is_dir() and entry.name.isdigit():
                numbered[int(entry.name)] = entry
            elif entry.name.startswith(".tmp-"):
                problems.append(f"episodes/{entry.name}: half-written episode (ignored)")
            else:
                problems.append(f"episodes/{entry.name}: not an episode (ignored)")
    complete: list[Path] = []
    k = 0
    while k in numbered:
        why = _valid_episode(numbered[k], k)
        if why is not None:
            problems.append(f"episodes/{numbered[k].name}: {why} (ignored)")
            break
        complete.append(numbered.pop(k))
        k += 1
    for j in sorted(numbered):
        if f"episodes/{numbered[j].name}" not in " ".join(problems):
            problems.append(f"episodes/{numbered[j].name}: follows an incomplete episode (ignored)")
    return complete, problems


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@dataclass
class Episode:
    """One complete episode. Metrics are read at load; arrays when first used."""

    index: int
    path: Path
    metrics: dict[str, Any]
    manifest: dict[str, Any]
    raw_path: Path | None

    def has(self, name: str) -> bool:
        """Whether the episode has artifact `name` (e.g. 'entropy.npy', 'path.npz')."""
        return name in self.manifest.get("files", {})

    @cached_property
    def plan(self) -> dict[str, np.ndarray]:
        """The planned path: t_s, x_mm, y_mm and whatever else the planner gave."""
        return _load_npz(self.path / "plan.npz")

    @cached_property
    def target(self) -> np.ndarray | None:
        """The target density the plan aimed at (rows = y), or None."""
        return np.load(self.path / "target.npy") if self.has("target.npy") else None

    @cached_property
    def entropy(self) -> np.ndarray | None:
        """The model's entropy map after this episode (rows = y), or None."""
        return np.load(self.path / "entropy.npy") if self.has("entropy.npy") else None

    @cached_property
    def samples(self) -> dict[str, np.ndarray]:
        """The aligned samples of this episode: x (N,57), c (N,2), t_host_s (N,), flags (N,)."""
        return _load_npz(self.path / "samples.npz")

    @cached_property
    def executed(self) -> dict[str, np.ndarray] | None:
        """The executed path (t_s, x_mm, y_mm) if the loop saved one, else None."""
        return _load_npz(self.path / "path.npz") if self.has("path.npz") else None

    @cached_property
    def alignment(self) -> dict[str, Any]:
        return json.loads((self.path / "alignment.json").read_text())

    @property
    def checkpoint(self) -> bytes | None:
        """The model checkpoint bytes, or None."""
        return (self.path / "model.pt").read_bytes() if self.has("model.pt") else None

    @property
    def grid_extent_mm(self) -> tuple[float, float, float, float] | None:
        ext = self.manifest.get("grid_extent_mm")
        return None if ext is None else (float(ext[0]), float(ext[1]), float(ext[2]), float(ext[3]))


@dataclass
class Run:
    """A run directory as read by `load`."""

    path: Path
    meta: dict[str, Any]  # run.toml's [hapctl_run] table: format_version, hapctl_version, created_utc, ...
    config: dict[str, Any]  # the effective configuration (run.toml without [hapctl_run])
    scene: dict[str, np.ndarray]
    scene_meta: dict[str, Any]
    episodes: list[Episode]
    summary: dict[str, Any] | None
    problems: list[str] = field(default_factory=list)
    partial_raw: list[Path] = field(default_factory=list)
    consolidated: Episode | None = None
    """The model consolidated after the last episode (`consolidated/`: model.pt, entropy.npy,
    metrics.json, read like an episode's; `index` is the episode it follows), or None."""

    @property
    def complete(self) -> bool:
        """True once the run wrote its summary (it ended, not killed or still going)."""
        return self.summary is not None

    @property
    def last_complete_episode(self) -> int:
        return len(self.episodes) - 1

    @property
    def metrics(self) -> list[dict[str, Any]]:
        """The metrics of every complete episode, in order (episodes/NNN/metrics.json)."""
        return [ep.metrics for ep in self.episodes]

    def raw_file(self, episode: int) -> Path:
        """The MCAP file of `episode`: raw/episode_NNN.mcap, else its latest partial file."""
        p = self.path / "raw" / raw_name(episode)
        if p.is_file():
            return p
        partials = sorted(self.path.glob(f"raw/episode_{episode_name(episode)}.partial*.mcap"), key=lambda q: q.stat().st_mtime)
        if partials:
            return partials[-1]
        raise DataError(f"{self.path}: no raw data for episode {episode}")

    def raw(self, episode: int, topics: Iterable[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
        """The raw streams of `episode` as columns: {topic: {field: array}} (see docs/run-format.md)."""
        return read_raw(self.raw_file(episode), topics)[0]

    def raw_info(self, episode: int) -> RawFileInfo:
        """Whether the episode's raw file was closed or cut off, message counts per topic."""
        return read_raw(self.raw_file(episode), topics=())[1]

    def samples(self) -> dict[str, np.ndarray]:
        """The aligned samples of all complete episodes, concatenated, with an `episode` column."""
        parts = [ep.samples for ep in self.episodes]
        if not parts:
            return {"x": np.zeros((0, 57)), "c": np.zeros((0, 2)), "t_host_s": np.zeros(0), "flags": np.zeros(0, np.uint8), "episode": np.zeros(0, np.int64)}
        keys = set(parts[0]).intersection(*parts[1:])
        out = {k: np.concatenate([p[k] for p in parts]) for k in sorted(keys)}
        out["episode"] = np.concatenate([np.full(len(p["t_host_s"]), ep.index, np.int64) for p, ep in zip(parts, self.episodes, strict=True)])
        return out

    @property
    def log_text(self) -> str:
        try:
            return (self.path / "log.txt").read_text(errors="replace")
        except OSError:
            return ""


def load(path: str | Path) -> Run:
    """Open the run directory `path` in whatever state it is (see the module docstring)."""
    root = Path(path)
    toml_path = root / "run.toml"
    if not root.is_dir():
        raise DataError(f"run directory not found: {root}")
    if not toml_path.is_file():
        raise DataError(f"{root} is not a run directory (no run.toml)")
    try:
        data = tomllib.loads(toml_path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise DataError(f"{toml_path}: unreadable: {exc}") from exc
    meta = data.pop(META_TABLE, {})
    if not isinstance(meta, dict):
        raise DataError(f"{toml_path}: [{META_TABLE}] is not a table")
    scene: dict[str, np.ndarray] = {}
    scene_dir = root / "scene"
    if scene_dir.is_dir():
        for f in sorted(scene_dir.glob("*.npy")):
            scene[f.stem] = np.load(f, allow_pickle=False)
    scene_meta = _read_json(scene_dir / "meta.json") or {}
    dirs, problems = complete_episodes(root / "episodes")
    episodes = []
    for k, d in enumerate(dirs):
        raw = root / "raw" / raw_name(k)
        episodes.append(
            Episode(
                index=k,
                path=d,
                metrics=_read_json(d / "metrics.json") or {"episode": k},
                manifest=_read_json(d / "DONE") or {},
                raw_path=raw if raw.is_file() else None,
            )
        )
    partial = sorted(root.glob("raw/*.partial*.mcap"))
    for f in sorted(root.glob("raw/episode_*.mcap")):
        m = re.fullmatch(r"episode_(\d+)\.mcap", f.name)
        if m and int(m.group(1)) >= len(episodes):
            partial.append(f)  # the episode in progress (or killed): raw data without an episode
    summary = _read_json(root / "summary.json")
    if (root / "summary.json").exists() and not isinstance(summary, dict):
        problems.append("summary.json is unreadable (ignored)")
        summary = None
    consolidated = None
    cdir = root / CONSOLIDATED
    if cdir.is_dir():
        done = _read_json(cdir / "DONE")
        after = done.get("after_episode") if isinstance(done, dict) else None
        if after is None:
            problems.append(f"{CONSOLIDATED}/ has no readable DONE (ignored)")
        elif after != len(episodes) - 1:
            problems.append(f"{CONSOLIDATED}/ follows episode {after}, not the last, "
                            f"{len(episodes) - 1} (ignored)")
        else:
            consolidated = Episode(index=int(after), path=cdir,
                                   metrics=_read_json(cdir / "metrics.json") or {},
                                   manifest=done, raw_path=None)
    return Run(
        path=root,
        meta=meta,
        config=data,
        scene=scene,
        scene_meta=scene_meta if isinstance(scene_meta, dict) else {},
        episodes=episodes,
        summary=summary,
        problems=problems,
        partial_raw=partial,
        consolidated=consolidated,
    )
