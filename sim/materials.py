"""Surface materials of the tactile scenes: friction, compliance and texture per material.

A scene assigns one material to every cell of its grid. The physics uses `friction` (the Coulomb
coefficient against the BioTac's nitrile glove cover) and `stiffness_n_mm` (the compliance of the
material layer itself, in series with the contact; `inf` for hard surfaces). The sensor model
uses the texture: a height roughness of amplitude `texture_amplitude_um` and characteristic
wavelength `texture_wavelength_mm`, far below the 0.5 mm grid, which the sliding skin turns into
vibration of the electrode signals (see `sim.sensor`).

Values and where they come from (order-of-magnitude engineering figures, not fits to any result):

| material       | friction | stiffness | texture wavelength, amplitude | source / reasoning |
|----------------|---------:|----------:|-------------------------------|--------------------|
| acrylic        | 0.55 | hard       | 0.05 mm, 0.05 um | nitrile on PMMA ~0.5-0.6; cast PMMA Ra < 0.05 um |
| leather        | 0.85 | 30 N/mm    | 1.5 mm, 40 um    | grain leather on rubber 0.8-1.0; a 1.5 mm layer at ~2 MPa over a ~20 mm^2 patch; pebble grain 1-2 mm |
| painters_tape  | 0.60 | 200 N/mm   | 0.5 mm, 12 um    | crepe paper on rubber ~0.6; crepe ridges 0.3-0.6 mm, Ra ~10 um |
| duct_tape      | 0.90 | 150 N/mm   | 1.3 mm, 25 um    | PE film over a cloth scrim (~20 threads/inch = 1.3 mm); tacky |
| leaf           | 0.35 | 60 N/mm    | 0.1 mm, 3 um     | waxy cuticle of Zamioculcas: low friction, smooth, cell scale ~0.1 mm |
| bed            | 0.50 | hard       | 0.2 mm, 2 um     | the anodised plate the token sits on (only reached past the token edge) |
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np


class SimConfigError(ValueError):
    """A simulation parameter (world, sensor, camera, clock, material or scene) is invalid."""


def _check(condition: bool, field: str, message: str) -> None:
    if not condition:
        raise SimConfigError(f"{field}: {message}")


@dataclass(frozen=True)
class Material:
    """One surface material."""

    name: str
    friction: float  # Coulomb coefficient against the fingertip's cover (-)
    stiffness_n_mm: float  # compliance of the material layer (N/mm); math.inf for hard surfaces
    texture_wavelength_mm: float  # characteristic wavelength of the surface roughness (mm)
    texture_amplitude_um: float  # rms height of that roughness (micrometres)

    def __post_init__(self) -> None:
        _check(bool(self.name) and self.name.isidentifier(), "material.name", f"{self.name!r} is not an identifier")
        _check(math.isfinite(self.friction) and 0.0 <= self.friction <= 3.0, f"material {self.name}.friction", f"must be in 0..3, got {self.friction}")
        _check(self.stiffness_n_mm > 0 and not math.isnan(self.stiffness_n_mm), f"material {self.name}.stiffness_n_mm", f"must be > 0 (inf for hard), got {self.stiffness_n_mm}")
        _check(math.isfinite(self.texture_wavelength_mm) and self.texture_wavelength_mm > 0, f"material {self.name}.texture_wavelength_mm", f"must be > 0, got {self.texture_wavelength_mm}")
        _check(math.isfinite(self.texture_amplitude_um) and self.texture_amplitude_um >= 0, f"material {self.name}.texture_amplitude_um", f"must be >= 0, got {self.texture_amplitude_um}")

    @property
    def hard(self) -> bool:
        return math.isinf(self.stiffness_n_mm)

    @cached_property
    def _waves(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(zlib.crc32(self.name.encode()))
        theta = rng.uniform(0.0, math.pi, 8)
        phase = rng.uniform(0.0, 2.0 * math.pi, 8)
        k = 2.0 * math.pi / self.texture_wavelength_mm * rng.uniform(0.85, 1.15, 8)
        return k * np.cos(theta), k * np.sin(theta), phase

    def texture(self, x_mm: np.ndarray | float, y_mm: np.ndarray | float) -> np.ndarray:
        """The unit-rms texture field at scene positions: isotropic grain at the material's
        wavelength, a fixed sum of 8 plane waves whose directions and phases depend only on the
        material's name (a physical token has one texture, whatever the simulation seed)."""
        kx, ky, phase = self._waves
        x = np.asarray(x_mm, dtype=float)[..., None]
        y = np.asarray(y_mm, dtype=float)[..., None]
        return np.cos(kx * x + ky * y + phase).sum(axis=-1) * math.sqrt(2.0 / 8.0)

    def texture_at(self, x_mm: float, y_mm: float) -> float:
        """`texture` at one point, without numpy's per-call overhead."""
        kx, ky, phase = self._waves
        total = 0.0
        for a, b, c in zip(kx.tolist(), ky.tolist(), phase.tolist(), strict=True):
            total += math.cos(a * x_mm + b * y_mm + c)
        return total * math.sqrt(2.0 / 8.0)


MATERIALS: dict[str, Material] = {
    m.name: m
    for m in (
        Material("acrylic", 0.55, math.inf, 0.05, 0.05),
        Material("leather", 0.85, 30.0, 1.5, 40.0),
        Material("painters_tape", 0.60, 200.0, 0.5, 12.0),
        Material("duct_tape", 0.90, 150.0, 1.3, 25.0),
        Material("leaf", 0.35, 60.0, 0.1, 3.0),
        Material("bed", 0.50, math.inf, 0.2, 2.0),
    )
}


def material_from_mapping(name: str, data: dict[str, Any]) -> Material:
    """A material from a scene file's `materials:` entry; missing fields come from a built-in
    material of the same name (an override) or from acrylic."""
    base = MATERIALS.get(name, MATERIALS["acrylic"])
    known = {"friction", "stiffness_n_mm", "texture_wavelength_mm", "texture_amplitude_um"}
    unknown = sorted(set(data) - known)
    _check(not unknown, f"materials.{name}", f"unknown field(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")
    values: dict[str, float] = {}
    for key in known:
        raw = data.get(key, getattr(base, key))
        if isinstance(raw, str) and raw.strip().lower() in ("inf", "hard"):
            raw = math.inf
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise SimConfigError(f"materials.{name}.{key}: expected a number, got {raw!r}")
        values[key] = float(raw)
    return Material(name=name, **values)
