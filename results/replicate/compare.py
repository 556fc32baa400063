"""The loop's default run again on a second machine (seeds 1-3) and on three more seeds (4-6),
on the three cells that miss the bar (docs/science.md §16). Per seed: feature-cell MSE of active
and of the random walk, x 1e-4, and active / random; medians over seeds 1-3 (the bar's) and over
seeds 1-6 of this machine. The studies are read with `../one_change.py`'s `rows`.

    python results/replicate/compare.py   # from the project's root
"""

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from one_change import rows  # noqa: E402

CELLS = [("leaf", "path"), ("leaf", "time"), ("leather_triangles", "time")]


def both(active: Path, random: Path) -> dict:
    """Each strategy's runs from its folder of studies, keyed (scene, protocol, strategy, seed)."""
    return rows({"active": (active, "active"), "random": (random, "random")})


def ratios(runs: dict, scene: str, protocol: str, seeds: range) -> list[tuple[float, float, float, float]]:
    """Per seed: active and random (x 1e-4), active / random, and that ratio on the error above
    the noise floor ((1 - explained) of active over the random walk's; docs/science.md §14)."""
    out = []
    for s in seeds:
        a, r = runs.get((scene, protocol, "active", s)), runs.get((scene, protocol, "random", s))
        if a is not None and r is not None:
            fa, fr = float(a["feature_mse"]), float(r["feature_mse"])
            above = (1 - float(a["explained_features"])) / (1 - float(r["explained_features"]))
            out.append((1e4 * fa, 1e4 * fr, fa / fr, above))
    return out


def main() -> None:
    first = both(HERE.parent / "speed-floor" / "fine", HERE.parent / "speed-floor" / "random")
    here = {**both(HERE / "seeds-1-3", HERE / "seeds-1-3"), **both(HERE / "seeds-4-6", HERE / "seeds-4-6")}
    print("| scene | protocol | machine, seeds | active (1e-4) | random (1e-4) | active / random | median | "
          "above the floor, median |")
    print("|---|---|---|---|---|---|---|---|")
    for scene, protocol in CELLS:
        for label, runs, seeds in (("first, 1-3 (§12)", first, range(1, 4)), ("second, 1-3", here, range(1, 4)),
                                   ("second, 4-6", here, range(4, 7)), ("second, 1-6", here, range(1, 7))):
            rs = ratios(runs, scene, protocol, seeds)
            if not rs:
                continue
            print(f"| {scene} | {protocol} | {label} | {', '.join(f'{a:.3f}' for a, *_ in rs)} | "
                  f"{', '.join(f'{r:.3f}' for _, r, *_ in rs)} | "
                  f"{', '.join(f'{q:.2f}' for *_, q, _ in rs)} | {np.median([q for *_, q, _ in rs]):.2f} | "
                  f"{np.median([f for *_, f in rs]):.2f} |")


if __name__ == "__main__":
    main()
