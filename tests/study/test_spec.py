"""What a study runs: its keys, their identities and the options' bad input."""

from __future__ import annotations

import pytest

from hapctl.errors import ConfigError
from hapctl.study import StudySpec, parse_scenes, parse_seeds, parse_vary
from hapctl.study.spec import BUILTIN_SCENES, config_with


def spec(**kw) -> StudySpec:
    base = dict(scenes=("leaf", "tape"), strategies=("active", "random"), seeds=(1, 2, 3),
                budget_mm=3000.0)
    return StudySpec(**{**base, **kw})


def test_every_combination_once_seed_major() -> None:
    s = spec(protocols=("path", "time"), budget_s=50.0)
    keys = s.keys()
    assert len(keys) == 2 * 2 * 3 * 2
    assert len({k.run_id({}) for k in keys}) == len(keys)
    # whole seeds first: an interrupted study has every scene and arm of its first seeds
    assert [k.seed for k in keys] == sorted(k.seed for k in keys)
    time_keys = [k for k in keys if k.protocol == "time"]
    assert all(k.budget == 50.0 and k.loop_overrides()["budget_s"] == 50.0 for k in time_keys)
    assert all(k.loop_overrides()["budget_mm"] >= 1e9 for k in time_keys)  # time ends the run
    path_keys = [k for k in keys if k.protocol == "path"]
    assert all(k.loop_overrides() == {"strategy": k.arm.strategy, "seed": k.seed,
                                      "budget_mm": 3000.0, "budget_s": 0.0} for k in path_keys)


def test_the_run_id_changes_with_what_shapes_the_result() -> None:
    k = spec().keys()[0]
    rid = k.run_id({})
    assert rid == spec().keys()[0].run_id({})  # stable
    assert rid.startswith(f"{k.scene}-{k.arm.name}-path-s{k.seed}-")
    assert spec(budget_mm=3001.0).keys()[0].run_id({}) != rid
    assert k.run_id({"loop": {"latents": 4}}) != rid


def test_a_variant_equal_to_the_default_is_the_base_arm() -> None:
    variants = parse_vary(["model.condition_encoding=plain,fourier"], {})
    assert variants == ((("model.condition_encoding", "plain"),), ())  # fourier is the default
    s = spec(variants=variants)
    names = {a.name for a in s.arms()}
    assert names == {"active", "random", "active[model.condition_encoding=plain]",
                     "random[model.condition_encoding=plain]"}
    plain = next(a for a in s.arms() if a.overrides)
    assert config_with({}, plain.overrides).model.condition_encoding == "plain"
    # the product of two axes
    two = parse_vary(["model.condition_encoding=plain,fourier", "model.motion_condition=false"], {})
    assert len(two) == 2 and all(("model.motion_condition", False) in v for v in two)


@pytest.mark.parametrize(("items", "match"), [
    (["model.condition_encoding"], "expected TABLE.FIELD=V1,V2"),
    (["model.nonsense=1"], "no field 'model.nonsense'"),
    (["loop.seed=1,2"], "with the study's own options"),
    (["model.motion_condition=maybe"], "expected true or false"),
    (["model.condition_encoding=sine"], "condition_encoding"),
])
def test_bad_vary_is_named(items: list[str], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_vary(items, {})


def test_scenes_and_seeds_options(tmp_path) -> None:
    assert parse_scenes("all") == BUILTIN_SCENES
    assert parse_scenes("leaf, tape") == ("leaf", "tape")
    with pytest.raises(ConfigError, match="neither a built-in scene"):
        parse_scenes("leaf,nowhere.yaml")
    assert parse_seeds("3") == (1, 2, 3)
    assert parse_seeds("4,7") == (4, 7)
    for bad, match in (("0", "at least 1"), ("x", "expected a count"), ("1,1", "repeated")):
        with pytest.raises(ConfigError, match=match):
            parse_seeds(bad)


@pytest.mark.parametrize(("kw", "match"), [
    ({"strategies": ("active", "zigzag")}, "unknown strategy 'zigzag'"),
    ({"protocols": ("time",)}, "needs --budget-s"),
    ({"budget_mm": 0.0}, "needs a positive --budget-mm"),
    ({"protocols": ("space",)}, "path, time or both"),
])
def test_bad_specs_are_named(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        spec(**kw)
