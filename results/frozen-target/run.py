"""Does the entropy target earn its lead by changing as the model learns? (docs/science.md §26)

`active` with its target frozen: from episode `--freeze + 1` on, every plan is made on the target
of episode `--freeze` (the entropy map of the model as it was then), while the model goes on
training and the entropy map is still computed and reported as every run's. Everything else is
the loop's. It separates the two things §25 found the true feature mask lacks: a target that is
uneven within the features (the frozen one still is) and one that follows the model (the frozen
one no longer does).

    python results/frozen-target/run.py --scene leaf --protocol path --budget 12000 --seeds 1,2,3 \\
        --config results/replicate/study.toml --out runs/frozen/12m

It prints one JSON line per run, the fields of `results/oracle/run.py`.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from active_variant import ENTROPY_TARGET, arguments, run_seeds

from hapctl.loop import engine


def frozen_target(freeze: int) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """`Explorer.current_target` that returns, from episode `freeze` + 1 on, the target it made
    for episode `freeze`. With data, `Explorer.run` calls it twice an episode: at the plan lead
    for the next episode's plan, then after the episode for its map (the last episode plans
    nothing), so the n-th call with data (n odd) makes the target of episode (n + 1) / 2."""
    kept: dict[int, np.ndarray] = {}
    calls = {"n": 0}

    def current_target(self: engine.Explorer, x_recent: np.ndarray | None,
                       c_recent: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        target, ent = ENTROPY_TARGET(self, x_recent, c_recent)  # the entropy map, as reported
        if self.parts.trainer.n_samples == 0:
            return target, ent
        calls["n"] += 1
        if calls["n"] % 2 == 0:  # the map after an episode: not planned on
            return target, ent
        episode = (calls["n"] + 1) // 2
        if episode == freeze:
            kept[0] = target.copy()
        if episode > freeze:
            return kept[0].copy(), ent
        return target, ent

    return current_target


def main() -> None:
    ap = arguments(__doc__.split("\n\n")[0])
    ap.add_argument("--freeze", type=int, default=2, help="the episode whose target is kept (>= 1)")
    args = ap.parse_args()
    if args.freeze < 1:
        ap.error("--freeze: must be an episode with a model, >= 1")
    run_seeds(args, f"frozen{args.freeze}", lambda: frozen_target(args.freeze), {"freeze": args.freeze})


if __name__ == "__main__":
    main()
