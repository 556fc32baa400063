"""How far is the default model from what the leaf's test windows hold? (docs/science.md §35)

Two checks on the test raster of a run's scene and seed, collected twice as
`../ceiling-bound/noiseless.py` does (the noisy pass the run was scored on, and the same pass
with the sensor's noise, glitches and drift walk off):

- the rank of the signal: the share of the noiseless windows' variance (57 values each) in their
  first r principal components, and what is left beyond them (x 1e-4 per value);
- a smoother that knows nothing but the lane: each of the 57 values of the noisy windows smoothed
  along its own lane of the raster by a Gaussian of s.d. `sigma` mm, scored against the
  noiseless windows. It is in-sample, as the fits of `../capacity/fits/` are, and pools nothing
  across lanes or directions.

Feature cells and all, x 1e-4. RUN as in `../ceiling-bound/noiseless.py`:

    python results/motion-gate/leaf_signal.py RUN
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "ceiling-bound"))
from training_sets import parse_run, run_arguments

from hapctl.loop.tare import Tare
from hapctl.loop.testset import sim_testset, stored_noise_stream

SIGMAS_MM = (0.3, 0.6, 1.0, 1.5, 2.0, 3.0)
RANKS = (1, 2, 3, 4, 6, 8, 12, 19)


def lanes(c: np.ndarray) -> list[np.ndarray]:
    """The raster's lanes as index runs: a new lane where the path jumps (more than 1.5 mm
    between windows) or its direction changes."""
    step = np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1)
    heading = np.sign(np.round(c[:, 2:4]))
    turn = np.abs(np.diff(heading, axis=0)).sum(axis=1) > 0
    return np.split(np.arange(len(c)), np.flatnonzero((step > 1.5) | turn) + 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    run_arguments(ap)
    _, run, scene, cfg, _ = parse_run(ap)
    lc = cfg.loop
    quiet = dataclasses.replace(cfg.sim, sensor=dataclasses.replace(
        cfg.sim.sensor, noise_counts=0.0, glitch_prob=0.0, drift_walk_counts=0.0))
    args = (lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, lc.feature_radius_mm, lc.test_axes)
    stream = stored_noise_stream(run.config)
    noisy, clean = sim_testset(scene, cfg.sim, *args, noise_seed=stream), sim_testset(scene, quiet, *args, noise_seed=stream)
    tare = Tare.from_mapping(run.episodes[-1].alignment["tare"])
    xn, xc = noisy.x(tare.normalise), clean.x(tare.normalise)
    f = noisy.feature
    c = noisy.conditions(True)

    out: dict[str, object] = {"windows": len(xn), "feature_windows": int(f.sum()),
                              "noise_features_1e4": round(float(((xn - xc)[f] ** 2).mean()) * 1e4, 4)}
    for name, m in (("features", f), ("all", np.ones(len(f), bool))):
        d = xc[m] - xc[m].mean(axis=0)
        share = np.linalg.svd(d, compute_uv=False) ** 2
        share /= share.sum()
        total = float((d**2).mean()) * 1e4
        out[f"rank_{name}"] = {r: {"share": round(float(share[:r].sum()), 4),
                                   "beyond_1e4": round(float(share[r:].sum()) * total, 4)} for r in RANKS}
    runs = lanes(c)
    out["lanes"] = len(runs)
    spacing = float(np.median(np.linalg.norm(np.diff(c[:, :2], axis=0), axis=1)))
    smooth = {}
    for sigma in SIGMAS_MM:
        s = np.empty_like(xn)
        for idx in runs:
            s[idx] = gaussian_filter1d(xn[idx], sigma / spacing, axis=0, mode="nearest") if len(idx) > 1 else xn[idx]
        smooth[sigma] = {"on_noiseless_features_1e4": round(float(((s - xc)[f] ** 2).mean()) * 1e4, 4),
                         "on_noiseless_all_1e4": round(float(((s - xc) ** 2).mean()) * 1e4, 4)}
    out["lane_smoother"] = smooth
    print(json.dumps(out))


if __name__ == "__main__":
    main()
