"""Training samples: layout, flags (gap, CRC, glitch, covariance, extrapolation), bad input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hapctl.align import (
    COVARIANCE,
    CRC,
    EXTRAPOLATED,
    GAP,
    GLITCH,
    AlignConfig,
    Samples,
    estimate_clocks,
    kinsim,
    make_windows,
    range_normaliser,
    smooth,
)
from hapctl.align.kinsim import SimFrame
from hapctl.errors import DataError


@pytest.fixture(scope="module")
def aligned(episode: kinsim.Episode):
    ep = episode
    clocks = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile)
    track = smooth(ep.commands, ep.status, ep.tags, AlignConfig(), clocks)
    return ep, clocks, track


def _frames(n: int, t0: float = 2.0, seq0: int = 100) -> list[SimFrame]:
    """Clean frames: counts = 1000 + 10 * seq on every electrode (no glitches)."""
    return [SimFrame(seq0 + i, t0 + 0.01 * i, t0 + 0.01 * i + 0.001,
                     np.full(19, 1000 + 10 * i, dtype=np.int64)) for i in range(n)]


def test_layout_and_positions(aligned) -> None:
    _, clocks, track = aligned
    norm = range_normaliser(0.0, 4095.0)
    frames = _frames(50)
    s = make_windows(frames, track, clocks, norm)
    assert len(s) == 48 and s.x.shape == (48, 57) and s.c.shape == (48, 2)
    # sample 0 = readings 0, 1, 2 oldest first; its position is at reading 2
    assert np.allclose(s.x[0, :19], 1000 / 4095)
    assert np.allclose(s.x[0, 19:38], 1010 / 4095)
    assert np.allclose(s.x[0, 38:], 1020 / 4095)
    assert s.seq[0] == 102
    t2 = clocks.tactile_to_host(frames[2].t_device_s)
    assert s.t_host_s[0] == pytest.approx(float(t2))
    assert np.allclose(s.c[0], track.position_at(np.array([t2]))[0][0])
    assert s.flags.sum() == 0 and s.usable.all()
    x, c = s.training()
    assert x.shape == (48, 57) and c.shape == (48, 2)
    strided = make_windows(frames, track, clocks, norm, AlignConfig(window_stride=5))
    assert np.array_equal(strided.seq, s.seq[::5])


def test_windows_across_a_gap_are_flagged(aligned) -> None:
    _, clocks, track = aligned
    frames = _frames(40)
    del frames[20:23]  # three frames lost, no CRC said so
    s = make_windows(frames, track, clocks, range_normaliser())
    gap = (s.flags & GAP) != 0
    # windows whose readings straddle the hole: last reading at list index 20 and 21
    assert np.array_equal(np.flatnonzero(gap), [18, 19])
    assert not s.usable[gap].any() and s.usable[~gap].all()
    assert s.flag_counts()["gap"] == 2
    assert Samples.flag_names(int(s.flags[18])) == ["gap"]
    everything = make_windows(frames, track, clocks, range_normaliser(), exclude=0)
    assert everything.usable.all()


def test_a_stalled_device_time_step_is_a_gap(aligned) -> None:
    _, clocks, track = aligned
    frames = _frames(30)
    frames[15:] = [replace(f, t_device_s=f.t_device_s + 0.05) for f in frames[15:]]
    s = make_windows(frames, track, clocks, range_normaliser())
    assert np.array_equal(np.flatnonzero(s.flags & GAP), [13, 14])


def test_crc_drops_are_flagged_as_crc_not_gap(aligned) -> None:
    _, clocks, track = aligned
    frames = _frames(30)
    del frames[10]
    frames[10] = replace(frames[10], crc_dropped=1)
    s = make_windows(frames, track, clocks, range_normaliser())
    assert np.array_equal(np.flatnonzero(s.flags & CRC), [8, 9])
    assert not (s.flags & GAP).any()


def test_glitches_are_flagged(aligned) -> None:
    _, clocks, track = aligned
    frames = _frames(30)
    c = frames[12].counts.copy()
    c[5] += 150
    frames[12] = replace(frames[12], counts=c)
    s = make_windows(frames, track, clocks, range_normaliser())
    # reading 12 is in the windows ending at 12, 13, 14 (sample index = last - 2)
    assert np.array_equal(np.flatnonzero(s.flags & GLITCH), [10, 11, 12])


def test_far_from_data_is_extrapolated_and_uncertain(aligned) -> None:
    ep, clocks, track = aligned
    frames = _frames(20, t0=ep.params.duration_s + 30.0)
    s = make_windows(frames, track, clocks, range_normaliser())
    assert np.all(s.flags & EXTRAPOLATED) and np.all(s.flags & COVARIANCE)
    assert not s.usable.any()


def test_simulated_episode_windows(aligned) -> None:
    ep, clocks, track = aligned
    s = make_windows(ep.tactile, track, clocks, range_normaliser())
    assert len(s) == len(ep.tactile) - 2
    counts = s.flag_counts()
    assert counts["glitch"] > 0 and counts["crc"] > 0
    truth = ep.truth_at(ep.tactile_true_host_s[2:])
    ok = s.usable
    assert np.sqrt(np.mean(np.sum((s.c[ok] - truth[ok]) ** 2, axis=1))) < 0.15


def test_bad_normalisation_and_too_few_frames(aligned) -> None:
    _, clocks, track = aligned
    frames = _frames(10)
    with pytest.raises(DataError, match="outside"):
        make_windows(frames, track, clocks, lambda c: c.astype(float))
    with pytest.raises(DataError, match="shape"):
        make_windows(frames, track, clocks, lambda c: c[:, :5] / 4095)
    with pytest.raises(DataError, match="NaN"):
        make_windows(frames, track, clocks, lambda c: np.full(c.shape, np.nan))
    with pytest.raises(DataError, match="at least 3"):
        make_windows(frames[:2], track, clocks, range_normaliser())
    with pytest.raises(DataError, match="range is empty"):
        range_normaliser(10, 5)
