"""Where a run's samples go and where its final model errs, by region of the feature cells and by
the direction of travel against the edges (docs/science.md §26).

The edges' normals are the gradient of the scene's objects and heights, smoothed over 1.5 mm; a
window or sample "crosses" an edge when |cos| of the angle between its velocity and the normal
exceeds 0.7 and runs "along" it below 0.3, counted where the gradient is above its median over the
scene (the edges proper). The regions of the feature cells: within 2.5 mm of an edge, inside an
object farther from its edges ("interior"), and the rest of the 5 mm band ("outer": bare token
2.5-5 mm from an object).

    python results/heading/directions.py RUN [RUN ...]   # study run folders (with store/)
    python results/heading/directions.py --episodes RUN [RUN ...]

One JSON line per run: the samples' shares and directions, and the feature-cell test MSE of the
final model (x 1e-4) by region and direction, on the test pass the run was scored on. With
--episodes, one line per episode instead: the samples of the run up to the end of that episode,
and that episode's model (docs/science.md §27).
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter

from hapctl.loop.tare import Tare
from hapctl.loop.testset import sim_testset, stored_noise_stream
from hapctl.model.evaluate import conditional_mse
from hapctl.study.diagnostics import load_sim_run, model_from_checkpoint, sample_conditions

SMOOTH_MM = 1.5
CROSS, ALONG = 0.7, 0.3


class Edges:
    """The scene's edge normals on its grid, and the regions of its feature cells."""

    def __init__(self, scene: Any, radius_mm: float) -> None:
        self.fm = scene.feature_map()
        field = (self.fm.labels > 0) + scene.height_mm / max(float(scene.height_mm.max()), 1e-9)
        self.gy, self.gx = np.gradient(gaussian_filter(field.astype(float), SMOOTH_MM / scene.cell_mm))
        g = np.hypot(self.gx, self.gy)
        self.threshold = float(np.median(g[g > 1e-6]))
        self.radius_mm = radius_mm

    def _cells(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fm, (ny, nx) = self.fm, self.gx.shape
        j = np.clip(np.floor((p[:, 0] - fm.origin_mm[0]) / fm.cell_mm).astype(int), 0, nx - 1)
        i = np.clip(np.floor((p[:, 1] - fm.origin_mm[1]) / fm.cell_mm).astype(int), 0, ny - 1)
        return i, j

    def directions(self, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(on an edge proper, crossing it, running along it) for positions p and velocities v."""
        i, j = self._cells(p)
        gx, gy = self.gx[i, j], self.gy[i, j]
        g = np.hypot(gx, gy)
        speed = np.hypot(v[:, 0], v[:, 1])
        on = (g > self.threshold) & (speed > 5.0)
        cos = np.abs(gx * v[:, 0] + gy * v[:, 1]) / np.maximum(g * speed, 1e-12)
        return on, on & (cos > CROSS), on & (cos < ALONG)

    def regions(self, p: np.ndarray) -> dict[str, np.ndarray]:
        x, y = p[:, 0], p[:, 1]
        feature = self.fm.sample(x, y, "salient", self.radius_mm)
        near = self.fm.sample(x, y, "edges", 2.5)
        interior = self.fm.sample(x, y, "objects") & ~near
        return {"near_edge": near, "interior": interior, "outer": feature & ~near & ~interior,
                "flat": ~feature}


def describe(path: str, episodes: bool = False) -> list[dict[str, Any]]:
    """The run's line, or with `episodes` one line per episode (its model, the samples so far).
    The scene's edges, the test pass and its windows' regions are the run's, found once."""
    run, scene, cfg, model, tare = load_sim_run(path)
    lc = cfg.loop
    edges = Edges(scene, lc.feature_radius_mm)
    # the samples the model trained on, with the velocities it took, episode by episode
    conds = [sample_conditions(ep.samples, True)[1].astype(float) for ep in run.episodes]
    # the feature cells of the test pass the run was scored on, by region and direction
    axes = str(run.config.get("loop", {}).get("test_axes", "x"))
    ts = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, lc.feature_radius_mm,
                     axes, noise_seed=stored_noise_stream(run.config))
    f = ts.feature
    p = ts.c[f]
    parts = {"all": np.ones(len(p), bool), **edges.regions(p)}
    parts.pop("flat")
    _, cross, along = edges.directions(p, ts.velocity()[f])
    parts.update(crossing=cross, along=along)

    def line(model: Any, tare: Any, n_episodes: int, episode: int | None) -> dict[str, Any]:
        out: dict[str, Any] = {"run": path.rstrip("/").split("/")[-1]}
        if episode is not None:
            out["episode"] = episode
        c = np.concatenate(conds[:n_episodes])
        for name, mask in edges.regions(c[:, :2]).items():
            out[f"samples_{name}"] = round(float(mask.mean()), 3)
        on, cross, along = edges.directions(c[:, :2], c[:, 2:4])
        out["samples_on_edges"] = int(on.sum())
        out["samples_crossing"] = round(float(cross.sum() / max(on.sum(), 1)), 3)
        out["samples_along"] = round(float(along.sum() / max(on.sum(), 1)), 3)
        err = np.asarray(conditional_mse(model, ts.x(tare.normalise)[f],
                                         ts.conditions(model.config.motion_condition)[f], reduction="none"))
        for name, mask in parts.items():
            out[f"test_{name}"] = round(float(err[mask].mean()) * 1e4, 3)
            out[f"test_n_{name}"] = int(mask.sum())
        return out

    if not episodes:
        return [line(model, tare, len(run.episodes), None)]
    return [line(model_from_checkpoint(ep.checkpoint, f"{path} episode {ep.index}"),
                 Tare.from_mapping(ep.alignment["tare"]), k + 1, ep.index)
            for k, ep in enumerate(run.episodes) if ep.checkpoint is not None]


if __name__ == "__main__":
    args = sys.argv[1:]
    per_episode = "--episodes" in args
    for arg in (a for a in args if a != "--episodes"):
        for line in describe(arg, per_episode):
            print(json.dumps(line), flush=True)
