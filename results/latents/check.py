"""Does it matter which latents the entropy map averages over? (docs/science.md §16)

For every episode but the last of a stored run: the planner's target (`target_from_entropy`,
floor 0.05) from the entropy map averaged over 8 latents from the posteriors of the episode's
own samples (the loop's rule and the paper's: latents from the preceding round), over 8 draws
from the prior N(0, I), and at z = 0; the total-variation distance between them, beside the
latent's KL and the distance between the target the loop planned the next episode on (made
mid-episode) and the one recomputed from the episode's final model.

    python results/latents/check.py RUN   # RUN: a study run's folder, e.g. from results/replicate
"""

import sys
from pathlib import Path

import numpy as np

from hapctl.loop.engine import grid_axes
from hapctl.model import entropy_map, latents_from_data, target_from_entropy
from hapctl.model.entropy import prior_latents
from hapctl.runs import load
from hapctl.study.diagnostics import latent_kl, model_from_checkpoint, sample_conditions


def tv(p: np.ndarray, q: np.ndarray) -> float:
    return 0.5 * float(np.abs(p - q).sum())


def main(path: Path) -> None:
    run = load(path / "store" if (path / "store").is_dir() else path)
    xs, ys = grid_axes(tuple(run.scene_meta["workspace_mm"]), int(run.config.get("loop", {}).get("entropy_cells", 50)))
    rng = np.random.default_rng(0)
    print("| episode | KL (nats) | round / prior | round / z = 0 | planned next / recomputed |")
    print("|---|---|---|---|---|")
    for ep, nxt in zip(run.episodes[:-1], run.episodes[1:], strict=True):
        model = model_from_checkpoint(ep.checkpoint or b"", f"episode {ep.index}")
        x, c = sample_conditions(ep.samples, model.config.motion_condition)
        dim = model.config.latent_dim
        target = {name: target_from_entropy(entropy_map(model, xs, ys, z), floor=0.05) for name, z in (
            ("round", latents_from_data(model, x, c, 8, rng)), ("prior", prior_latents(8, dim, rng)),
            ("zero", np.zeros((1, dim), np.float32)))}
        planned = tv(nxt.target, target["round"]) if nxt.target is not None else float("nan")
        print(f"| {ep.index} | {latent_kl(model, x, c):.4f} | {tv(target['round'], target['prior']):.4f} | "
              f"{tv(target['round'], target['zero']):.4f} | {planned:.3f} |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python results/latents/check.py RUN")
    main(Path(sys.argv[1]))
