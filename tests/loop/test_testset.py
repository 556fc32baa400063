"""The test raster's lanes (hapctl.loop.testset.raster_lanes): known corner points along x and
along y."""

from __future__ import annotations

import numpy as np
import pytest

from hapctl.errors import DataError
from hapctl.loop import testset as ts_mod
from hapctl.loop.references import paired
from hapctl.loop.testset import raster_lanes, sim_testset

WS = (10.0, 20.0, 50.0, 40.0)


def test_lanes_along_x_known_answer() -> None:
    pts = raster_lanes(WS, 9.5, margin_mm=0.5)
    np.testing.assert_allclose(pts, [(10.5, 20.5), (49.5, 20.5), (49.5, 30.0), (10.5, 30.0),
                                     (10.5, 39.5), (49.5, 39.5)])


def test_lanes_along_y_are_the_same_lawnmower_turned() -> None:
    pts = raster_lanes(WS, 9.75, margin_mm=0.5, axis="y")
    # lanes along y, 9.75 mm apart in x from x = 10.5 to 49.5, alternating direction
    np.testing.assert_allclose(pts[:4], [(10.5, 20.5), (10.5, 39.5), (20.25, 39.5), (20.25, 20.5)])
    assert len(pts) == 10 and np.allclose(pts[-2:], [(49.5, 20.5), (49.5, 39.5)])
    seg = np.diff(pts, axis=0)
    assert np.all(seg[::2, 0] == 0.0) and np.all(seg[1::2, 1] == 0.0)  # along y, then a step in x
    assert pts[:, 0].min() >= WS[0] and pts[:, 0].max() <= WS[2]
    assert pts[:, 1].min() >= WS[1] and pts[:, 1].max() <= WS[3]
    with pytest.raises(DataError, match="axis must be"):
        raster_lanes(WS, 4.0, axis="z")


def pass_along(axis: int, n: int, speed: float = 50.0, at: float = 0.0) -> ts_mod.TestSet:
    """A synthetic pass: n windows along one axis at `speed` mm/s (a reading every 10 ms)."""
    c = np.zeros((n, 2))
    c[:, axis] = at + speed * 0.01 * np.arange(n)
    c[:, 1 - axis] = 70.0
    return ts_mod.TestSet(np.zeros((n, 3, 19), np.int16), c, np.zeros(n, bool))


def test_joined_passes_keep_their_own_velocities_and_pair_pass_by_pass() -> None:
    a, b = pass_along(0, 40), pass_along(1, 30, at=10.0)
    joined = ts_mod.TestSet.join([a, b])
    assert len(joined) == 70 and [len(w) for w in joined.passes()] == [40, 30]
    v = joined.velocity()
    np.testing.assert_allclose(v[:40], [(50.0, 0.0)] * 40)
    # the second pass starts at its own velocity, not at the jump from the first pass's end
    np.testing.assert_allclose(v[40:], [(0.0, 50.0)] * 30)
    # the repeat's first pass is one window shorter: the second passes still pair up
    repeat = ts_mod.TestSet.join([pass_along(0, 39), pass_along(1, 30, at=10.0)])
    ia, ib = paired(joined, repeat)
    assert len(ia) == 69 and np.allclose(joined.c[ia], repeat.c[ib])
    with pytest.raises(DataError, match="2 passes, its repeat 1"):
        paired(joined, a)


def test_sim_testset_xy_is_the_x_pass_and_a_y_pass(tmp_path) -> None:
    from sim.scenes import load_scene
    from sim.world import WorldConfig

    scene, world = load_scene("leaf"), WorldConfig()
    args = (scene, world, 0, 24.0, 100.0, 5.0)
    xy = sim_testset(*args, "xy", directory=tmp_path)
    x = sim_testset(*args, "x", directory=tmp_path)
    np.testing.assert_array_equal(xy.counts[: len(x)], x.counts)  # the same, cached, x pass
    v = xy.velocity()
    for k, (w, axis) in enumerate(zip(xy.passes(), (0, 1), strict=True)):
        moving = np.hypot(*v[w].T) > 50.0
        along = np.abs(v[w][moving, axis]) > np.abs(v[w][moving, 1 - axis])
        assert along.mean() > 0.8, (k, along.mean())  # lanes along x, then along y
    assert xy.feature.any() and len(xy) > 1.8 * len(x)
    with pytest.raises(DataError, match="test axes must be"):
        sim_testset(*args, "yx", directory=tmp_path)


def test_the_test_pass_reads_with_its_own_noise_not_the_runs() -> None:
    """A run's World and a test pass's World of the same seed are the same unit. With
    `test_noise = "run"` the pass reads the run's noise stream reading for reading (the runs
    before the setting: the model then knew the test's drift walk); with "own" (the default) its
    noise is independent of the run's."""
    from hapctl.config import ConfigError
    from hapctl.loop.config import LoopConfig
    from hapctl.loop.testset import TEST_NOISE_SEED, noise_stream, stored_noise_stream
    from sim.scenes import load_scene
    from sim.sensor import SkinLoad
    from sim.world import World

    assert LoopConfig().test_noise == "own" and noise_stream("own") == TEST_NOISE_SEED
    assert noise_stream("run") is None
    assert stored_noise_stream({"loop": {}}) is None  # a run stored before the setting
    assert stored_noise_stream({"loop": {"test_noise": "own"}}) == TEST_NOISE_SEED
    with pytest.raises(DataError, match="test noise must be one of own, run"):
        noise_stream("fresh")
    with pytest.raises(ConfigError, match=r"loop\.test_noise: must be one of own, run"):
        LoopConfig(test_noise="fresh")  # type: ignore[arg-type]

    def readings(noise_seed: int | None) -> tuple[np.ndarray, np.ndarray]:
        world = World(load_scene("leaf"), seed=4, noise_seed=noise_seed)
        try:  # out of contact: the baseline, the drift and the noise only
            counts = [world.sensor.sample(SkinLoad.empty(), 0.01 * k)[0] for k in range(1, 2001)]
            return world.sensor.baseline, np.stack(counts).astype(float)
        finally:
            world.close()

    unit, run = readings(None)
    (unit_same, same), (unit_own, own) = readings(noise_stream("run")), readings(noise_stream("own"))
    np.testing.assert_array_equal(unit_same, unit)
    np.testing.assert_array_equal(unit_own, unit)  # the same BioTac unit
    np.testing.assert_array_equal(same, run)
    a, b = np.diff(run, axis=0).ravel(), np.diff(own, axis=0).ravel()  # the noise, its drift removed
    assert np.corrcoef(a, np.diff(same, axis=0).ravel())[0, 1] == pytest.approx(1.0)
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.05
