"""A bound of another kind (docs/science.md §28): the `active` run planning on where its model
is wrong now, read off the test pass.

§25's oracle planned on the scene's true feature mask: a target that knows where the features
are, but stays the same from episode to episode. It did no better than the entropy map, and §25
left open a target of another kind. This one changes as the model learns. From episode 1 on,
each plan's target is the current model's error on the test pass (its conditional MSE, window by
window, both directions), averaged over the windows in each cell of the loop's grid, less the
scene's noise floor (the part no model can remove), clipped at zero, and turned into a target
the way the entropy map is (`target_from_entropy`, the loop's exploration floor or `--floor`).
So it sends the sensor where the error above the noise is largest at the moment of planning,
which is what the feature-cell MSE scores. The model still trains online on what the sensor
reads, the entropy map is still computed and reported, and the run is scored on the same test
pass. It is a diagnostic, not a strategy: no deployment has the scene's test pass while it
explores. An estimate of the same map from the loop's own fresh samples (their error before the
model trains on them) is the strategy it would point to: a noisier estimate of the same map,
not expected to do better than this oracle.

    python results/error-oracle/run.py --scene leaf --protocol path --budget 12000 \\
        --seeds 1,2,3 --config results/replicate/study.toml --out runs/error-oracle/12m

It prints one JSON line per run: the fields of `results/oracle/run.py`, and for each episode of
the run the share of the mass of the target it was planned on on the feature cells
(`feature_share_by_plan`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from active_variant import ENTROPY_TARGET, add_floor, arguments, run_seeds, variant_name

from hapctl.loop import engine
from hapctl.model import conditional_mse, target_from_entropy


def cell_means(values: np.ndarray, xy: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The mean of `values` over the points `xy` (N, 2) in each cell of the grid whose cell
    centres are `xs`, `ys` (rows = y, as the loop's grids); cells without a point get the mean
    of all."""
    def index(centres: np.ndarray, v: np.ndarray) -> np.ndarray:
        edges = (centres[1:] + centres[:-1]) / 2
        return np.searchsorted(edges, v)

    flat = index(ys, xy[:, 1]) * len(xs) + index(xs, xy[:, 0])
    n = np.bincount(flat, minlength=len(xs) * len(ys))
    total = np.bincount(flat, weights=values, minlength=len(xs) * len(ys))
    out = np.where(n > 0, total / np.maximum(n, 1), float(np.mean(values)))
    return out.reshape(len(ys), len(xs))


def error_target(floor: float | None,
                 mask: list[np.ndarray]) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """`Explorer.current_target` planning on the model's error above the noise floor on the test
    pass, cell by cell; keeps the loop's feature mask in `mask` for the shares read after the
    run."""

    def current_target(self: engine.Explorer, x_recent: np.ndarray | None,
                       c_recent: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        target, ent = ENTROPY_TARGET(self, x_recent, c_recent)  # the entropy map, as reported
        if not mask:
            mask.append(np.asarray(self.parts.features, dtype=bool))
        if self.parts.trainer.n_samples == 0:  # episode 0: the uniform plan, as every strategy's
            return target, ent
        ts, ref = self.parts.testset, self.parts.references
        x, c = ts.x(self.tare.normalise), ts.conditions(self.motion)
        err = np.asarray(conditional_mse(self.parts.trainer.served_model, x, c, reduction="none"))
        excess = np.clip(cell_means(err, np.asarray(c[:, :2]), self.xs, self.ys) - ref.noise_floor,
                         0.0, None)
        share = self.cfg.exploration_floor if floor is None else floor
        return target_from_entropy(excess, floor=share), ent

    return current_target


def feature_shares(run_dir: Path, mask: np.ndarray) -> list[float]:
    """Each episode's target (as planned on, from the run store) mass on the feature cells."""
    return [round(float(np.load(p)[mask].sum()), 3)
            for p in sorted(run_dir.glob("episodes/*/target.npy"))]


def main() -> None:
    ap = arguments(__doc__.split("\n\n")[0])
    add_floor(ap, "on the lower half of the map")
    args = ap.parse_args()
    name = variant_name("error-oracle", args.floor)
    mask: list[np.ndarray] = []

    def fresh() -> Callable[..., tuple[np.ndarray, np.ndarray]]:
        mask.clear()
        return error_target(args.floor, mask)

    run_seeds(args, name, fresh, {"floor": args.floor},
              after=lambda out: {"feature_share_by_plan": feature_shares(out, mask[0])})


if __name__ == "__main__":
    main()
