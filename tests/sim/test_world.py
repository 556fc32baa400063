"""The World: mount statics, riding over features, the token edge, contact models, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.scenes import load_scene
from sim.world import (
    CarriageError,
    MountConfig,
    World,
    WorldConfig,
    WorldConfigError,
    contact_envelope,
)


def _slide(world: World, x0: float, y0: float, x1: float, y1: float, speed_mm_s: float = 60.0) -> None:
    n = max(int(math.hypot(x1 - x0, y1 - y0) / (speed_mm_s * world.dt_s)), 1)
    world.run(np.linspace(x0, x1, n + 1)[1:], np.linspace(y0, y1, n + 1)[1:])


def test_static_force_on_flat_acrylic_is_preload_plus_spring() -> None:
    for depth in (1.0, 2.5):
        mount = MountConfig(press_depth_mm=depth)
        with World(load_scene("token_edge"), WorldConfig(mount=mount, start_mm=(90.0, 90.0)), seed=0) as w:
            for _ in range(50):
                w.step(90.0, 90.0)
            defl = w.mount_deflection_mm()
            expected = mount.preload_n + mount.spring_n_mm * defl
            assert w.contact_force_n() == pytest.approx(expected, rel=0.05)
            assert defl == pytest.approx(depth, abs=0.05)  # rigid contact: the deflection is the press depth
            assert w.contact_force_n() == pytest.approx(mount.preload_n + mount.spring_n_mm * depth, rel=0.05)
            samples = w.poll_tactile()
            assert len(samples) == 5
            assert samples[-1].force_n == pytest.approx(expected, rel=0.05)
            assert abs(w.fingertip_height_mm()) < 0.05


def test_sliding_force_stays_the_spring_force_on_flat() -> None:
    with World(load_scene("token_edge"), WorldConfig(start_mm=(75.0, 100.0)), seed=0) as w:
        _slide(w, 75.0, 100.0, 135.0, 100.0, 120.0)
        f = np.array([s.force_n for s in w.poll_tactile()[3:]])
        spring = 1.25 + 0.39 * 2.0
        assert abs(f.mean() - spring) / spring < 0.02
        assert f.std() < 0.05 * spring


def test_sensor_drops_past_the_token_edge() -> None:
    with World(load_scene("token_edge"), WorldConfig(start_mm=(120.0, 100.0)), seed=0) as w:
        assert w.fingertip_height_mm() == pytest.approx(0.0, abs=0.05)
        heights = []
        for x in np.arange(120.0, 158.0, 0.06):
            w.step(x, 100.0)
            heights.append((x, w.fingertip_height_mm(), w.contact_force_n()))
        h = np.array(heights)
        on = h[h[:, 0] < 137.0]
        assert np.all(np.abs(on[:, 1]) < 0.05) and np.all(on[:, 2] > 1.5)
        off = h[h[:, 0] > 153.0]  # tip wholly past the edge: hanging at the mount's stop
        assert np.all(off[:, 1] == pytest.approx(-2.0, abs=0.02))
        assert np.all(off[:, 2] == 0.0)
        assert w.mount_deflection_mm() == pytest.approx(0.0, abs=0.02)
        # partial contact: the tip rolls over the edge, its height falls steadily in between
        mid = h[(h[:, 0] > 145.5) & (h[:, 1] > -1.95)]
        assert np.all(np.diff(mid[:, 1]) <= 1e-3)
        assert mid[0, 1] > -0.2 and mid[-1, 1] < -1.8
        assert 148.0 < mid[-1, 0] < 152.0  # the hemisphere leaves the corner ~ sqrt(2 R d) past it
        samples = w.poll_tactile()
        assert samples[-1].force_n == 0.0 and samples[-1].material == ""
        assert np.all(samples[-1].response_counts == 0.0)


def test_rides_over_raised_acrylic() -> None:
    scene = load_scene("acrylic_shapes")
    with World(scene, WorldConfig(start_mm=(104.0, 70.0)), seed=0) as w:
        _slide(w, 104.0, 70.0, 104.0, 125.0, 60.0)  # across the 3 mm square (centre 104, 104)
        s = w.poll_tactile()
        y = np.array([x.y_mm for x in s])
        q = np.array([x.deflection_mm for x in s])
        assert q[y < 78].mean() == pytest.approx(2.0, abs=0.05)
        assert q[(y > 100) & (y < 108)].mean() == pytest.approx(5.0, abs=0.1)  # 2 mm + 3 mm
        assert q.max() < 6.0
        force = np.array([x.force_n for x in s])
        assert force[(y > 100) & (y < 108)].mean() == pytest.approx(1.25 + 0.39 * 5.0, rel=0.05)


def test_envelope_matches_the_exact_geometry() -> None:
    """The configuration-space surface against a brute-force resting height of the fingertip."""
    scene = load_scene("acrylic_shapes")
    world_cfg = WorldConfig()
    env, _ = contact_envelope(scene, world_cfg.finger, world_cfg.mount.press_depth_mm)
    xc, yc = scene.cell_centres()
    g = world_cfg.finger
    rng = np.random.default_rng(3)
    for _ in range(40):
        i = int(rng.integers(40, len(yc) - 40))
        j = int(rng.integers(40, len(xc) - 40))
        dx, dy = np.meshgrid(xc - xc[j], yc - yc[i])
        dz = g.lower_surface(dx, dy)
        finite = np.isfinite(dz)
        exact = np.max(scene.height_mm[finite] - dz[finite])
        assert env[i, j] == pytest.approx(exact, abs=1e-9)


@pytest.mark.slow
def test_envelope_contact_agrees_with_direct_capsule_contact() -> None:
    """Two contact models, one exact shortcut and one brute force, over a 3 mm edge."""
    scene = load_scene("acrylic_shapes")
    profiles = {}
    for model in ("envelope", "direct"):
        with World(scene, WorldConfig(contact_model=model, start_mm=(104.0, 76.0)), seed=0) as w:
            ys = np.arange(76.0, 96.0, 0.03)
            z = []
            for y in ys:
                w.step(104.0, y)
                z.append(w.fingertip_height_mm())
            profiles[model] = np.array(z)
    diff = np.abs(profiles["envelope"] - profiles["direct"])
    assert profiles["envelope"].max() > 2.5  # it climbed the square
    assert np.median(diff) < 0.01
    assert diff.max() < 0.1


def test_friction_follows_the_material_under_the_tip() -> None:
    scene = load_scene("leaf")
    with World(scene, WorldConfig(start_mm=(20.0, 110.0)), seed=0) as w:
        _slide(w, 20.0, 110.0, 50.0, 110.0, 120.0)  # acrylic
        acrylic = w.poll_tactile()[3:]
        w.teleport(60.0, 60.0)
        _slide(w, 60.0, 60.0, 80.0, 80.0, 120.0)  # on the leaf blade
        leaf = w.poll_tactile()[3:]
    mu_a = np.median([-s.friction_n[0] / s.force_n for s in acrylic])
    mu_l = np.median([math.hypot(*s.friction_n[:2]) / s.force_n for s in leaf])
    assert mu_a == pytest.approx(scene.material_at(30, 110).friction, rel=0.05)
    assert mu_l == pytest.approx(scene.material_at(70, 70).friction, rel=0.1)
    assert {s.material for s in leaf} == {"leaf"}


def test_carriage_commands_are_checked() -> None:
    with World(load_scene("leaf"), seed=0) as w:
        with pytest.raises(CarriageError, match="not finite"):
            w.step(float("nan"), 10.0)
        with pytest.raises(CarriageError, match="leaves the scene grid"):
            w.teleport(200.0, 50.0)
        with pytest.raises(CarriageError, match="jumps"):
            w.step(80.0, 72.5)
        w.teleport(80.0, 72.5)
        w.step(80.1, 72.5)
        assert w.carriage_mm() == (80.1, 72.5)
        assert w.time_s == pytest.approx(0.001)
    w.close()  # idempotent


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"physics_hz": 0.0}, "physics_hz"),
        ({"tactile_hz": 300.0}, "tactile_hz"),
        ({"camera_drop_prob": 1.0}, "camera_drop_prob"),
        ({"camera_latency_s": -0.1}, "camera_latency_s"),
        ({"contact_model": "magic"}, "contact_model"),
        ({"start_mm": (1.0, float("inf"))}, "start_mm"),
    ],
)
def test_bad_world_config(kwargs: dict, needle: str) -> None:
    with pytest.raises(WorldConfigError, match=needle):
        WorldConfig(**kwargs)


def test_bad_mount_config() -> None:
    with pytest.raises(WorldConfigError, match="press_depth_mm"):
        MountConfig(press_depth_mm=7.0)
    with pytest.raises(WorldConfigError, match="spring_n_mm"):
        MountConfig(spring_n_mm=-1.0)


def test_bad_world_arguments() -> None:
    with pytest.raises(WorldConfigError, match="scene"):
        World("leaf")  # type: ignore[arg-type]
    with pytest.raises(WorldConfigError, match="seed"):
        World(load_scene("leaf"), seed=-1)


def test_worlds_do_not_interfere() -> None:
    """Two worlds stepped alternately give what each gives alone."""
    scene = load_scene("tape")
    path = np.linspace(30.0, 60.0, 250)

    def alone(seed: int) -> list[np.ndarray]:
        with World(scene, WorldConfig(start_mm=(30.0, 40.0)), seed=seed) as w:
            w.run(path, np.full_like(path, 40.0))
            return [s.counts for s in w.poll_tactile()]

    ref_a, ref_b = alone(1), alone(2)
    a = World(scene, WorldConfig(start_mm=(30.0, 40.0)), seed=1)
    b = World(scene, WorldConfig(start_mm=(30.0, 40.0)), seed=2)
    try:
        assert a.physics_client_id != b.physics_client_id
        for x in path:
            a.step(x, 40.0)
            b.step(x, 40.0)
        got_a = [s.counts for s in a.poll_tactile()]
        got_b = [s.counts for s in b.poll_tactile()]
    finally:
        a.close()
        b.close()
    assert all(np.array_equal(u, v) for u, v in zip(ref_a, got_a, strict=True))
    assert all(np.array_equal(u, v) for u, v in zip(ref_b, got_b, strict=True))
    assert not all(np.array_equal(u, v) for u, v in zip(got_a, got_b, strict=True))


def test_bench_sim_command_reports_its_figures(capsys) -> None:
    import json

    from hapctl.cli import main

    assert main(["bench", "sim", "--seconds", "0.1", "--camera-seconds", "0.1", "--repeats", "1", "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("rtf_contact", "rtf_with_camera", "steps_per_s", "rtf_contact_cpu"):
        assert r[key] > 0
    assert r["tactile_hz"] == pytest.approx(100.0)
    assert r["contact_fraction"] == 1.0
