"""What a study runs: scenes x arms (a strategy, optionally with config overrides) x seeds x
protocols, each combination one `RunKey` with a stable identity.

A run's identity (`run_id`) is a readable name plus a digest of everything that shapes its
result: the scene, the strategy, the seed, the protocol and its budget, the overrides and the
base configuration. A study directory keeps each finished run under that name, so a changed
budget or config never reuses an old run, and the same run asked for by two studies in one
directory is computed once.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hapctl.errors import ConfigError

PROTOCOLS = ("path", "time")
BUILTIN_SCENES = ("leather_n", "leather_triangles", "acrylic_shapes", "tape", "leaf", "token_edge")


@dataclass(frozen=True)
class Arm:
    """A strategy, with `[table] field = value` overrides of the base config (an ablation)."""

    strategy: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @property
    def name(self) -> str:
        if not self.overrides:
            return self.strategy
        return f"{self.strategy}[{','.join(f'{k}={_fmt(v)}' for k, v in self.overrides)}]"


@dataclass(frozen=True)
class RunKey:
    scene: str  # a built-in scene's name or a scene file's path, as given
    arm: Arm
    seed: int
    protocol: str  # "path": the same millimetres for every arm; "time": the same seconds
    budget: float  # mm for "path", s for "time"

    @property
    def scene_name(self) -> str:
        return Path(self.scene).stem if self.scene not in BUILTIN_SCENES else self.scene

    def run_id(self, base_config: dict[str, Any]) -> str:
        ident = {"scene": _scene_identity(self.scene), "strategy": self.arm.strategy,
                 "overrides": [[k, v] for k, v in self.arm.overrides], "seed": self.seed,
                 "protocol": self.protocol, "budget": self.budget, "config": base_config}
        digest = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()
        return f"{_slug(self.scene_name)}-{_slug(self.arm.name)}-{self.protocol}-s{self.seed}-{digest[:10]}"

    def loop_overrides(self) -> dict[str, Any]:
        """The `[loop]` fields this run sets: strategy, seed and the protocol's budget."""
        out: dict[str, Any] = {"strategy": self.arm.strategy, "seed": self.seed}
        if self.protocol == "path":
            out.update(budget_mm=self.budget, budget_s=0.0)
        else:  # equal time: the path is not what ends the run
            out.update(budget_mm=1e9, budget_s=self.budget)
        return out


@dataclass(frozen=True)
class StudySpec:
    """Every run of a study. `default_strategy` is the arm the ratios are taken against."""

    scenes: tuple[str, ...]
    strategies: tuple[str, ...]
    seeds: tuple[int, ...]
    budget_mm: float
    protocols: tuple[str, ...] = ("path",)
    budget_s: float | None = None
    variants: tuple[tuple[tuple[str, Any], ...], ...] = ((),)
    base_config: dict[str, Any] = field(default_factory=dict)
    default_strategy: str = "active"

    def __post_init__(self) -> None:
        from hapctl.loop.config import STRATEGIES

        if not self.scenes:
            raise ConfigError("--scenes: no scene given")
        bad = [s for s in self.strategies if s not in STRATEGIES]
        if bad or not self.strategies:
            raise ConfigError(f"--strategies: unknown strategy {bad[0] if bad else '(none)'!r} "
                              f"(known: {', '.join(STRATEGIES)})")
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ConfigError("--seeds: give a count of at least 1 or a list of seeds >= 0")
        if "path" in self.protocols and not self.budget_mm > 0:
            raise ConfigError("--protocol path needs a positive --budget-mm (the millimetres "
                              f"every strategy runs), got {self.budget_mm:g}")
        bad = [p for p in self.protocols if p not in PROTOCOLS]
        if bad or not self.protocols:
            raise ConfigError("--protocol must be path, time or both")
        if "time" in self.protocols and not (self.budget_s is not None and self.budget_s > 0):
            raise ConfigError("--protocol time needs --budget-s (the seconds every strategy runs)")

    def arms(self) -> list[Arm]:
        return [Arm(s, v) for s in self.strategies for v in self.variants]

    def keys(self) -> list[RunKey]:
        """Every run, in the order they are submitted: seed-major, so that an interrupted study
        has whole seeds of every scene and arm rather than all seeds of a few."""
        out = []
        for seed in self.seeds:
            for protocol in self.protocols:
                budget = self.budget_mm if protocol == "path" else float(self.budget_s or 0.0)
                for scene in self.scenes:
                    for arm in self.arms():
                        out.append(RunKey(scene, arm, seed, protocol, budget))
        return out

    @property
    def default_arm(self) -> str:
        return self.default_strategy


def parse_scenes(text: str) -> tuple[str, ...]:
    """`all`, or comma-separated names and scene files (.yaml/.png), checked to exist."""
    items = [s.strip() for s in text.split(",") if s.strip()]
    if items == ["all"]:
        return BUILTIN_SCENES
    for s in items:
        if s not in BUILTIN_SCENES and not Path(s).is_file():
            raise ConfigError(f"--scenes: {s!r} is neither a built-in scene "
                              f"({', '.join(BUILTIN_SCENES)}) nor a scene file")
    if not items:
        raise ConfigError("--scenes: no scene given")
    return tuple(items)


def parse_seeds(text: str) -> tuple[int, ...]:
    """`N` (seeds 1..N) or a comma-separated list of seeds."""
    try:
        values = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ConfigError(f"--seeds: expected a count or a list of integers, got {text!r}") from None
    if "," not in text:
        if not values or values[0] < 1:
            raise ConfigError(f"--seeds: a count must be at least 1, got {text!r}")
        values = list(range(1, values[0] + 1))
    seeds = tuple(values)
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds: a seed is repeated in {text!r}")
    return seeds


def parse_vary(items: list[str], base: dict[str, Any]) -> tuple[tuple[tuple[str, Any], ...], ...]:
    """`--vary TABLE.FIELD=V1,V2` (repeatable: their product) as the arms' override sets.

    A value equal to the base config's is the base arm itself (no override), so an ablation
    and the main comparison share that run."""
    from hapctl.loop.run import run_config_from_mapping

    effective = run_config_from_mapping(base).to_mapping()
    axes: list[list[tuple[str, Any]]] = []
    for item in items:
        name, sep, values = item.partition("=")
        table, dot, fname = name.strip().partition(".")
        if not sep or not dot or not values.strip():
            raise ConfigError(f"--vary {item!r}: expected TABLE.FIELD=V1,V2 (e.g. model.condition_encoding=plain,fourier)")
        if table not in effective or fname not in effective[table]:
            raise ConfigError(f"--vary {item!r}: no field {name.strip()!r} in the run config")
        if table == "loop" and fname in ("strategy", "seed", "budget_mm", "budget_s"):
            raise ConfigError(f"--vary {item!r}: set {fname} with the study's own options")
        default = effective[table][fname]
        axis = []
        for raw in values.split(","):
            value = _parse_value(raw.strip(), default)
            axis.append((f"{table}.{fname}", None if value == default else value))
        axes.append(axis)
    variants: list[tuple[tuple[str, Any], ...]] = [()]
    for axis in axes:
        variants = [(*v, (k, val)) if val is not None else v for v in variants for k, val in axis]
    unique = list(dict.fromkeys(variants))
    # every variant must build a valid config: name the bad value now, not in a worker
    for v in unique:
        config_with(base, v)
    return tuple(unique)


def config_with(base: dict[str, Any], overrides: tuple[tuple[str, Any], ...]) -> Any:
    """The RunConfig of `base` (TOML tables) with the arm's overrides."""
    from hapctl.loop.run import run_config_from_mapping

    data = {t: dict(v) for t, v in base.items()}
    for dotted, value in overrides:
        table, _, fname = dotted.partition(".")
        data.setdefault(table, {})[fname] = value
    return run_config_from_mapping(data)


def _parse_value(raw: str, like: Any) -> Any:
    if isinstance(like, bool):
        if raw.lower() in ("true", "false"):
            return raw.lower() == "true"
        raise ConfigError(f"--vary: expected true or false, got {raw!r}")
    if isinstance(like, int):
        try:
            return int(raw)
        except ValueError:
            raise ConfigError(f"--vary: expected an integer, got {raw!r}") from None
    if isinstance(like, float):
        try:
            return float(raw)
        except ValueError:
            raise ConfigError(f"--vary: expected a number, got {raw!r}") from None
    return raw


def _scene_identity(scene: str) -> str:
    if scene in BUILTIN_SCENES:
        return scene
    return hashlib.sha256(Path(scene).read_bytes()).hexdigest()  # the file's content, not its path


def _fmt(v: Any) -> str:
    return str(v).lower() if isinstance(v, bool) else str(v)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", text).strip("_")
