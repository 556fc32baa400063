"""Checks of the model's inputs: shapes, NaN, electrode values outside [0, 1], empty sets.

Every function here raises hapctl.errors.DataError with a message that names what is wrong,
and returns float32 arrays the model can use. Pure numpy (no torch).
"""

from __future__ import annotations

import numpy as np

from hapctl.errors import DataError

READING = 19  # electrodes per BioTac reading; the data input holds three consecutive readings


def _column_name(col: int, data_dim: int) -> str:
    if data_dim % READING == 0:
        return f"electrode {col % READING + 1} of reading {col // READING + 1}"
    return f"column {col}"


def check_x(x: object, data_dim: int, name: str = "x", allow_empty: bool = False) -> np.ndarray:
    """`x` as an (N, data_dim) float32 array of finite values in [0, 1], or DataError."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} is not a numeric array: {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] != data_dim:
        raise DataError(f"{name} must have shape (N, {data_dim}), got {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise DataError(f"{name} is empty (0 samples)")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise DataError(f"{name} has {int(bad.sum())} NaN/inf values, first at row {row} "
                        f"({_column_name(col, data_dim)})")
    out = (arr < 0.0) | (arr > 1.0)
    if out.any():
        row, col = (int(v) for v in np.argwhere(out)[0])
        raise DataError(f"{name} has {int(out.sum())} electrode values outside [0, 1], first "
                        f"{arr[row, col]:.6g} at row {row} ({_column_name(col, data_dim)}); "
                        "normalise the readings first")
    return arr.astype(np.float32)


def check_c(c: object, n: int | None = None, name: str = "c", allow_empty: bool = False,
            width: int = 2) -> np.ndarray:
    """`c` as an (N, width) float32 array of finite conditions, or DataError: positions in mm
    (x_mm, y_mm), followed by velocities in mm/s (vx_mm_s, vy_mm_s) when `width` is 4."""
    try:
        arr = np.asarray(c, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} is not a numeric array: {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] != width:
        what = "(x_mm, y_mm)" if width == 2 else "(x_mm, y_mm, vx_mm_s, vy_mm_s)"
        raise DataError(f"{name} must have shape (N, {width}) {what}, got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise DataError(f"{name} has {arr.shape[0]} rows but the data has {n}")
    if arr.shape[0] == 0 and not allow_empty:
        raise DataError(f"{name} is empty (0 positions)")
    bad = ~np.isfinite(arr)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise DataError(f"{name} has {int(bad.sum())} NaN/inf positions, first at row {row}")
    return arr.astype(np.float32)


def check_pairs(x: object, c: object, data_dim: int, allow_empty: bool = False,
                cond_width: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Check data `x` (N, data_dim) and conditions `c` (N, cond_width) together."""
    xa = check_x(x, data_dim, allow_empty=allow_empty)
    ca = check_c(c, xa.shape[0], allow_empty=allow_empty, width=cond_width)
    return xa, ca


def check_axis(values: object, name: str) -> np.ndarray:
    """A 1-d, non-empty, finite grid axis in mm."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} is not a numeric array: {exc}") from exc
    if arr.ndim != 1 or arr.size == 0:
        raise DataError(f"{name} must be a non-empty 1-d array of positions (mm), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{name} contains NaN or infinity")
    return arr


def check_latents(latents: object, latent_dim: int) -> np.ndarray:
    """An (L, latent_dim) float32 array of finite latent vectors, L >= 1."""
    try:
        arr = np.asarray(latents, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"latents is not a numeric array: {exc}") from exc
    if arr.ndim == 1 and arr.size == latent_dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != latent_dim or arr.shape[0] == 0:
        raise DataError(f"latents must have shape (L, {latent_dim}) with L >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataError("latents contain NaN or infinity")
    return arr.astype(np.float32)
