"""Figures and one self-contained HTML page for a run directory (`hapctl report RUN_DIR`).

Reads only what is in the run directory (through `hapctl.runs.load`), so it works on a finished
run, a run still going and a killed one; a metric that a run did not record (salience on the rig,
say) leaves its panel empty with a note instead of failing. Figures (PNG, matplotlib's Agg
backend):

- scene.png: the height map with the ground-truth feature-or-edge mask and the workspace;
- episodes.png: per episode, the target its plan aimed at and the model's entropy map after it,
  each with the episode's executed trajectory over it (the paper's figure "Sample scenes,
  exploration trajectory, network entropy");
- mse.png: test reconstruction and conditional MSE, and the salience AUC, against cumulative path
  length;
- timing.png: planner solve time, training steps (and loss), duty cycle, wall time and samples
  per episode.

The HTML page embeds them as base64 PNGs, with the run's metadata, metrics table and log tail.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import DataError
from hapctl.runs import Episode, Run, load

DPI = 96
MAX_COLS = 5
FIGURES = ("scene", "episodes", "mse", "timing")  # the PNG files, in the order of the page


@dataclass(frozen=True)
class Trajectory:
    x_mm: np.ndarray
    y_mm: np.ndarray
    source: str  # "executed path", "gantry status", "aligned samples", "plan"


def _box(value: Any) -> tuple[float, float, float, float] | None:
    if isinstance(value, list | tuple) and len(value) == 4 and all(isinstance(v, int | float) for v in value):
        x0, y0, x1, y1 = (float(v) for v in value)
        if x1 > x0 and y1 > y0:
            return x0, y0, x1, y1
    return None


def _extent(run: Run, ep: Episode | None, shape: tuple[int, ...]) -> tuple[tuple[float, float, float, float], bool]:
    """(x0, x1, y0, y1) for imshow of a scene array (`ep` None) or an episode's grid, and whether
    it is in mm (else cell indices). Episode grids: the episode's grid_extent_mm, else the scene
    meta's grid_extent_mm, extent_mm, the scene grid's size, workspace_mm."""
    meta = run.scene_meta
    box = None
    if ep is not None:
        box = ep.grid_extent_mm or _box(meta.get("grid_extent_mm"))
    box = box or _box(meta.get("extent_mm"))
    cell = meta.get("cell_mm")
    if box is None and isinstance(cell, int | float) and cell > 0:
        ref = shape if ep is None else (run.scene["height_mm"].shape if "height_mm" in run.scene else None)
        if ref is not None and len(ref) == 2:
            box = (0.0, 0.0, ref[1] * float(cell), ref[0] * float(cell))
    if box is None and ep is not None:
        box = _box(meta.get("workspace_mm"))
    if box is None:
        return (0.0, float(shape[1]), 0.0, float(shape[0])), False
    x0, y0, x1, y1 = box
    return (x0, x1, y0, y1), True


def trajectory(run: Run, ep: Episode) -> Trajectory | None:
    """The executed trajectory of `ep`: the saved executed path, else the gantry status stream,
    else the aligned samples' positions, else the plan."""
    ex = ep.executed
    if ex is not None and len(ex["x_mm"]):
        return Trajectory(ex["x_mm"], ex["y_mm"], "executed path")
    if ep.raw_path is not None:
        try:
            status = run.raw(ep.index, topics=["/gantry/status"]).get("/gantry/status", {})
        except (DataError, OSError):
            status = {}
        if len(status.get("x_mm", ())) > 1:
            return Trajectory(status["x_mm"], status["y_mm"], "gantry status")
    c = ep.samples.get("c")
    if c is not None and len(c) > 1:
        order = np.argsort(ep.samples["t_host_s"], kind="stable") if "t_host_s" in ep.samples else slice(None)
        return Trajectory(c[order, 0], c[order, 1], "aligned samples")
    plan = ep.plan
    if len(plan.get("x_mm", ())) > 1:
        return Trajectory(plan["x_mm"], plan["y_mm"], "plan")
    return None


def _values(metrics: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    out = []
    for m in metrics:
        v = m.get(key)
        out.append(float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else np.nan)
    return np.asarray(out, dtype=float)


def _has(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).any())


def _path_m(metrics: Sequence[dict[str, Any]]) -> tuple[np.ndarray, str]:
    cum = _values(metrics, "cum_path_mm")
    if _has(cum):
        return cum / 1000.0, "cumulative path length (m)"
    per = _values(metrics, "path_mm")
    if _has(per):
        return np.nancumsum(per) / 1000.0, "cumulative path length (m)"
    return np.arange(len(metrics), dtype=float), "episode"


def _note(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.4", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _feature_contour(ax: Any, run: Run) -> None:
    feats = run.scene.get("features")
    if feats is None or feats.ndim != 2 or not feats.any():
        return
    (x0, x1, y0, y1), _ = _extent(run, None, feats.shape)
    ny, nx = feats.shape
    xs = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    ys = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    ax.contour(xs, ys, feats.astype(float), levels=[0.5], colors="white", linewidths=0.6, alpha=0.8)


def figure_scene(run: Run, dest: Path) -> Path:
    import matplotlib.pyplot as plt

    height = run.scene.get("height_mm")
    feats = run.scene.get("features")
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.8), dpi=DPI)
    fig.subplots_adjust(left=0.08, right=0.97, bottom=0.13, top=0.86, wspace=0.4)
    if height is not None and height.ndim == 2:
        ext, mm = _extent(run, None, height.shape)
        im = axes[0].imshow(height, origin="lower", extent=ext, cmap="gray")
        fig.colorbar(im, ax=axes[0], label="height (mm)", shrink=0.85)
        axes[0].set_title("height map")
        unit = "mm" if mm else "cells"
        axes[0].set_xlabel(f"x ({unit})")
        axes[0].set_ylabel(f"y ({unit})")
        ws = run.scene_meta.get("workspace_mm")
        if mm and isinstance(ws, list) and len(ws) == 4:
            from matplotlib.patches import Rectangle

            axes[0].add_patch(Rectangle((ws[0], ws[1]), ws[2] - ws[0], ws[3] - ws[1], fill=False, ls="--", ec="tab:orange", lw=1, label="workspace"))
            axes[0].legend(loc="upper right", fontsize=7)
    else:
        _note(axes[0], "no height map (no ground truth, e.g. on the rig)")
    if feats is not None and feats.ndim == 2:
        ext, mm = _extent(run, None, feats.shape)
        axes[1].imshow(feats.astype(float), origin="lower", extent=ext, cmap="Reds", vmin=0, vmax=1)
        axes[1].set_title(f"true features and edges ({feats.mean():.0%})")
        axes[1].set_xlabel("x (mm)" if mm else "x (cells)")
    else:
        _note(axes[1], "no ground-truth feature mask")
    fig.suptitle(f"scene: {run.meta.get('scene', run.config.get('scene', '?'))}", fontsize=10)
    fig.savefig(dest)
    plt.close(fig)
    return dest


def figure_episodes(run: Run, dest: Path) -> tuple[Path, list[str]]:
    """Target and entropy of every episode, each with its trajectory; returns the trajectory
    sources used (one per episode)."""
    import matplotlib.pyplot as plt

    episodes = run.episodes
    n = max(1, len(episodes))
    ncols = min(MAX_COLS, n)
    nblocks = math.ceil(n / ncols)
    fig, axes = plt.subplots(2 * nblocks, ncols, figsize=(2.3 * ncols, 4.9 * nblocks), dpi=DPI, squeeze=False)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=1 - 0.25 / (4.9 * nblocks), wspace=0.06, hspace=0.18)
    sources = []
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    if not episodes:
        _note(axes[0, 0], "no complete episode yet")
        for ax in axes.flat[1:]:
            ax.set_visible(False)
    for i, ep in enumerate(episodes):
        row, col = 2 * (i // ncols), i % ncols
        traj = trajectory(run, ep)
        sources.append(traj.source if traj else "none")
        for r, (name, grid, cmap) in enumerate((("target", ep.target, "viridis"), ("entropy", ep.entropy, "magma"))):
            ax = axes[row + r, col]
            if grid is None:
                _note(ax, f"episode {ep.index}: no {name} map")
                continue
            ext, _ = _extent(run, ep, grid.shape)
            lo, hi = np.percentile(grid, [1, 99.5]) if grid.size > 1 else (grid.min(), grid.max() + 1)
            ax.imshow(grid, origin="lower", extent=ext, cmap=cmap, vmin=lo, vmax=hi if hi > lo else lo + 1e-12, interpolation="nearest")
            if name == "entropy":
                _feature_contour(ax, run)
            if traj is not None:
                ax.plot(traj.x_mm, traj.y_mm, color="cyan" if name == "target" else "white", lw=0.5, alpha=0.85)
            ax.set_xlim(ext[0], ext[1])
            ax.set_ylim(ext[2], ext[3])
            path = ep.metrics.get("path_mm")
            extra = f", {path / 1000:.2f} m" if isinstance(path, int | float) and name == "target" else ""
            ax.set_title(f"ep {ep.index}: {'target + path' if name == 'target' else 'entropy after'}{extra}", fontsize=8)
    for j in range(len(episodes), nblocks * ncols):
        row, col = 2 * (j // ncols), j % ncols
        axes[row, col].set_visible(False)
        axes[row + 1, col].set_visible(False)
    fig.savefig(dest)
    plt.close(fig)
    return dest, sources


def figure_mse(run: Run, dest: Path) -> Path:
    import matplotlib.pyplot as plt

    metrics = run.metrics
    x, xlabel = _path_m(metrics)
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.5), dpi=DPI)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14, top=0.9, wspace=0.25)
    ax = axes[0]
    plotted = False
    curves = (("test_recon_mse", "reconstruction", "o-"), ("test_cond_mse", "conditional prediction", "s-"),
              ("test_cond_mse_features", "conditional, feature cells", "^-"))
    for key, label, style in curves:
        v = _values(metrics, key)
        if _has(v):
            ok = np.isfinite(v)
            ax.plot(x[ok], v[ok], style, ms=3, label=label)
            plotted = True
    con = run.consolidated.metrics if run.consolidated is not None else {}
    for key, label, color in (("test_cond_mse", "consolidated", "tab:orange"),
                              ("test_cond_mse_features", "consolidated, feature cells", "tab:green")):
        final = con.get(key)  # the model trained on the whole run after its last episode
        if isinstance(final, int | float) and np.isfinite(final) and len(x):
            ax.plot([x[-1]], [final], "*", ms=9, color=color, label=label)
    refs = (run.summary or {}).get("references") or {}
    for key, label, style in (("test_var", "test variance", "-."), ("ceiling_mse", "ceiling", "--"),
                              ("noise_floor", "noise floor", ":")):
        level = refs.get(key)
        if isinstance(level, int | float) and np.isfinite(level) and level > 0:
            ax.axhline(level, color="0.4", ls=style, lw=1, label=label)
    if plotted:
        ax.set_yscale("log" if all(_values(metrics, k)[np.isfinite(_values(metrics, k))].min() > 0 for k, _, _ in curves if _has(_values(metrics, k))) else "linear")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("test MSE")
        ax.set_title("held-out test MSE", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    else:
        _note(ax, "no test MSE recorded")
    ax = axes[1]
    auc = _values(metrics, "salience_auc")
    if _has(auc):
        ok = np.isfinite(auc)
        ax.plot(x[ok], auc[ok], "o-", ms=3, color="tab:red")
        final_auc = con.get("salience_auc")
        if isinstance(final_auc, int | float) and np.isfinite(final_auc):
            ax.plot([x[-1]], [final_auc], "*", ms=9, color="tab:orange", label="consolidated")
        ax.axhline(0.5, color="0.5", ls=":", lw=1, label="chance")
        ax.set_ylim(0, 1)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("ROC AUC")
        ax.set_title("entropy salience vs ground-truth features", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    else:
        _note(ax, "salience not measured\n(no ground-truth features, e.g. on the rig)")
    fig.savefig(dest)
    plt.close(fig)
    return dest


def figure_timing(run: Run, dest: Path) -> Path:
    import matplotlib.pyplot as plt

    metrics = run.metrics
    idx = np.asarray([m.get("episode", i) for i, m in enumerate(metrics)], dtype=float)
    fig, axes = plt.subplots(2, 2, figsize=(9.0, 5.6), dpi=DPI)
    fig.subplots_adjust(left=0.08, right=0.92, bottom=0.09, top=0.94, wspace=0.42, hspace=0.45)

    def bars(ax: Any, key: str, ylabel: str, title: str, color: str) -> bool:
        v = _values(metrics, key)
        if not _has(v):
            _note(ax, f"{key} not recorded")
            return False
        ok = np.isfinite(v)
        ax.bar(idx[ok], v[ok], color=color, width=0.7)
        ax.set_xlabel("episode")
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
        return True

    bars(axes[0, 0], "plan_solve_s", "solve time (s)", "planner solve time per episode", "tab:blue")
    if bars(axes[0, 1], "train_steps", "steps", "training steps per episode", "tab:green"):
        loss = _values(metrics, "train_loss")
        if _has(loss):
            twin = axes[0, 1].twinx()
            ok = np.isfinite(loss)
            twin.plot(idx[ok], loss[ok], "k.-", ms=4, lw=0.8)
            twin.set_ylabel("training loss")
    ax = axes[1, 0]
    duty = _values(metrics, "duty_cycle")
    if _has(duty):
        ok = np.isfinite(duty)
        ax.plot(idx[ok], duty[ok], "o-", ms=3, color="tab:purple")
        ax.axhline(0.98, color="0.5", ls=":", lw=1, label="0.98")
        ax.set_ylim(min(0.9, float(np.nanmin(duty)) - 0.02), 1.005)
        ax.set_xlabel("episode")
        ax.set_ylabel("share of wall time")
        ax.set_title("duty cycle (sensor collecting)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    else:
        _note(ax, "duty_cycle not recorded")
    if bars(axes[1, 1], "wall_s", "wall time (s)", "wall time and samples per episode", "tab:gray"):
        ns = _values(metrics, "n_samples")
        if _has(ns):
            twin = axes[1, 1].twinx()
            ok = np.isfinite(ns)
            twin.plot(idx[ok], ns[ok], "o-", ms=3, color="tab:orange")
            twin.set_ylabel("samples", color="tab:orange")
    fig.savefig(dest)
    plt.close(fig)
    return dest


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | dict):
        return html.escape(json.dumps(v)[:60])
    return html.escape(str(v))


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _html(run: Run, figures: dict[str, Path], sources: list[str]) -> str:
    metrics = run.metrics
    keys: list[str] = []
    for m in metrics:
        keys.extend(k for k in m if k not in keys)
    status = (
        "complete" if run.complete
        else f"incomplete: {len(run.episodes)} episode(s) complete, no summary (still running, or stopped)"
    )
    meta_rows = [("run directory", str(run.path)), ("status", status)]
    for key in ("strategy", "seed", "scene", "created_utc", "hapctl_version", "format_version"):
        if key in run.meta:
            meta_rows.append((key, str(run.meta[key])))
    if run.partial_raw:
        meta_rows.append(("raw data without a complete episode", ", ".join(p.name for p in run.partial_raw)))
    used = sorted(set(sources))
    if used:
        meta_rows.append(("trajectories drawn from", ", ".join(used)))
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>hapctl run {html.escape(run.path.name)}</title>",
        "<style>body{font-family:system-ui,sans-serif;margin:1.5em;max-width:1200px;color:#222}"
        "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}"
        "th{background:#f3f3f3}td.k{text-align:left;font-weight:600}img{max-width:100%;margin:0.5em 0}"
        ".warn{background:#fff3cd;padding:0.5em;border:1px solid #e0c36b}pre{background:#f7f7f7;padding:0.5em;font-size:12px;overflow-x:auto}"
        "</style></head><body>",
        f"<h1>hapctl run <code>{html.escape(run.path.name)}</code></h1>",
    ]
    if not run.complete:
        parts.append(f'<p class="warn">This run is {html.escape(status)}.</p>')
    parts.append("<table>" + "".join(f'<tr><td class="k">{html.escape(k)}</td><td style="text-align:left">{html.escape(v)}</td></tr>' for k, v in meta_rows) + "</table>")
    if run.problems:
        parts.append("<h3>Ignored in the run directory</h3><ul>" + "".join(f"<li>{html.escape(p)}</li>" for p in run.problems) + "</ul>")
    if run.summary is not None:
        parts.append("<h2>Summary</h2><pre>" + html.escape(json.dumps(run.summary, indent=1)[:20000]) + "</pre>")
    captions = {
        "scene": "The scene: height map and the ground-truth feature-or-edge mask.",
        "episodes": "Per episode: the target the plan aimed at with the trajectory (top), and the model's entropy map after the episode with the trajectory and the outline of the true features (bottom). Each map is scaled to its own range.",
        "mse": "Held-out test MSE and salience of the entropy map against cumulative path length, with the scene's reference levels where known: the test data's variance (predicting the mean), the ceiling (the model trained offline to convergence on a dense raster) and the noise floor (two passes of the test raster with independent noise).",
        "timing": "Timing: planner solve time, training steps and loss, duty cycle, wall time and samples per episode.",
    }
    for name, path in figures.items():
        parts.append(f"<h2>{name.capitalize()}</h2><p>{html.escape(captions.get(name, ''))}</p>{_img(path, name)}")
    if metrics:
        head = "".join(f"<th>{html.escape(k)}</th>" for k in keys)
        rows = "".join("<tr>" + "".join(f"<td>{_fmt(m.get(k))}</td>" for k in keys) + "</tr>" for m in metrics)
        parts.append(f"<h2>Metrics per episode</h2><table><tr>{head}</tr>{rows}</table>")
    log_lines = run.log_text.splitlines()[-40:]
    if log_lines:
        parts.append("<h2>Log (last lines)</h2><pre>" + html.escape("\n".join(log_lines)) + "</pre>")
    parts.append("</body></html>")
    return "\n".join(parts)


def make_report(run_dir: str | Path, out_dir: str | Path | None = None) -> Path:
    """Write scene.png, episodes.png, mse.png, timing.png and report.html (self-contained) into
    `out_dir` (default RUN_DIR/report) and return the path of the HTML page."""
    import matplotlib

    matplotlib.use("Agg")
    run = load(run_dir)
    out = Path(out_dir) if out_dir is not None else run.path / "report"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"cannot write the report to {out}: {exc.strerror or exc}") from exc
    figures = {"scene": figure_scene(run, out / "scene.png")}
    figures["episodes"], sources = figure_episodes(run, out / "episodes.png")
    figures["mse"] = figure_mse(run, out / "mse.png")
    figures["timing"] = figure_timing(run, out / "timing.png")
    page = out / "report.html"
    page.write_text(_html(run, figures, sources), encoding="utf-8")
    return page
