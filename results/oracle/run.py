"""A bound on what any target could give the paper's loop (docs/science.md §25): the `active`
run with its target replaced by one that knows where the scene's features are.

From episode 1 on, the loop plans every episode on the scene's true feature mask on its grid
(the cells within `[loop] feature_radius_mm` of an edge or object, the cells the feature-cell MSE
is scored on), turned into a target the way the entropy map is (`target_from_entropy`, the same
exploration floor, or `--floor`: the share of the mass left off the features). Everything else is the loop's: the model still trains online on what the
sensor reads, the entropy map is still computed and reported, and the run is scored on the same
test pass. It is a diagnostic, not a strategy: no real scene tells the loop where its features
are. A target as concentrated on the features as this one is the most any salience map could
give; if the oracle misses a bar, no better map of the same model reaches it.

    python results/oracle/run.py --scene leaf --protocol path --budget 12000 --seeds 1,2,3 \\
        --config results/replicate/study.toml --out runs/oracle/12m

It prints one JSON line per run (the study's row fields that `both_strategies.py` reads are the
run's summary: `test_cond_mse_features`, `salience_auc`, `path_mm`, ...).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from active_variant import ENTROPY_TARGET, add_floor, arguments, run_seeds, variant_name

from hapctl.loop import engine
from hapctl.model import target_from_entropy


def oracle_target(floor: float | None) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """`Explorer.current_target` planning on the true feature mask, with `floor` of the mass off
    the features (None: the loop's exploration floor)."""

    def current_target(self: engine.Explorer, x_recent: np.ndarray | None,
                       c_recent: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        target, ent = ENTROPY_TARGET(self, x_recent, c_recent)  # the entropy map, as reported
        if self.parts.trainer.n_samples == 0:  # episode 0: the uniform plan, as every strategy's
            return target, ent
        truth = np.asarray(self.parts.features, dtype=float)
        share = self.cfg.exploration_floor if floor is None else floor
        return target_from_entropy(truth, floor=share), ent

    return current_target


def main() -> None:
    ap = arguments(__doc__.split("\n\n")[0])
    add_floor(ap, "off the features")
    args = ap.parse_args()
    run_seeds(args, variant_name("oracle", args.floor), lambda: oracle_target(args.floor),
              {"floor": args.floor})


if __name__ == "__main__":
    main()
