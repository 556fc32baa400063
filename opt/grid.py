"""Target grids over the scene (CONVENTIONS.md: rows = y upwards, columns = x, cell centres at
``x0 + (j + 0.5) * dx``) and the rectangles they live on."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opt.errors import LimitsError, TargetError

Rect = tuple[float, float, float, float]
"""An axis-aligned rectangle ``(x0, y0, x1, y1)`` in mm, x0 < x1, y0 < y1."""

TOKEN_MM = 145.0
"""Side of the standard square token / tactile scene (mm)."""

TOKEN_RECT: Rect = (0.0, 0.0, TOKEN_MM, TOKEN_MM)


def check_rect(rect: Rect, name: str = "workspace") -> Rect:
    """Return `rect` as floats, or raise LimitsError naming `name` if it is not a finite,
    non-empty rectangle."""
    try:
        x0, y0, x1, y1 = (float(v) for v in rect)
    except (TypeError, ValueError) as exc:
        raise LimitsError(f"{name}: expected (x0, y0, x1, y1) in mm, got {rect!r}") from exc
    if not all(np.isfinite([x0, y0, x1, y1])):
        raise LimitsError(f"{name}: values must be finite, got {rect!r}")
    if not (x1 > x0 and y1 > y0):
        raise LimitsError(f"{name}: needs x0 < x1 and y0 < y1, got {rect!r}")
    return (x0, y0, x1, y1)


@dataclass(frozen=True)
class TargetGrid:
    """A non-negative target density sampled on a regular grid.

    values: array (ny, nx), row 0 at the bottom (y up), column 0 at the left; any positive
        scale (it is normalised where used).
    extent: the rectangle the grid covers (mm); cell (i, j) has its centre at
        ``(x0 + (j + 0.5) * dx, y0 + (i + 0.5) * dy)``.
    """

    values: np.ndarray
    extent: Rect = TOKEN_RECT

    def __post_init__(self) -> None:
        v = np.asarray(self.values, dtype=float)
        if v.ndim != 2 or min(v.shape) < 2:
            raise TargetError(f"target: expected a 2-D grid of at least 2 x 2 cells, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise TargetError(f"target: {int(np.sum(~np.isfinite(v)))} cells are NaN or infinite")
        if np.any(v < 0):
            raise TargetError(f"target: {int(np.sum(v < 0))} cells are negative (min {v.min():.3g})")
        if not v.sum() > 0:
            raise TargetError("target: all cells are zero (no mass to cover)")
        try:
            ext = check_rect(self.extent, "target extent")
        except LimitsError as exc:
            raise TargetError(str(exc)) from exc
        v = v.copy()
        v.setflags(write=False)
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "extent", ext)

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape  # type: ignore[return-value]

    @property
    def cell(self) -> tuple[float, float]:
        """Cell size (dx, dy) in mm."""
        x0, y0, x1, y1 = self.extent
        ny, nx = self.values.shape
        return ((x1 - x0) / nx, (y1 - y0) / ny)

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates: (xc of length nx, yc of length ny), mm."""
        x0, y0, _, _ = self.extent
        dx, dy = self.cell
        ny, nx = self.values.shape
        return x0 + (np.arange(nx) + 0.5) * dx, y0 + (np.arange(ny) + 0.5) * dy

    def mass(self) -> np.ndarray:
        """Cell masses summing to 1 (same shape as values)."""
        return self.values / self.values.sum()

    def restricted(self, rect: Rect) -> TargetGrid:
        """The reachable part of the target: cells whose centre lies outside `rect` get zero mass.

        Raises TargetError when no mass is left inside `rect`."""
        x0, y0, x1, y1 = check_rect(rect)
        xc, yc = self.centres()
        inside = ((yc >= y0) & (yc <= y1))[:, None] & ((xc >= x0) & (xc <= x1))[None, :]
        v = np.where(inside, self.values, 0.0)
        if not v.sum() > 0:
            raise TargetError(f"target: no mass inside the workspace {rect}")
        return TargetGrid(v, self.extent)

    @classmethod
    def uniform(cls, extent: Rect = TOKEN_RECT, n: int = 100) -> TargetGrid:
        """A uniform target of n x n cells over `extent`."""
        return cls(np.ones((n, n)), extent)
