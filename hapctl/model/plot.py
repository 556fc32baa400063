"""Figures of entropy maps and targets (matplotlib, Agg backend; no computing here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _extent(xs_mm: np.ndarray, ys_mm: np.ndarray) -> tuple[float, float, float, float]:
    dx = (xs_mm[-1] - xs_mm[0]) / max(len(xs_mm) - 1, 1)
    dy = (ys_mm[-1] - ys_mm[0]) / max(len(ys_mm) - 1, 1)
    return (xs_mm[0] - dx / 2, xs_mm[-1] + dx / 2, ys_mm[0] - dy / 2, ys_mm[-1] + dy / 2)


def plot_entropy_map(path: str | Path, xs_mm: np.ndarray, ys_mm: np.ndarray, entropy: np.ndarray,
                     target: np.ndarray | None = None, features: np.ndarray | None = None,
                     samples_mm: np.ndarray | None = None, title: str = "") -> Path:
    """Write a PNG: the entropy map (rows = y, origin at the bottom), the target distribution
    beside it when given, the true feature outline as a contour when `features` is given, and
    the sample positions as dots when given. Returns the path written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    panels = [("entropy H (nats)", entropy, "viridis")]
    if target is not None:
        panels.append(("target (mass per cell)", target, "magma"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.6), squeeze=False)
    ext = _extent(np.asarray(xs_mm), np.asarray(ys_mm))
    for ax, (name, values, cmap) in zip(axes[0], panels, strict=True):
        im = ax.imshow(values, origin="lower", extent=ext, cmap=cmap, interpolation="nearest")
        fig.colorbar(im, ax=ax, shrink=0.85)
        if features is not None:
            ax.contour(xs_mm, ys_mm, features.astype(float), levels=[0.5], colors="white",
                       linewidths=0.8)
        if samples_mm is not None and len(samples_mm):
            ax.plot(samples_mm[:, 0], samples_mm[:, 1], ".", ms=0.6, color="white", alpha=0.25)
        ax.set_title(name)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
