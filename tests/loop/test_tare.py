"""The loop's tare: known answers of the normalisation, its round trip and its bad input."""

from __future__ import annotations

import numpy as np
import pytest

from hapctl.loop.tare import Tare


def rest_capture(rng, n=300, base=None):
    base = 2000 + 300 * rng.standard_normal(19) if base is None else base
    c = base + 10 * rng.standard_normal((n, 19))
    c[rng.integers(0, n, 5), rng.integers(0, 19, 5)] += 150  # one-sample glitches
    return np.round(c).astype(np.int64), base



def test_tare_from_rest_scales_and_counts_clipping(rng) -> None:
    rest, base = rest_capture(rng)
    tare = Tare.from_rest(rest, span_counts=800.0, created_unix_s=123.0)
    assert np.allclose(tare.baseline, base, atol=3)
    assert np.allclose(tare.noise, 10, rtol=0.25)  # robust to the glitches
    x = tare.normalise(rest)
    assert x.min() >= 0 and x.max() <= 1
    assert np.allclose(np.median(x, axis=0), 800 / (800 + 4 * tare.noise), atol=0.02)
    # contact lowers the counts: half the span is 0.5 of the way down
    press = np.round(tare.baseline - 400).astype(np.int64)[None, :]
    assert np.allclose(tare.normalise(press), (press - tare.lo) / (tare.hi - tare.lo), atol=1e-12)
    assert np.allclose(tare.normalise(press), 400 / (400 + 400 + 4 * tare.noise), atol=0.002)
    before = tare.clipped_low.sum()
    tare.normalise(np.full((3, 19), 0))
    assert tare.clipped_low.sum() - before == 3 * 19
    assert 0 < tare.clipped_fraction < 1
    assert np.allclose(tare.denormalise(tare.normalise(press)), press)


def test_tare_round_trip_and_bad_input(rng) -> None:
    rest, _ = rest_capture(rng)
    samples = rest - rng.integers(0, 600, rest.shape)
    tare = Tare.from_range(rest, samples, created_unix_s=5.0)
    tare.normalise(samples)
    again = Tare.from_mapping(tare.to_mapping())
    assert np.array_equal(again.lo, tare.lo) and np.array_equal(again.clipped_low, tare.clipped_low)
    assert again.created_unix_s == 5.0 and again.n_samples == tare.n_samples
    with pytest.raises(ValueError, match=r"\(n >= 2, 19\)"):
        Tare.from_rest(rest[:, :18])
    with pytest.raises(ValueError, match="NaN"):
        Tare.from_rest(np.full((5, 19), np.nan))
    with pytest.raises(ValueError, match="unknown field 'bogus'"):
        Tare.from_mapping(tare.to_mapping() | {"bogus": 1})
    with pytest.raises(ValueError, match="missing field 'lo'"):
        Tare.from_mapping({k: v for k, v in tare.to_mapping().items() if k != "lo"})
    with pytest.raises(ValueError, match="empty range"):
        Tare(np.zeros(19), np.ones(19), np.ones(19), np.ones(19))
