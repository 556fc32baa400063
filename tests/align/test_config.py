"""AlignConfig: validated fields, TOML round trip."""

from __future__ import annotations

import pytest

from hapctl.align import AlignConfig
from hapctl.config import from_mapping, to_mapping
from hapctl.errors import ConfigError


def test_round_trip() -> None:
    cfg = from_mapping(AlignConfig, {"lag_s": 0.5, "motion_model": "cv", "window_stride": 2})
    assert cfg.lag_s == 0.5 and cfg.motion_model == "cv"
    assert from_mapping(AlignConfig, to_mapping(cfg)) == cfg


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        ({"lag_s": 0.0}, "lag_s: must be positive"),
        ({"camera_sigma_mm": float("nan")}, "camera_sigma_mm: must be finite"),
        ({"motion_model": "jerk"}, "motion_model: 'jerk' is not one of"),
        ({"tactile_quantile": 0.7}, "tactile_quantile"),
        ({"camera_time": "exposure"}, "camera_time: 'exposure' is not one of"),
        ({"camera_quantile": 1.0}, "camera_quantile: must be in"),
        ({"camera_latency_s": 0.5}, "camera_latency_s: must not exceed max_latency_s"),
        ({"window_stride": 0}, "window_stride"),
        ({"history_s": 0.1}, "history_s: must exceed lag_s"),
        ({"lagg_s": 1.0}, "'lagg_s'"),
    ],
)
def test_bad_fields_are_named(data: dict, needle: str) -> None:
    with pytest.raises(ConfigError, match=needle):
        from_mapping(AlignConfig, data)
