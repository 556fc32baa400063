"""The BioTac-like sensor: geometry, electrode response, noise, glitches, drift, clipping."""

from __future__ import annotations

import csv
import itertools
import math

import numpy as np
import pytest

from sim.materials import SimConfigError
from sim.scenes import load_scene
from sim.sensor import ELECTRODES, BioTacModel, FingerGeometry, SensorConfig, SkinLoad
from sim.world import MountConfig, World, WorldConfig


def _slide(scene: str, x0: float, y0: float, x1: float, y1: float, speed: float = 60.0, seed: int = 0, **cfg) -> list:
    with World(load_scene(scene), WorldConfig(start_mm=(x0, y0), **cfg), seed=seed) as w:
        n = int(math.hypot(x1 - x0, y1 - y0) / (speed * w.dt_s))
        w.run(np.linspace(x0, x1, n + 1)[1:], np.linspace(y0, y1, n + 1)[1:])
        return w.poll_tactile()[3:]  # from rest to speed: friction sets in


def test_electrode_table_matches_the_shared_data(test_data) -> None:
    with (test_data / "biotac_electrodes.csv").open() as fh:
        rows = [r for r in csv.reader(line for line in fh if not line.startswith("#"))][1:]
    table = np.array([[float(v) for v in r[1:]] for r in rows])
    assert table.shape == (19, 6)
    np.testing.assert_allclose(ELECTRODES, table)


def test_finger_geometry_known_answers() -> None:
    g = FingerGeometry(radius_mm=7.0, angle_deg=30.0)
    assert g.lower_surface(0.0, 0.0) == pytest.approx(-7.0)
    assert g.lower_surface(3.0, 0.0) == pytest.approx(-math.sqrt(49 - 9))  # sphere ahead of the centre
    assert g.lower_surface(0.0, 8.0) == math.inf  # beside the finger
    # behind the tip the cylinder's lowest line rises at tan(angle): height above the tip's
    # lowest point at horizontal distance d behind: R - R cos a ... exact for the lowest line
    a = math.radians(30.0)
    for d in (5.0, 10.0):
        # lowest generatrix: points c + t u - R n_perp, u = (-cos a, 0, sin a), n_perp = (sin a, 0, cos a)
        t = (d - 7.0 * math.sin(a)) / math.cos(a)
        expected = t * math.sin(a) - 7.0 * math.cos(a)
        assert g.lower_surface(-d, 0.0) == pytest.approx(expected, abs=1e-9)
    flat = FingerGeometry(angle_deg=0.0)
    assert flat.lower_surface(-10.0, 3.0) == pytest.approx(-math.sqrt(49 - 9))  # a horizontal cylinder
    # the sensor frame is right-handed and x points along the tip direction
    ax = g.axes
    np.testing.assert_allclose(ax @ ax.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.cross(ax[0], ax[1]), ax[2], atol=1e-12)
    np.testing.assert_allclose(ax[0], [math.cos(a), 0.0, -math.sin(a)], atol=1e-12)
    # at 30 deg, electrode 10's normal points straight down
    np.testing.assert_allclose(g.electrode_normals_scene[9], [0.0, 0.0, -1.0], atol=2e-3)


def test_electrodes_project_onto_the_skin() -> None:
    g = FingerGeometry()
    skin = g.electrode_skin
    for k, p in enumerate(skin):
        r = np.linalg.norm(p) if p[0] >= 0 else math.hypot(p[1], p[2])
        assert r == pytest.approx(7.0, abs=1e-9), k + 1
        assert np.linalg.norm(p - ELECTRODES[k, :3]) < 3.0  # the skin is ~2 mm over the core


def _model(**kw) -> BioTacModel:
    cfg = SensorConfig(sensitivity_spread=0.0, **kw)
    return BioTacModel(cfg, FingerGeometry(), np.random.default_rng(5))


def _point_load(point: np.ndarray, force: float) -> SkinLoad:
    return SkinLoad(points=point[None, :], forces=np.array([force]), normal_n=force, friction_n=np.zeros(3), speed_mm_s=0.0, centroid_xy_mm=(0.0, 0.0))


def test_the_electrode_under_a_load_responds_most() -> None:
    m = _model()
    for k in range(19):
        resp = m.response(_point_load(m.geometry.electrode_skin[k], 0.5))
        assert int(np.argmax(resp)) == k


def test_response_grows_with_force_and_saturates() -> None:
    m = _model()
    p = m.geometry.electrode_skin[9]
    r = [m.response(_point_load(p, f))[9] for f in (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)]
    assert all(b > a for a, b in itertools.pairwise(r))
    steps = np.diff(r)
    assert steps[-1] < steps[0]  # non-linear beyond a few newtons
    assert r[-1] < m.config.sensitivity_counts


def test_shear_loads_the_leading_side() -> None:
    m = _model()
    load = _point_load(m.geometry.electrode_skin[9], 1.0)
    still = m.response(load)
    load.friction_n = np.array([0.0, -0.6, 0.0])  # friction on the tip against sliding along +y
    sliding = m.response(load)
    lead = m.geometry.electrode_normals_scene[:, 1] > 0.3  # normals facing +y, the motion
    trail = m.geometry.electrode_normals_scene[:, 1] < -0.3
    assert lead.sum() == trail.sum() == 6
    assert np.all((sliding - still)[lead] > 0)
    assert np.all((sliding - still)[trail] < 0)


def test_world_contact_excites_the_electrodes_nearest_the_contact() -> None:
    with World(load_scene("token_edge"), WorldConfig(start_mm=(90.0, 90.0)), seed=0) as w:
        for _ in range(30):
            w.step(90.0, 90.0)
        resp = w.poll_tactile()[-1].response_counts
        g = w.finger
    contact = g.to_sensor(np.array([0.0, 0.0, -g.radius_mm]))  # the lowest point of the tip
    dist = np.linalg.norm(g.electrode_skin - contact, axis=1)
    nearest = np.argsort(dist)[:4]
    strongest = np.argsort(-resp)[:4]
    assert set(nearest) == set(strongest) == {6, 7, 8, 9}  # electrodes 7-10, the tip cluster
    far = np.argsort(dist)[-6:]
    assert np.all(resp[far] < 0.1 * resp.max())


def test_world_response_grows_with_force() -> None:
    sums = []
    for depth in (0.5, 1.0, 2.0, 3.5):
        cfg = WorldConfig(mount=MountConfig(press_depth_mm=depth), start_mm=(90.0, 90.0))
        with World(load_scene("token_edge"), cfg, seed=0) as w:
            for _ in range(20):
                w.step(90.0, 90.0)
            s = w.poll_tactile()[-1]
            sums.append((s.force_n, s.response_counts[6:10].sum()))
    forces, resp = zip(*sums, strict=True)
    assert all(b > a for a, b in itertools.pairwise(forces))
    assert all(b > a for a, b in itertools.pairwise(resp))


def test_flat_acrylic_is_uninformative() -> None:
    s = _slide("token_edge", 75.0, 80.0, 130.0, 130.0, speed=120.0)
    r = np.array([x.response_counts for x in s])
    assert r[:, 6:10].std(axis=0).max() < 5.0  # below the 10-count noise


def _transient(samples: list, coord: str, border: float) -> tuple[float, float, float]:
    pos = np.array([getattr(x, coord) for x in samples])
    r = np.array([x.response_counts for x in samples])
    before = np.median(r[pos < border - 8], axis=0)
    after = np.median(r[pos > border + 8], axis=0)
    near = r[np.abs(pos - border) < 6]
    dev = np.minimum(np.linalg.norm(near - before, axis=1), np.linalg.norm(near - after, axis=1))
    steady_before = np.linalg.norm(r[pos < border - 8] - before, axis=1).max()
    steady_after = np.linalg.norm(r[pos > border + 8] - after, axis=1).max()
    return float(dev.max()), float(steady_before), float(steady_after)


def test_tape_border_gives_a_distinct_transient() -> None:
    s = _slide("tape", 40.0, 12.0, 40.0, 45.0)  # onto the painter's tape (lower border y = 28)
    peak, before, after = _transient(s, "y_mm", 28.0)
    # well above flat acrylic, and above the tape's own texture vibration
    assert peak > 25.0 and peak > 5 * before and peak > 2 * after
    assert s[0].material == "acrylic" and s[-1].material == "painters_tape"


def test_acrylic_edge_gives_a_distinct_transient() -> None:
    s = _slide("acrylic_shapes", 104.0, 70.0, 104.0, 100.0)  # onto the 3 mm square
    peak, before, after = _transient(s, "y_mm", 84.0)
    assert peak > 200.0 and peak > 20 * max(before, after)
    assert max(x.force_n for x in s) > 3.5  # the climb loads the mount


def test_leather_vibrates_where_acrylic_does_not() -> None:
    leather = _slide("leather_n", 41.5, 32.0, 41.5, 112.0, speed=120.0)  # along the N's left stem
    acrylic = _slide("leather_n", 127.0, 32.0, 127.0, 112.0, speed=120.0)
    assert {x.material for x in leather} == {"leather"} and {x.material for x in acrylic} == {"acrylic"}

    def band(samples):  # first differences: the high band of a 100 Hz stream
        c = np.array([x.counts for x in samples], float)[:, 6:10]
        return np.diff(c, axis=0).var()

    assert band(leather) > 1.3 * band(acrylic)
    r_l = np.array([x.response_counts for x in leather])[:, 6:10].std(axis=0)
    r_a = np.array([x.response_counts for x in acrylic])[:, 6:10].std(axis=0)
    assert np.all(r_l > 2.0 * r_a)
    # no sliding, no vibration
    m = _model(noise_counts=0.0, drift_walk_counts=0.0, glitch_prob=0.0)
    load = _point_load(m.geometry.electrode_skin[9], 2.0)
    load.texture_amplitude_um, load.texture_wavelength_mm, load.texture_value = 40.0, 1.5, 1.0
    still = m.response(load)
    load.speed_mm_s = 120.0
    assert np.abs(m.response(load) - still).max() > 5.0
    load.speed_mm_s = 0.0
    assert np.array_equal(m.response(load), still)


def test_noise_statistics_as_configured() -> None:
    m = _model(noise_counts=7.0, glitch_prob=0.0, drift_walk_counts=0.0, warmup_counts=0.0)
    empty = SkinLoad.empty()
    c = np.array([m.sample(empty, 0.01 * k)[0] for k in range(4000)], float)
    resid = c - m.baseline
    assert resid.std() == pytest.approx(7.0, rel=0.05)
    assert abs(resid.mean()) < 0.3
    assert np.all(np.abs(resid) < 7.0 * 6)


def test_glitches_are_rare_single_samples_of_100_to_200_counts() -> None:
    m = _model(noise_counts=0.0, glitch_prob=0.02, drift_walk_counts=0.0, warmup_counts=0.0)
    c = np.array([m.sample(SkinLoad.empty(), 0.01 * k)[0] for k in range(5000)], float)
    resid = c - np.rint(m.baseline)
    hits = np.abs(resid) > 0.5
    per_sample = hits.sum(axis=1)
    assert per_sample.max() == 1  # one electrode, one sample
    assert per_sample.mean() == pytest.approx(0.02, rel=0.25)
    mags = np.abs(resid[hits])
    assert mags.min() >= 99.5 and mags.max() <= 200.5
    assert (resid[hits] > 0).any() and (resid[hits] < 0).any()


def test_drift_statistics_as_configured() -> None:
    sigma = 0.5
    m = _model(noise_counts=0.0, glitch_prob=0.0, drift_walk_counts=sigma, warmup_counts=0.0)
    t = np.arange(0, 2000.0, 1.0)
    d = np.array([m.drift(x) for x in t])
    inc = np.diff(d, axis=0)  # 1 s steps of a random walk: variance sigma^2 per second
    assert inc.var() == pytest.approx(sigma**2, rel=0.1)
    w = _model(noise_counts=0.0, glitch_prob=0.0, drift_walk_counts=0.0, warmup_counts=30.0, warmup_tau_s=100.0)
    assert np.allclose(w.drift(0.0), 0.0)
    np.testing.assert_allclose(w.drift(1e5), w.warmup, rtol=1e-9)
    assert w.warmup.std() == pytest.approx(30.0, rel=0.6)  # 19 draws


def test_counts_clip_to_12_bits() -> None:
    m = _model(sensitivity_counts=4095.0, saturation_n=0.01, noise_counts=0.0, baseline_counts=(100.0, 100.0))
    counts, _ = m.sample(_point_load(m.geometry.electrode_skin[9], 5.0), 0.0)
    assert counts.dtype == np.int64
    assert counts.min() == 0 and counts.max() <= 4095
    high = _model(baseline_counts=(4095.0, 4095.0), noise_counts=50.0)
    counts, _ = high.sample(SkinLoad.empty(), 0.0)
    assert counts.max() == 4095


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"noise_counts": -1.0}, "noise_counts"),
        ({"glitch_prob": 1.5}, "glitch_prob"),
        ({"baseline_counts": (3000.0, 2000.0)}, "baseline_counts"),
        ({"footprint_poses": 0}, "footprint_poses"),
        ({"receptive_sigma_mm": float("nan")}, "receptive_sigma_mm"),
    ],
)
def test_bad_sensor_config(kwargs: dict, needle: str) -> None:
    with pytest.raises(SimConfigError, match=needle):
        SensorConfig(**kwargs)
    with pytest.raises(SimConfigError, match="angle_deg"):
        FingerGeometry(angle_deg=120.0)
