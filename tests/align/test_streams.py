"""Record validation and the kinematic simulation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from hapctl.align import kinsim
from hapctl.align.streams import (
    command_columns,
    merge_tags,
    status_columns,
    tactile_columns,
    tag_columns,
)
from hapctl.devices import check_tactile_frames, check_tag_observations
from hapctl.errors import DataError


def test_columns_sort_and_drop_exact_duplicates(episode: kinsim.Episode) -> None:
    tags = list(episode.tags[:40])
    mixed = tags[::-1] + tags[:5]
    a, b = tag_columns(tags), tag_columns(mixed)
    assert np.array_equal(a.t_host_s, b.t_host_s) and np.array_equal(a.pos_mm, b.pos_mm)
    assert b.duplicates == 5
    m = merge_tags(tag_columns(tags[:30]), tag_columns(tags[20:]))
    assert len(m) == 40 and m.duplicates == 10
    st = status_columns(episode.status[:30][::-1])
    assert np.all(np.diff(st.t_host_s) > 0)
    cmd = command_columns(episode.commands[:30][::-1])
    assert np.all(np.diff(cmd.t_due_s) > 0)
    tac = tactile_columns(episode.tactile[:30][::-1])
    assert np.all(np.diff(tac.seq) > 0)


def test_conflicts_nan_and_clock_trouble_are_rejected(episode: kinsim.Episode) -> None:
    tags = list(episode.tags[:40])
    with pytest.raises(DataError, match="same frame_index and tag_id"):
        tag_columns([*tags, replace(tags[3], x_mm=tags[3].x_mm + 1)])
    with pytest.raises(DataError, match="frame_index goes back"):
        tag_columns([*tags, replace(tags[-1], frame_index=tags[-1].frame_index + 5,
                                    t_host_s=tags[10].t_host_s + 1e-4)])
    with pytest.raises(DataError, match=r"commands record 2: t_due_s is not finite"):
        cmds = list(episode.commands[:5])
        cmds[2] = replace(cmds[2], t_due_s=math.inf)
        command_columns(cmds)
    with pytest.raises(DataError, match="feed_mm_min is negative"):
        command_columns([replace(episode.commands[0], feed_mm_min=-1.0)])
    with pytest.raises(DataError, match="same t_due_s"):
        command_columns([episode.commands[0], replace(episode.commands[0], x_mm=0.0)])
    frames = list(episode.tactile[:20])
    with pytest.raises(DataError, match="counts has shape"):
        tactile_columns([replace(frames[0], counts=np.zeros(18, dtype=int))])
    with pytest.raises(DataError, match=r"outside 0\.\.4095"):
        tactile_columns([replace(frames[0], counts=np.full(19, 5000))])
    with pytest.raises(DataError, match="same seq"):
        tactile_columns([*frames, replace(frames[4], t_host_s=frames[4].t_host_s + 1e-3)])
    with pytest.raises(DataError, match="seq must be an integer"):
        tactile_columns([replace(frames[0], seq=1.5)])  # type: ignore[arg-type]  # the bad input under test
    with pytest.raises(DataError, match="expected a sequence"):
        tag_columns(3)  # type: ignore[arg-type]  # the bad input under test
    assert len(tag_columns(None)) == 0 and len(status_columns([])) == 0


def test_simulation_is_deterministic_and_satisfies_the_contracts() -> None:
    p = kinsim.KinSimParams(duration_s=5.0)
    a, b = kinsim.simulate(p, seed=5), kinsim.simulate(p, seed=5)
    assert a.commands == b.commands and a.status == b.status and a.tags == b.tags
    assert a.tactile == b.tactile
    assert np.array_equal(a.truth_grid_mm, b.truth_grid_mm)
    c = kinsim.simulate(p, seed=6)
    assert not np.array_equal(a.truth_grid_mm, c.truth_grid_mm)
    check_tactile_frames(a.tactile)
    check_tag_observations(a.tags)
    assert all(x.t_host_s <= y.t_host_s for x, y in zip(a.commands, a.commands[1:],
                                                         strict=False))
    # commands are sent ahead of their segment
    assert all(cm.t_host_s < cm.t_due_s - p.segment_s for cm in a.commands)


def test_planned_path_respects_the_limits(episode: kinsim.Episode) -> None:
    p = episode.params
    g = episode.plan_grid_mm
    v = np.diff(g, axis=0) / 0.001
    acc = np.diff(v, axis=0) / 0.001
    assert np.abs(v).max() <= p.vmax_mm_s * 1.001
    assert np.abs(acc).max() <= p.amax_mm_s2 * 1.05  # finite differences of a 1 ms grid
    assert np.abs(v).max() > 0.95 * p.vmax_mm_s  # the plan does use the speed
    x0, y0, x1, y1 = p.workspace_mm
    assert g[:, 0].min() >= x0 and g[:, 0].max() <= x1
    assert g[:, 1].min() >= y0 and g[:, 1].max() <= y1


def test_simulated_stream_statistics(episode: kinsim.Episode) -> None:
    p = episode.params
    n_cam = p.duration_s * p.camera_rate_hz
    assert 0.9 * n_cam < len(episode.tags) < 0.99 * n_cam  # 5 % dropped
    t = np.array([g.t_host_s for g in episode.tags])
    z = np.array([[g.x_mm, g.y_mm] for g in episode.tags])
    t_exp = t - p.camera_latency_s
    resid = z - episode.truth_at(t_exp)
    assert np.std(resid) == pytest.approx(p.camera_sigma_mm, rel=0.1)
    t_dev = np.array([f.t_device_s for f in episode.tactile])
    true = episode.tactile_device_to_host(t_dev)
    assert np.allclose(true, episode.tactile_true_host_s)
    recv = np.array([f.t_host_s for f in episode.tactile])
    assert np.all(recv - true >= p.tactile_delay_min_s - 1e-12)
