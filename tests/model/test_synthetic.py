"""The synthetic fields keep their promises: ranges, quiet background, known noise, masks."""

from __future__ import annotations

import numpy as np
import pytest

from hapctl.errors import ConfigError, DataError
from hapctl.model.synthetic import (
    Disc,
    FeatureField,
    HeteroscedasticField,
    Polygon,
    electrode_offsets_mm,
    uniform_positions,
)


def test_electrode_layout() -> None:
    off = electrode_offsets_mm(7.0)
    assert off.shape == (19, 2)
    r = np.linalg.norm(off, axis=1)
    assert r[0] == 0 and np.allclose(r[1:7], 3.5) and np.allclose(r[7:], 7.0)
    assert len(np.unique(np.round(off, 6), axis=0)) == 19


def test_signed_distances() -> None:
    sq = Polygon(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)))
    p = np.array([[5.0, 5.0], [15.0, 5.0], [13.0, 14.0], [5.0, 9.0]])
    np.testing.assert_allclose(sq.signed_distance(p), [-5.0, 5.0, 5.0, -1.0])
    d = Disc((0.0, 0.0), 2.0)
    np.testing.assert_allclose(d.signed_distance(np.array([[3.0, 4.0], [0.0, 0.0]])), [3.0, -2.0])


def test_feature_field_flat_background_is_quiet_and_features_are_not(rng) -> None:
    f = FeatureField()
    flat = np.tile([[130.0, 20.0]], (2000, 1))  # far from both shapes
    edge = np.tile([[45.0 + 0.0, 27.5]], (2000, 1))  # on the triangle's lower edge
    xf, xe = f.sample(flat, rng), f.sample(edge, rng)
    assert xf.shape == (2000, 57) and xf.min() >= 0 and xe.max() <= 1
    assert xf.std(axis=0).max() < 1.5 * f.noise
    assert xe.std(axis=0).mean() > 10 * f.noise
    # the three readings of a flat sample agree up to noise; rest values are per electrode
    np.testing.assert_allclose(xf[:, :19].mean(0), xf[:, 38:].mean(0), atol=5e-4)
    # deterministic given the generator
    np.testing.assert_array_equal(f.sample(edge[:5], np.random.default_rng(1)),
                                  f.sample(edge[:5], np.random.default_rng(1)))


def test_feature_mask_is_footprint_dilated_shapes() -> None:
    f = FeatureField()
    xs = np.array([100.0, 100.0 + 16 + 6.9, 100.0 + 16 + 7.1])
    mask = f.feature_mask(xs, np.array([100.0]))
    assert mask.tolist() == [[True, True, False]]


def test_heteroscedastic_noise_matches_its_truth(rng) -> None:
    f = HeteroscedasticField()
    for p in ([10.0, 10.0], [72.5, 0.0], [72.5, 140.0]):
        c = np.tile([p], (4000, 1))
        x = f.sample(c, rng)
        sd = (x - f.mean(c)).std()
        assert sd == pytest.approx(float(f.noise_std(np.array(p))), rel=0.05)
    c = uniform_positions(f.workspace_mm, 5000, rng)
    s = f.noise_std(c)
    assert s.min() >= f.noise_min - 1e-12 and s.max() <= f.noise_max + 1e-12
    assert s.max() / s.min() > 10


def test_bad_field_input(rng) -> None:
    with pytest.raises(DataError, match=r"shape \(N, 2\)"):
        FeatureField().sample(np.zeros((3, 3)), rng)
    with pytest.raises(ConfigError):
        HeteroscedasticField(noise_min=0.1, noise_max=0.01)
    with pytest.raises(ConfigError):
        FeatureField(noise=-1.0)
