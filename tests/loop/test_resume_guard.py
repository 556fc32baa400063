"""`--resume` continues a run under the rules it began with: by default with its own settings
and scene, and it refuses others (beyond the budgets and the consolidation) before the store is
touched."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from hapctl.cli import main
from hapctl.errors import ConfigError
from hapctl.loop.run import RunConfig, check_resumable, stored_run_config


def _started_run(out: Path, cfg: RunConfig, scene_name: str = "leaf") -> None:
    """A run directory as `run_sim` creates it, before its first episode."""
    from hapctl.loop.run import scene_record
    from hapctl.runs import RunStore
    from sim.scenes import load_scene

    scene = load_scene(scene_name)
    cfg = _with_workspace(cfg, scene)
    arrays, meta = scene_record(scene)
    RunStore.create(out, cfg.to_mapping(), arrays, meta, strategy=cfg.loop.strategy,
                    seed=cfg.loop.seed, scene_name=scene.name).close()


def _with_workspace(cfg: RunConfig, scene) -> RunConfig:
    return replace(cfg, model=replace(cfg.model, workspace_mm=tuple(float(v) for v in scene.workspace_mm)))


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def started(tmp_path: Path) -> tuple[Path, RunConfig]:
    cfg = RunConfig()
    cfg = replace(cfg, loop=replace(cfg.loop, strategy="random", seed=3, budget_mm=900.0))
    out = tmp_path / "run"
    _started_run(out, cfg)
    return out, cfg


def test_a_resume_without_settings_continues_with_the_runs_own(started, monkeypatch) -> None:
    out, _ = started
    seen: dict = {}

    def fake_run_sim(scene, cfg, out_dir, **kwargs):
        seen.update(scene=scene, cfg=cfg, kwargs=kwargs)
        return {}

    monkeypatch.setattr("hapctl.loop.run.run_sim", fake_run_sim)
    monkeypatch.setattr("hapctl.cli.sim_cmd._print_summary", lambda *a: None)
    code = main(["sim", "run", "--out", str(out), "--resume", "--budget-mm", "1800", "--no-report"])
    assert code == 0 and seen["kwargs"]["resume"] is True
    assert seen["scene"] == "leaf"
    own, _ = stored_run_config(out)
    assert seen["cfg"] == replace(own, loop=replace(own.loop, budget_mm=1800.0))
    assert seen["cfg"].loop.strategy == "random" and seen["cfg"].loop.seed == 3


def test_the_budgets_and_the_consolidation_may_change(started) -> None:
    out, _ = started
    own, _ = stored_run_config(out)
    more = replace(own, loop=replace(own.loop, budget_mm=5000.0, budget_s=300.0,
                                     consolidate_max_steps=4000, consolidate_weighting="online"))
    check_resumable(out, more)  # no error


@pytest.mark.parametrize("args, needle", [
    (["--seed", "4"], "loop.seed 3 -> 4"),
    (["--strategy", "active"], "loop.strategy 'random' -> 'active'"),
    (["--scene", "acrylic_shapes"], "it was run on builtin:leaf"),
])
def test_a_resume_under_other_rules_is_refused_and_touches_nothing(started, args, needle,
                                                                   capsys) -> None:
    out, _ = started
    before = _tree(out)
    code = main(["sim", "run", "--out", str(out), "--resume", "--no-report", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and needle in err[0], err
    assert _tree(out) == before


def test_a_config_file_that_differs_is_named_field_by_field(started, tmp_path, capsys) -> None:
    out, _ = started
    other = tmp_path / "other.toml"
    other.write_text('[loop]\nstrategy = "random"\nseed = 3\nbudget_mm = 900.0\n'
                     "[planner]\nspeed_floor_mm_s = 30.0\n[model]\nlearning_rate = 0.002\n")
    code = main(["sim", "run", "--out", str(out), "--resume", "--config", str(other), "--no-report"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "model.learning_rate 0.001 -> 0.002" in err and "planner.speed_floor_mm_s" in err


def test_a_scene_file_changed_since_the_run_began_is_refused(tmp_path) -> None:
    import yaml

    from sim.scenes import load_scene

    src = tmp_path / "mine.yaml"
    disc = {"shape": "circle", "center_mm": [70, 70], "radius_mm": 10, "height_mm": 1.0}
    src.write_text(yaml.safe_dump({"features": [disc]}))
    out = tmp_path / "run"
    _started_run(out, RunConfig(), str(src))
    cfg, scene = stored_run_config(out)
    assert scene == str(src)
    check_resumable(out, _with_workspace(cfg, load_scene(src)), load_scene(src))  # unchanged: fine
    src.write_text(yaml.safe_dump({"features": [{**disc, "radius_mm": 12}]}))
    with pytest.raises(ConfigError, match="has changed since the run began"):
        check_resumable(out, cfg, load_scene(src))


def test_a_rig_resume_checks_the_tables_a_rig_run_stores(tmp_path) -> None:
    """A rig run's run.toml has a `[rig]` table and no `[sim]`, and its plans end at rest over
    the rig's workspace: `hapctl rig run --resume` (which ignores these) accepts its own
    settings and names any other."""
    from hapctl.runs import RunStore

    cfg = RunConfig()
    stored = replace(cfg, model=replace(cfg.model, workspace_mm=(5.0, 5.0, 140.0, 140.0)),
                     planner=replace(cfg.planner, end_at_rest=True))
    config = {k: v for k, v in stored.to_mapping().items() if k != "sim"}
    config["rig"] = {"gantry_port": "/dev/ttyUSB0", "scene": "leaf"}
    out = tmp_path / "rig-run"
    RunStore.create(out, config, {}, {"name": "leaf", "plant": "rig"}, strategy="active", seed=0,
                    scene_name="leaf").close()
    ignore = ("sim", "rig", "model.workspace_mm")
    caller = replace(cfg, planner=replace(cfg.planner, end_at_rest=True))
    check_resumable(out, replace(caller, sim=replace(caller.sim, physics_hz=2000.0)), ignore=ignore)
    with pytest.raises(ConfigError, match=r"align\.lag_s"):
        check_resumable(out, replace(caller, align=replace(caller.align, lag_s=caller.align.lag_s + 0.1)),
                        ignore=ignore)
    with pytest.raises(ConfigError, match="unknown config table"):
        check_resumable(out, caller)  # without ignoring [rig] it does not read as a sim run


def test_the_same_scene_file_under_another_path_is_the_same_scene(tmp_path) -> None:
    import shutil

    import yaml

    from sim.scenes import load_scene

    src = tmp_path / "mine.yaml"
    src.write_text(yaml.safe_dump({"features": [{"shape": "circle", "center_mm": [70, 70],
                                                 "radius_mm": 10, "height_mm": 1.0}]}))
    out = tmp_path / "run"
    _started_run(out, RunConfig(), str(src))
    moved = tmp_path / "moved" / "mine.yaml"
    moved.parent.mkdir()
    shutil.copy(src, moved)
    cfg = stored_run_config(out)[0]
    check_resumable(out, cfg, load_scene(moved))  # no error
