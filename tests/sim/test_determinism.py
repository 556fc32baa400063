"""Same scene, config and seed: the same streams, bit for bit."""

from __future__ import annotations

import numpy as np

from hapctl.devices import check_tactile_frames
from sim.scenes import load_scene
from sim.world import World, WorldConfig

PATH_X = 60.0 + 0.1 * np.arange(1, 601)
PATH_Y = 60.0 + 0.04 * np.arange(1, 601)


def _run(seed: int, camera: bool) -> tuple[list, list]:
    cfg = WorldConfig(camera=camera, start_mm=(60.0, 60.0))
    with World(load_scene("leaf"), cfg, seed=seed) as w:
        w.run(PATH_X, PATH_Y)
        return w.poll_tactile(), w.poll_frames()


def _same_tactile(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        x.seq == y.seq and x.t_device_s == y.t_device_s and x.force_n == y.force_n and np.array_equal(x.counts, y.counts) and np.array_equal(x.response_counts, y.response_counts)
        for x, y in zip(a, b, strict=True)
    )


def test_same_seed_same_streams_bit_for_bit() -> None:
    t1, f1 = _run(7, camera=True)
    t2, f2 = _run(7, camera=True)
    assert len(t1) == 60 and len(f1) >= 15
    assert _same_tactile(t1, t2)
    assert [f.index for f in f1] == [f.index for f in f2]
    assert all(np.array_equal(a.image, b.image) and a.t_device_s == b.t_device_s and a.t_deliver_s == b.t_deliver_s for a, b in zip(f1, f2, strict=True))
    check_tactile_frames(t1)


def test_other_seed_other_noise_same_physics() -> None:
    t1, _ = _run(7, camera=False)
    t2, _ = _run(8, camera=False)
    assert not _same_tactile(t1, t2)
    assert [x.force_n for x in t1] == [x.force_n for x in t2]  # the physics has no randomness


def test_the_camera_does_not_change_the_tactile_stream() -> None:
    with_cam, _ = _run(7, camera=True)
    without, _ = _run(7, camera=False)
    assert _same_tactile(with_cam, without)
