"""Would more samples in the ring around the objects close the gap? (docs/science.md §27)

§27 found that on leather_triangles at 205 s most of what active's model could still learn lies
in the outer band of the feature cells (bare token 2.5-5 mm from an object), which the entropy
target weighs about as much per unit of area as the edges themselves. This runs `active` with
the mass of its target on the outer band multiplied by `--gain` (then normalised again), from
the first episode with a model on; the regions are `results/heading/directions.py`'s, on the
loop's grid. Everything else is the loop's, and the run is scored on the same test pass. It is a
diagnostic, not a strategy: it reads where the scene's objects are, which no deployment knows.

    python results/outer-band/run.py --scene leather_triangles --protocol time --budget 205 \\
        --seeds 1,2,3 --config results/replicate/study.toml --out runs/outer-band/time

It prints one JSON line per run, the fields of `results/oracle/run.py`. The targets planned on
are in each run's store (`episodes/*/target.npy`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "heading"))
from active_variant import ENTROPY_TARGET, arguments, run_seeds
from directions import Edges

from hapctl.loop import engine
from sim.scenes import load_scene


def outer_band_target(scene_name: str, gain: float) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
    """`Explorer.current_target` with the entropy target's mass on the outer band times `gain`."""
    scene = load_scene(scene_name)
    mask: dict[int, np.ndarray] = {}

    def current_target(self: engine.Explorer, x_recent: np.ndarray | None,
                       c_recent: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        target, ent = ENTROPY_TARGET(self, x_recent, c_recent)  # the entropy map, as reported
        if self.parts.trainer.n_samples == 0:  # episode 0: the uniform plan, as every strategy's
            return target, ent
        if 0 not in mask:
            X, Y = np.meshgrid(self.xs, self.ys)  # rows = y, as the loop's grids
            p = np.stack([X.ravel(), Y.ravel()], axis=1)
            mask[0] = Edges(scene, self.cfg.feature_radius_mm).regions(p)["outer"].reshape(X.shape)
        out = target * np.where(mask[0], gain, 1.0)
        return out / out.sum(), ent

    return current_target


def main() -> None:
    ap = arguments(__doc__.split("\n\n")[0])
    ap.add_argument("--gain", type=float, default=2.0, help="the factor on the outer band's mass (> 0)")
    args = ap.parse_args()
    if not args.gain > 0:
        ap.error("--gain: must be positive")
    run_seeds(args, f"outer{args.gain:g}", lambda: outer_band_target(args.scene, args.gain),
              {"gain": args.gain})


if __name__ == "__main__":
    main()
