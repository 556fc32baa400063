"""A whole run: configuration, the plant, the store, the explorer, the summary.

`RunConfig` is the effective configuration of a run, one table per part; `load_run_config`
reads it from TOML (every field checked by name). `run_sim` runs a strategy on the lockstep
simulator; `run_on_rig` on rig drivers (physical gantry or `hapctl sim serve`).
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.config import from_mapping, load_toml, to_mapping
from hapctl.errors import ConfigError, DataError
from hapctl.loop.config import SPREAD, LoopConfig
from hapctl.loop.progress import Progress


def _default_model() -> Any:
    """The CVAE with the velocity in its condition: a BioTac's readings depend on the direction
    it slides in as much as on where it is (docs/science.md: a model trained on lanes run in
    one direction predicts lanes run the other way worse than the data's own mean)."""
    from hapctl.model.config import ModelConfig

    return ModelConfig(motion_condition=True)


def _default_align() -> Any:
    """The alignment the loop uses: status reports and camera tags, not the jog commands.

    GRBL does not execute streamed jog segments on the plan's schedule (it slows at junctions
    and to keep a stop within its 15-block lookahead): on a 30 s ergodic plan the simulated
    controller was 7 mm rms from the commanded targets at the best single delay, so commands
    at their due times would pull the estimate off (measured: 2-9 mm rms at the sample times,
    against 0.1 mm without them). The status lag is GRBL's on a 115200-baud link: a ~70-byte
    report takes 6 ms on the wire, plus the USB-serial adapter's few ms and the poll phase.

    The BioTac link's least delay (end of a scan to the host's receipt) cannot be seen in the
    receive times: the clock fit finds the lower envelope of the delays, and would place every
    sample that much late (4 ms at 70 mm/s is 0.3 mm of label error). Its nominal value is the
    bridge's: a 56-byte frame takes 0.6 ms at 1 Mbaud, and a USB-serial adapter holds it for a few
    ms more (an FTDI chip's latency timer set to 1-2 ms, a CP210x's ~2 ms). Measure it on a new
    rig like the status lag."""
    from hapctl.align.config import AlignConfig

    return AlignConfig(use_commands=False, status_lag_s=0.015, tactile_min_delay_s=0.004)


def _default_world() -> Any:
    from sim.world import WorldConfig

    return WorldConfig()


def _default_planner() -> Any:
    """Episodes end at rest: GRBL stops at the end of its queue anyway, and the next plan
    starts from rest where the gantry stopped, on every plant alike.

    The loop keeps the lawnmower initial guess and one start (the planner's own default chooses
    the guess from the target's shape: docs/planning.md). On the demo's run (leaf, seed 0, 10 m) the tour
    guess planned paths at 38 mm/s against 59, took 242 s against 170 and 4-6.5 s per solve
    against 2.5-3.3, for the same test MSE at equal path (0.469 against 0.461 x 1e-4; final
    salience AUC 0.990 against 0.881). At equal time, and in contact time per millimetre, it
    costs a third more, so the loop keeps the settings results/paper-comparison was run with,
    iteration budget and measure sampling included (the planner's own defaults moved to 150
    iterations, 2 points per interval and 4 L-BFGS pairs for the family benchmark of issue 14,
    not measured in the loop).

    The loop plans with two settings of its own (docs/science.md §12), each measured on
    acrylic_shapes, leaf and leather_triangles, seeds 1-3, at 12 m and at 205 s:
    - a speed floor of 60 mm/s, the speed the entropy maps are evaluated at
      (`speed_floor_mm_s`), so the plan comes back to the target's mass instead of crawling
      over it;
    - the KL measure at the scale of one electrode's receptive field in the sensor model
      (`kl_sigma_mm` = 2.5 mm, the 2.5 mm of sim/sensor.py, on a grid of 50 x 50, the entropy
      map's cells) instead of 5 mm on 25 x 25, so the plan fills the gaps between its lanes.
    Together they lowered active's feature-cell MSE on all 18 runs (by 1-16 %, median 7 %)."""
    from opt.planner import PlannerConfig

    return PlannerConfig(end_at_rest=True, init="lawnmower", starts=1, max_iter=70,
                         points_per_interval=4, lbfgs_memory=6,
                         speed_floor_mm_s=60.0, kl_sigma_mm=2.5, kl_grid=50)


@dataclass(frozen=True)
class RunConfig:
    """The effective configuration of a run: `[loop]`, `[model]`, `[align]`, `[planner]` and, in
    simulation, `[sim]` (the World's physics, sensor, camera and clocks)."""

    loop: LoopConfig = field(default_factory=LoopConfig)
    model: Any = field(default_factory=_default_model)
    align: Any = field(default_factory=_default_align)
    planner: Any = field(default_factory=_default_planner)
    sim: Any = field(default_factory=_default_world)

    def __post_init__(self) -> None:
        dropout = getattr(self.model, "dropout", None)
        if self.loop.strategy in SPREAD and dropout == 0.0:
            raise ConfigError(f"loop.strategy {self.loop.strategy!r} plans on the spread of the model's "
                              "prediction over dropout masks: it needs [model] dropout > 0")

    def to_mapping(self) -> dict[str, Any]:
        return {name: to_mapping(getattr(self, name)) for name in ("loop", "model", "align",
                                                                   "planner", "sim")}


def run_config_from_mapping(data: dict[str, Any]) -> RunConfig:
    """Build a RunConfig from TOML tables, naming any unknown table or field."""
    from hapctl.align.config import AlignConfig
    from hapctl.model.config import ModelConfig
    from opt.planner import PlannerConfig
    from sim.world import WorldConfig

    kinds = {"loop": LoopConfig, "model": ModelConfig, "align": AlignConfig,
             "planner": PlannerConfig, "sim": WorldConfig}
    unknown = sorted(set(data) - set(kinds))
    if unknown:
        raise ConfigError(f"unknown config table [{unknown[0]}] (known: {', '.join(kinds)})")
    defaults = RunConfig()
    parts: dict[str, Any] = {}
    for name, cls in kinds.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"[{name}] must be a table")
        try:
            parts[name] = from_mapping(cls, _merged(to_mapping(getattr(defaults, name)), table), name)
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:  # the parts' own validation errors
            raise ConfigError(f"[{name}] {exc}") from exc
    return RunConfig(**parts)


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`base` with the values of `over`, tables merged recursively; unknown keys are kept so
    that from_mapping names them."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def load_run_config(path: str | Path | None, **loop_overrides: Any) -> RunConfig:
    """The configuration from a TOML file (or the defaults), with `[loop]` fields overridden."""
    data = load_toml(path) if path is not None else {}
    return with_loop_overrides(run_config_from_mapping(data), **loop_overrides)


def with_loop_overrides(cfg: RunConfig, **loop_overrides: Any) -> RunConfig:
    """`cfg` with the `[loop]` fields given (None leaves a field as it is), validated."""
    overrides = {k: v for k, v in loop_overrides.items() if v is not None}
    if not overrides:
        return cfg
    try:
        return replace(cfg, loop=replace(cfg.loop, **overrides))
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from exc


RESUMABLE = ("loop.budget_mm", "loop.budget_s", "loop.consolidate_max_steps",
             "loop.consolidate_learning_rate", "loop.consolidate_weighting", "loop.consolidate_start")
"""The settings a resumed run may change: its budgets (to extend it) and what happens after
its last episode. Anything else would continue the run under other rules than it began."""


def _leaves(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_leaves(value, f"{name}."))
        else:
            out[name] = value
    return out


def run_settings(run: Any, ignore: tuple[str, ...] = ()) -> tuple[RunConfig, str]:
    """The configuration a loaded run (`hapctl.runs.load`) was created with, without the tables
    in `ignore` (e.g. a rig run's `rig`), and its scene as `load_scene` takes it (a built-in
    name or a scene file; "" when the run does not name it)."""
    cfg = run_config_from_mapping({k: v for k, v in run.config.items() if k not in ignore})
    return cfg, str(run.scene_meta.get("source", "")).removeprefix("builtin:")


def _stored(out_dir: str | Path, ignore: tuple[str, ...]) -> tuple[Any, RunConfig, str]:
    from hapctl.runs import load

    try:
        run = load(out_dir)
    except DataError as exc:
        raise ConfigError(f"cannot resume {out_dir}: {exc}") from exc
    try:
        return (run, *run_settings(run, ignore))
    except ConfigError as exc:
        raise ConfigError(f"cannot resume {out_dir}: its run.toml no longer reads: {exc}") from exc


def stored_run_config(out_dir: str | Path, ignore: tuple[str, ...] = ()) -> tuple[RunConfig, str]:
    """`run_settings` of the run in `out_dir`: what `--resume` continues when it is given no
    other settings (ConfigError when the run cannot be read)."""
    return _stored(out_dir, ignore)[1:]


def check_resumable(out_dir: str | Path, cfg: RunConfig, scene: Any = None,
                    ignore: tuple[str, ...] = ()) -> None:
    """Refuse (ConfigError naming the differences) to resume the run in `out_dir` with other
    settings than it was created with, beyond `RESUMABLE` and the tables or fields in `ignore`
    (a rig run's `sim` and `rig`), or, with `scene`, on another scene: other cells (heights,
    materials; the same cells under another path are the same scene)."""
    run, stored, _ = _stored(out_dir, ignore)
    was, now = _leaves(stored.to_mapping()), _leaves(cfg.to_mapping())

    def kept(key: str) -> bool:
        return key not in RESUMABLE and not any(key == i or key.startswith(f"{i}.") for i in ignore)

    changed = [k for k in sorted(set(was) | set(now)) if was.get(k) != now.get(k) and kept(k)]
    if changed:
        shown = "; ".join(f"{k} {was.get(k)!r} -> {now.get(k)!r}" for k in changed[:4])
        more = f" and {len(changed) - 4} more" if len(changed) > 4 else ""
        raise ConfigError(f"cannot resume {out_dir} with other settings than it was run with: "
                          f"{shown}{more} (resume with the run's own settings; "
                          "only the budgets and the consolidation may change)")
    if scene is not None:
        source = str(run.scene_meta.get("source", ""))
        same = all(k in run.scene and np.array_equal(run.scene[k], v)
                   for k, v in (("height_mm", scene.height_mm), ("material", scene.material)))
        if not same and source != str(scene.source):
            raise ConfigError(f"cannot resume {out_dir} on scene {scene.source}: it was run on "
                              f"{source or 'another scene'} (resume without --scene to continue on it)")
        if not same:
            raise ConfigError(f"cannot resume {out_dir}: its scene {source} has changed since "
                              "the run began")


def scene_record(scene: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """What a simulated run stores of its scene (`RunStore.create`'s `scene`, `scene_meta`):
    the cells' heights, materials and features, and the scene's name, grid and source."""
    arrays = {"height_mm": scene.height_mm, "material": scene.material,
              "features": scene.feature_map().salient(0.0)}
    meta = {"name": scene.name, "cell_mm": scene.cell_mm, "origin_mm": list(scene.origin_mm),
            "token_mm": list(scene.token_mm),
            "workspace_mm": [float(v) for v in scene.workspace_mm], "source": str(scene.source)}
    return arrays, meta


def _limits(workspace: tuple[float, float, float, float], world_or_gantry: Any = None,
            loop: LoopConfig | None = None) -> Any:
    """The plans' limits: the gantry's (the slower axis), or `[loop] vmax_mm_s`, `amax_mm_s2`
    where they are set, which may not exceed the gantry's."""
    from opt.limits import Limits

    vmax, amax = 120.0, 500.0
    if world_or_gantry is not None:
        lim = world_or_gantry.limits
        vmax, amax = min(lim.vmax_mm_s), min(lim.amax_mm_s2)
    if loop is not None:
        for name, value, cap in (("vmax_mm_s", loop.vmax_mm_s, vmax),
                                 ("amax_mm_s2", loop.amax_mm_s2, amax)):
            if value > cap * (1 + 1e-9):
                raise ConfigError(f"loop.{name}: {value:g} is above the gantry's {cap:g}")
        vmax = loop.vmax_mm_s or vmax
        amax = loop.amax_mm_s2 or amax
    return Limits(vmax_mm_s=vmax, amax_mm_s2=amax, workspace_mm=workspace)


def _restore(explorer: Any, store_run: Any, last: int) -> int:
    """Put the trainer, tare, clocks, history and budget back to the end of episode `last`."""
    import torch

    from hapctl.align import ClockEstimates
    from hapctl.loop.tare import Tare

    ep = store_run.episodes[last]
    state = torch.load(io.BytesIO(ep.checkpoint), map_location="cpu", weights_only=True)
    explorer.parts.trainer.load_state_dict(state, where=f"episode {last} checkpoint")
    for e in store_run.episodes[: last + 1]:
        s = e.samples
        if len(s["c"]):
            usable = s["usable"] if "usable" in s else (s["flags"] == 0)
            if np.any(usable):
                c = s["c"]
                if explorer.motion:
                    if "v" not in s:
                        raise DataError(f"episode {e.metrics.get('episode')} has no sample "
                                        "velocities: it was run without [model] motion_condition")
                    c = np.column_stack([c, s["v"]])
                explorer.parts.trainer.add(s["x"][usable], c[usable])
        explorer.history.append((e.plan["t_s"], e.plan["x_mm"], e.plan["y_mm"]))
    align = ep.alignment
    explorer.tare = Tare.from_mapping(align["tare"])
    explorer.clocks = ClockEstimates.from_dict(align["clocks"])
    m = ep.metrics
    explorer.spent_mm = float(m["cum_path_mm"])
    explorer.idle_s = float(m.get("idle_s", 0.0))
    explorer.collect_s = float(sum(e.metrics.get("duration_s", 0.0) for e in store_run.episodes[: last + 1]))
    return last + 1


def run_sim(scene_spec: str | Path, cfg: RunConfig, out_dir: str | Path, *, resume: bool = False,
            overwrite: bool = False, quiet: bool = False) -> dict[str, Any]:
    """Run `cfg.loop.strategy` on the lockstep simulator over `scene_spec`; returns the summary."""
    from hapctl.loop.engine import Components, Explorer, grid_axes, summary_of
    from hapctl.loop.plants import SimPlant
    from hapctl.loop.testset import noise_stream, sim_testset
    from hapctl.model.train import OnlineTrainer
    from hapctl.runs import RunStore
    from sim.scenes import load_scene

    wall0 = time.perf_counter()
    lc = cfg.loop
    if getattr(cfg.sim, "camera", False):
        raise ConfigError("[sim] camera = true: lockstep runs take the camera's tag poses, not "
                          "rendered frames (run the frames through the tracker with `hapctl sim "
                          "serve` and `hapctl rig run`); remove the setting")
    scene = _load_scene(load_scene, scene_spec)
    workspace = tuple(float(v) for v in scene.workspace_mm)
    cfg = replace(cfg, model=replace(cfg.model, workspace_mm=workspace))
    fmap = scene.feature_map()
    if resume:
        check_resumable(out_dir, cfg, scene)  # before the store is reopened (and repaired)
        store, last = RunStore.resume(out_dir)
    else:
        scene_arrays, scene_meta = scene_record(scene)
        store = RunStore.create(out_dir, cfg.to_mapping(), scene_arrays, scene_meta,
                                overwrite=overwrite, strategy=lc.strategy, seed=lc.seed,
                                scene_name=scene.name)
        last = -1
    plant = SimPlant.create(scene, cfg.sim, seed=lc.seed)
    progress = Progress(quiet=quiet)
    progress.state.strategy = lc.strategy
    progress.state.budget_mm = lc.budget_mm
    explorer = None
    try:
        progress.update(phase="test set")
        testset = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s,
                              lc.feature_radius_mm, lc.test_axes,
                              noise_seed=noise_stream(lc.test_noise))
        xs, ys = grid_axes(workspace, lc.entropy_cells)  # type: ignore[arg-type]
        gx, gy = np.meshgrid(xs, ys)
        features = fmap.sample(gx, gy, "salient", radius_mm=lc.feature_radius_mm)
        limits = _limits(workspace, plant.gantry, lc)  # type: ignore[arg-type]
        trainer = OnlineTrainer(cfg.model, seed=lc.seed)
        parts = Components(trainer, cfg.align, limits, cfg.planner, features, testset)
        explorer = Explorer(plant, lc, parts, store, progress)
        start = 0
        if last >= 0:
            start = _restore(explorer, store.run(), last)
            done = explorer.spent_mm >= lc.budget_mm - 1e-6 or explorer.left_s() <= 1e-6
            finished = store.run().summary if done else None
            if finished is not None:
                return dict(finished)
        else:
            done = False
            explorer.calibrate()
        if lc.reference_levels:
            from hapctl.loop.references import cached_reference_levels

            progress.update(phase="reference levels")
            parts.references = cached_reference_levels(scene, cfg.sim, lc.seed, lc, cfg.model,
                                                       explorer.tare, testset)
        with progress:
            # a run killed after its last episode (while consolidating) only consolidates
            results = [] if done else explorer.run(start_episode=start)
            consolidated = explorer.consolidate()
        run = store.run()
        summary = summary_of([dict(e.metrics) for e in run.episodes], time.perf_counter() - wall0,
                             consolidated)
        summary.update({"strategy": lc.strategy, "scene": scene.name, "seed": lc.seed,
                        "budget_mm": lc.budget_mm, "run_dir": str(Path(out_dir)),
                        "episodes_this_session": len(results),
                        "references": (parts.references.to_dict() if parts.references else None)})
        store.write_summary(summary)
        return summary
    finally:
        if explorer is not None:
            explorer.close()
        plant.close()
        store.close()


def _load_scene(loader: Any, spec: str | Path) -> Any:
    try:
        return loader(spec)
    except (ValueError, OSError) as exc:
        raise ConfigError(str(exc)) from exc


def finite_or_none(v: Any) -> Any:
    return v if not (isinstance(v, float) and not math.isfinite(v)) else None
