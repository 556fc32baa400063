"""Where the three model-based targets put their mass (docs/science.md §22): for each stored run,
its final model's entropy map (the paper's `active`), epistemic spread (`epistemic`) and
information map (`information`) on the loop's grid, each turned into a target with the loop's
exploration floor, and for each: the salience AUC of the map, the share of the target's mass on
the feature cells, the share on its top 10 % of cells, and its correlation with the other maps.

    python results/information/maps.py RUN [RUN ...]   # run folders of `hapctl study` or `sim run`

The entropy map averages over latents drawn from the prior (seed 0), not over the latents of the
run's last round as the loop's does, so its AUC can differ a little from the run's own figure.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hapctl.loop.engine import grid_axes
from hapctl.loop.salience import salience_auc
from hapctl.model import (
    entropy_map,
    epistemic_map,
    information_map,
    prior_latents,
    target_from_entropy,
)
from hapctl.study.diagnostics import load_sim_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+")
    for path in ap.parse_args().runs:
        _, scene, cfg, model, _ = load_sim_run(path)
        lc = cfg.loop
        xs, ys = grid_axes(model.config.workspace_mm, lc.entropy_cells)
        gx, gy = np.meshgrid(xs, ys)
        feat = scene.feature_map().sample(gx, gy, "salient", radius_mm=lc.feature_radius_mm)
        z = prior_latents(lc.latents, model.config.latent_dim, np.random.default_rng(0))
        h = entropy_map(model, xs, ys, z)
        e = epistemic_map(model, xs, ys, lc.epistemic_passes, 0)
        maps = {"entropy": h, "epistemic": e, "information": information_map(h, e, model.config.data_dim)}
        print(f"{path.name} (feature cells: {feat.mean():.3f} of the grid)")
        for name, m in maps.items():
            t = target_from_entropy(m, floor=lc.exploration_floor)
            top = np.sort(t.ravel())[::-1][: t.size // 10].sum()
            corr = ", ".join(f"{other} {np.corrcoef(m.ravel(), o.ravel())[0, 1]:+.2f}"
                             for other, o in maps.items() if other != name)
            print(f"  {name:11s} AUC {salience_auc(m, feat):.3f}  mass on features {t[feat].sum():.3f}  "
                  f"on the top 10 % {top:.3f}  correlation: {corr}")


if __name__ == "__main__":
    main()
