"""Synthetic tactile fields: data with a known answer, for the model's tests and the demo.

A field maps sensor positions c (N, 2) in mm to data x (N, 57) in [0, 1]: three consecutive
readings of 19 electrodes. Two kinds, each with its ground truth:

- `HeteroscedasticField`: a smooth mean pattern with independent Gaussian noise whose standard
  deviation varies smoothly with position (`noise_std(c)` is the truth an entropy map should rank).
- `FeatureField`: raised shapes (a triangle and a disc by default) on a flat, quiet background.
  Each electrode sits at its own offset in the sensor's footprint and reads how much of the shape
  is under it, scaled by the contact force of the sample; the sensor's position is known only to
  about a millimetre and it moves between the three readings. Near an edge the readings depend
  strongly on where the edge crosses the footprint; away from the shapes the sensor reads its
  rest values plus a little noise. `feature_mask` marks the cells within a footprint of a shape.

Pure numpy; every random draw comes from the generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hapctl.errors import ConfigError
from hapctl.model.data import READING, check_c

N_READINGS = 3


def electrode_offsets_mm(radius_mm: float = 7.0) -> np.ndarray:
    """(19, 2) electrode positions in the sensor footprint: the centre, a ring of 6, a ring of 12."""
    pts = [(0.0, 0.0)]
    for k in range(6):
        a = k * math.pi / 3.0
        pts.append((0.5 * radius_mm * math.cos(a), 0.5 * radius_mm * math.sin(a)))
    for k in range(12):
        a = k * math.pi / 6.0 + math.pi / 12.0
        pts.append((radius_mm * math.cos(a), radius_mm * math.sin(a)))
    return np.asarray(pts)


def uniform_positions(workspace_mm: tuple[float, float, float, float], n: int,
                      rng: np.random.Generator) -> np.ndarray:
    """`n` positions uniform over the workspace rectangle (mm)."""
    x0, y0, x1, y1 = workspace_mm
    return np.column_stack((rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)))


def _sigmoid(v: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * v))


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


@dataclass(frozen=True)
class Polygon:
    """A convex polygon, vertices counter-clockwise (mm)."""

    vertices_mm: tuple[tuple[float, float], ...]

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        v = np.asarray(self.vertices_mm, dtype=np.float64)
        edges = [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]
        dist = np.min([_segment_distance(p, a, b) for a, b in edges], axis=0)
        inside = np.ones(p.shape[:-1], dtype=bool)
        for a, b in edges:
            e = b - a
            inside &= (e[0] * (p[..., 1] - a[1]) - e[1] * (p[..., 0] - a[0])) >= 0.0
        return np.where(inside, -dist, dist)


@dataclass(frozen=True)
class Disc:
    """A disc (mm)."""

    centre_mm: tuple[float, float]
    radius_mm: float

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p - np.asarray(self.centre_mm), axis=-1) - self.radius_mm


Shape = Polygon | Disc


@dataclass(frozen=True)
class FeatureField:
    """Raised shapes on a flat, quiet background, read through a 19-electrode footprint."""

    workspace_mm: tuple[float, float, float, float] = (0.0, 0.0, 145.0, 145.0)
    shapes: tuple[Shape, ...] = (
        Polygon(((25.0, 25.0), (80.0, 30.0), (45.0, 75.0))),
        Disc((100.0, 100.0), 16.0),
    )
    footprint_radius_mm: float = 7.0  # electrode ring radius
    edge_width_mm: float = 0.5  # softness of a shape's edge
    position_jitter_mm: float = 1.0  # std of the sensor's true position about the reported one
    motion_mm: float = 0.5  # travel between consecutive readings (50 mm/s at 100 Hz)
    force_cv: float = 0.15  # coefficient of variation of the contact force between samples
    noise: float = 0.003  # electronic noise std (normalised units)
    seed: int = 7  # electrode rest values and gains
    _rest: np.ndarray = field(init=False, repr=False, compare=False)
    _gain: np.ndarray = field(init=False, repr=False, compare=False)
    _offsets: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.footprint_radius_mm <= 0 or self.edge_width_mm <= 0:
            raise ConfigError("footprint_radius_mm and edge_width_mm must be positive")
        if min(self.position_jitter_mm, self.motion_mm, self.force_cv, self.noise) < 0:
            raise ConfigError("position_jitter_mm, motion_mm, force_cv and noise must be >= 0")
        g = np.random.default_rng(self.seed)
        object.__setattr__(self, "_rest", g.uniform(0.35, 0.5, READING))
        object.__setattr__(self, "_gain", g.uniform(0.2, 0.4, READING))
        object.__setattr__(self, "_offsets", electrode_offsets_mm(self.footprint_radius_mm))

    def height(self, p_mm: np.ndarray) -> np.ndarray:
        """How much of a shape is under the points `p_mm` (..., 2): ~1 inside, ~0 outside."""
        sd = np.min([s.signed_distance(p_mm) for s in self.shapes], axis=0)
        return _sigmoid(-sd / self.edge_width_mm)

    def sample(self, c_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Data (N, 57) in [0, 1] at the reported positions `c_mm` (N, 2)."""
        c = check_c(c_mm).astype(np.float64)
        n = c.shape[0]
        true = c + self.position_jitter_mm * rng.standard_normal((n, 2))
        angle = rng.uniform(0.0, 2.0 * math.pi, n)
        step = self.motion_mm * np.column_stack((np.cos(angle), np.sin(angle)))
        force = np.clip(1.0 + self.force_cv * rng.standard_normal(n), 0.0, None)
        out = np.empty((n, N_READINGS, READING))
        for k in range(N_READINGS):
            pos = true + (k - 1) * step
            h = self.height(pos[:, None, :] + self._offsets[None, :, :])  # (N, 19)
            out[:, k, :] = self._rest + self._gain * force[:, None] * h
        out += self.noise * rng.standard_normal(out.shape)
        return np.clip(out.reshape(n, N_READINGS * READING), 0.0, 1.0)

    def feature_distance_mm(self, p_mm: np.ndarray) -> np.ndarray:
        """Distance from `p_mm` (..., 2) to the nearest shape (0 inside one)."""
        sd = np.min([s.signed_distance(p_mm) for s in self.shapes], axis=0)
        return np.maximum(sd, 0.0)

    def feature_mask(self, xs_mm: np.ndarray, ys_mm: np.ndarray) -> np.ndarray:
        """(ny, nx) True where the footprint touches a shape: within footprint_radius_mm of one."""
        xx, yy = np.meshgrid(xs_mm, ys_mm)
        p = np.stack((xx, yy), axis=-1)
        return self.feature_distance_mm(p) <= self.footprint_radius_mm


@dataclass(frozen=True)
class HeteroscedasticField:
    """A smooth mean pattern plus Gaussian noise whose std varies smoothly with position."""

    workspace_mm: tuple[float, float, float, float] = (0.0, 0.0, 145.0, 145.0)
    noise_min: float = 0.005  # noise std at the quietest place (normalised units)
    noise_max: float = 0.08  # noise std at the noisiest place
    mean_amplitude: float = 0.1  # amplitude of the smooth mean pattern
    seed: int = 3
    _rest: np.ndarray = field(init=False, repr=False, compare=False)
    _k: np.ndarray = field(init=False, repr=False, compare=False)
    _phase: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not 0 < self.noise_min < self.noise_max:
            raise ConfigError("need 0 < noise_min < noise_max")
        g = np.random.default_rng(self.seed)
        d = N_READINGS * READING
        object.__setattr__(self, "_rest", g.uniform(0.3, 0.7, d))
        object.__setattr__(self, "_k", g.normal(0.0, 1.0, (d, 2)))  # cycles per workspace
        object.__setattr__(self, "_phase", g.uniform(0.0, 2.0 * math.pi, d))

    def _unit(self, c: np.ndarray) -> np.ndarray:
        x0, y0, x1, y1 = self.workspace_mm
        return (c - np.array([x0, y0])) / np.array([x1 - x0, y1 - y0])

    def noise_std(self, c_mm: np.ndarray) -> np.ndarray:
        """The true noise std at positions `c_mm` (..., 2)."""
        u = self._unit(np.asarray(c_mm, dtype=np.float64))
        s = 0.5 * (1.0 + np.sin(math.pi * u[..., 0]) * np.cos(1.5 * math.pi * u[..., 1]))
        return self.noise_min * (self.noise_max / self.noise_min) ** s

    def mean(self, c_mm: np.ndarray) -> np.ndarray:
        """The noise-free data (N, 57) at `c_mm` (N, 2)."""
        u = self._unit(np.asarray(c_mm, dtype=np.float64))
        return self._rest + self.mean_amplitude * np.sin(2.0 * math.pi * u @ self._k.T + self._phase)

    def sample(self, c_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Data (N, 57) in [0, 1] at `c_mm` (N, 2)."""
        c = check_c(c_mm).astype(np.float64)
        sd = self.noise_std(c)[:, None]
        return np.clip(self.mean(c) + sd * rng.standard_normal((c.shape[0], N_READINGS * READING)), 0.0, 1.0)


TactileField = FeatureField | HeteroscedasticField
