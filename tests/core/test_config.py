from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from hapctl.config import check, from_mapping, load_toml, to_mapping
from hapctl.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    speed_mm_s: float = 120.0  # carriage speed (mm/s)

    def __post_init__(self) -> None:
        check(self.speed_mm_s > 0, "speed_mm_s", "must be positive")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["plain", "fourier"] = "fourier"
    size: tuple[int, int] = (3, 4)
    inner: Inner = field(default_factory=Inner)


def test_round_trip() -> None:
    cfg = from_mapping(Outer, {"name": "y", "size": [1, 2], "inner": {"speed_mm_s": 5}})
    assert cfg == Outer(name="y", size=(1, 2), inner=Inner(5.0))
    assert from_mapping(Outer, to_mapping(cfg)) == cfg


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"nmae": "y"}, "'nmae'"),
        ({"mode": "cosine"}, "mode: 'cosine' is not one of"),
        ({"size": [1]}, "size: expected 2 values"),
        ({"inner": {"speed_mm_s": "fast"}}, "inner.speed_mm_s: expected a number"),
        ({"inner": {"speed_mm_s": -1}}, "inner.speed_mm_s: must be positive"),  # as the file names it
        ({"inner": {"sped": 1}}, "'inner.sped'"),
    ],
)
def test_bad_fields_are_named(data: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=None) as info:
        from_mapping(Outer, data)
    assert needle in str(info.value)


def test_a_check_is_named_by_its_place_once() -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(Inner, {"speed_mm_s": -1})
    assert str(info.value) == "speed_mm_s: must be positive"
    with pytest.raises(ConfigError) as info:
        from_mapping(Outer, {"inner": {"speed_mm_s": -1}})
    assert str(info.value) == "inner.speed_mm_s: must be positive"
    with pytest.raises(ConfigError) as info:  # a check that names its place itself keeps it
        from_mapping(Dotted, {"gain": -1.0}, "sim.sensor")
    assert str(info.value) == "sensor.gain: must be >= 0"


@dataclass(frozen=True)
class Dotted:
    gain: float = 1.0

    def __post_init__(self) -> None:
        check(self.gain >= 0, "sensor.gain", "must be >= 0")


def test_load_toml_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_toml(bad)
