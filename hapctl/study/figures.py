"""A study's figures: the paper's bar chart, the learning curves, the final entropy maps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

DPI = 110


def _arms(summary_scenes: dict[str, Any], default_arm: str) -> list[str]:
    arms: list[str] = []
    for s in summary_scenes.values():
        for a in s["median_feature_mse"]:
            if a not in arms:
                arms.append(a)
    return sorted(arms, key=lambda a: (a != default_arm, a))


def bar_chart(scenes: dict[str, Any], default_arm: str, dest: Path, title: str) -> Path:
    """Median feature-cell MSE per scene and arm, with bootstrap 95 % intervals (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(scenes)
    arms = _arms(scenes, default_arm)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(names) + 2), 3.8), dpi=DPI)
    width = 0.8 / max(len(arms), 1)
    for i, arm in enumerate(arms):
        med = np.array([_nan(scenes[n]["median_feature_mse"].get(arm)) for n in names]) * 1e4
        ci = np.array([[_nan(v) for v in (scenes[n]["feature_mse_ci95"].get(arm) or [None, None])]
                       for n in names]) * 1e4
        x = np.arange(len(names)) + (i - (len(arms) - 1) / 2) * width
        err = np.vstack([np.clip(med - ci[:, 0], 0, None), np.clip(ci[:, 1] - med, 0, None)])
        ax.bar(x, med, width, label=arm, yerr=np.nan_to_num(err), capsize=2,
               edgecolor="black" if arm == default_arm else None, linewidth=0.8)
    ax.set_xticks(np.arange(len(names)), names, rotation=15, fontsize=8)
    _log_if_positive(ax)
    ax.set_ylabel("feature-cell test MSE (x 1e-4)")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=min(len(arms), 4))
    fig.tight_layout()
    fig.savefig(dest)
    plt.close(fig)
    return dest


def curves(rows: list[dict[str, Any]], default_arm: str, dest: Path, protocol: str) -> Path:
    """Feature-cell MSE against path length (or time) per scene: the median over seeds at each
    episode, the seeds' range shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in rows})
    arms = sorted({r["arm"] for r in rows}, key=lambda a: (a != default_arm, a))
    ncol = min(3, len(scenes))
    nrow = (len(scenes) + ncol - 1) // ncol
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 3.0 * nrow), dpi=DPI, squeeze=False)
    xkey, xlabel, xscale = (("path_mm_by_episode", "path (m)", 1e-3) if protocol == "path"
                            else ("time_s_by_episode", "time (s)", 1.0))
    for ax, scene in zip(axes.flat, scenes, strict=False):
        for arm in arms:
            rs = [r for r in rows if r["scene"] == scene and r["arm"] == arm]
            n = min((len(r["feature_mse_by_episode"]) for r in rs), default=0)
            if n == 0:
                continue
            y = np.array([[_nan(v) for v in r["feature_mse_by_episode"][:n]] for r in rs]) * 1e4
            x = np.median(np.array([[_nan(v) for v in r[xkey][:n]] for r in rs]), axis=0) * xscale
            ax.plot(x, np.nanmedian(y, axis=0), "o-", ms=3, label=arm,
                    lw=1.8 if arm == default_arm else 1.0)
            if len(rs) > 1:
                ax.fill_between(x, np.nanmin(y, axis=0), np.nanmax(y, axis=0), alpha=0.15)
        _log_if_positive(ax)
        ax.set_title(scene, fontsize=9)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel("feature MSE (x 1e-4)", fontsize=8)
        ax.grid(alpha=0.3, which="both")
    for ax in list(axes.flat)[len(scenes):]:
        ax.axis("off")
    if axes.flat[0].get_lines():
        axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(dest)
    plt.close(fig)
    return dest


def maps(rows: list[dict[str, Any]], run_dirs: dict[str, Path], default_arm: str, dest: Path) -> Path:
    """Per scene (rows): the true features, then each arm's final entropy map (lowest seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in rows})
    arms = sorted({r["arm"] for r in rows}, key=lambda a: (a != default_arm, a))
    fig, axes = plt.subplots(len(scenes), len(arms) + 1, figsize=(2.2 * (len(arms) + 1), 2.2 * len(scenes)),
                             dpi=DPI, squeeze=False)
    for i, scene in enumerate(scenes):
        rs = [r for r in rows if r["scene"] == scene]
        first = min(rs, key=lambda r: r["seed"])
        feats = _load(run_dirs[first["run_id"]] / "features.npy")
        ax = axes[i, 0]
        if feats is not None:
            ext = first.get("features_extent_mm")
            ax.imshow(feats.astype(float), origin="lower", cmap="Reds", vmin=0, vmax=1,
                      extent=(ext[0], ext[2], ext[1], ext[3]) if ext else None)
        ax.set_ylabel(scene, fontsize=8)
        box = first.get("entropy_extent_mm")
        if box:  # the workspace the maps cover
            ax.set_xlim(box[0], box[2])
            ax.set_ylim(box[1], box[3])
        if i == 0:
            ax.set_title("true features", fontsize=8)
        for j, arm in enumerate(arms):
            ax = axes[i, j + 1]
            cand = [r for r in rs if r["arm"] == arm]
            if cand:
                r = min(cand, key=lambda r: r["seed"])
                ent = _load(run_dirs[r["run_id"]] / "entropy.npy")
                ext = r.get("entropy_extent_mm")
                if ent is not None:
                    ax.imshow(ent, origin="lower", cmap="viridis",
                              extent=(ext[0], ext[2], ext[1], ext[3]) if ext else None)
                    fext = first.get("features_extent_mm")
                    if feats is not None and fext:
                        ny, nx = feats.shape
                        xs = fext[0] + (np.arange(nx) + 0.5) * (fext[2] - fext[0]) / nx
                        ys = fext[1] + (np.arange(ny) + 0.5) * (fext[3] - fext[1]) / ny
                        if feats.any():
                            ax.contour(xs, ys, feats.astype(float), levels=[0.5], colors="white",
                                       linewidths=0.4, alpha=0.7)
                    if ext:
                        ax.set_xlim(ext[0], ext[2])
                        ax.set_ylim(ext[1], ext[3])
            if i == 0:
                ax.set_title(arm, fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(dest)
    plt.close(fig)
    return dest


def _log_if_positive(ax: Any) -> None:
    """Log scale when the axes hold positive data (scenes differ by orders of magnitude)."""
    ys = [np.asarray(line.get_ydata(), float) for line in ax.get_lines()]
    ys += [np.asarray([p.get_height() for p in ax.patches], float)]
    v = np.concatenate([y.ravel() for y in ys]) if ys else np.array([])
    if np.any(np.isfinite(v) & (v > 0)):
        ax.set_yscale("log")


def _load(path: Path) -> np.ndarray | None:
    return np.load(path) if path.exists() else None


def _nan(v: Any) -> float:
    return float(v) if isinstance(v, int | float) else float("nan")
