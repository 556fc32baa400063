"""The loop's default run again on a second machine (seeds 1-3) and on three more seeds (4-6),
on the three cells that miss the bar (docs/science.md §16). Per seed: feature-cell MSE of active
and of the random walk, x 1e-4, and active / random; medians over seeds 1-3 (the bar's) and over
seeds 1-6 of this machine.

    python results/replicate/compare.py   # from the project's root
"""

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
STORED = [HERE.parent / "speed-floor" / "fine", HERE.parent / "speed-floor" / "random"]
CELLS = [("leaf", "path", "12m"), ("leaf", "time", "time"), ("leather_triangles", "time", "time")]


def read(folders: list[Path], sub: str) -> dict[tuple[str, str, str, int], tuple[float, float]]:
    """(feature-cell MSE, explained on feature cells) per (scene, protocol, strategy, seed)."""
    out = {}
    for f in folders:
        path = f / sub / "results.csv"
        if path.is_file():
            for r in csv.DictReader(path.open()):
                out[(r["scene"], r["protocol"], r["strategy"], int(r["seed"]))] = (
                    float(r["feature_mse"]), float(r["explained_features"]))
    return out


def ratios(runs: dict[tuple[str, str, str, int], tuple[float, float]], scene: str, protocol: str,
           seeds: range) -> list[tuple[float, float, float, float]]:
    """Per seed: active and random (x 1e-4), active / random, and that ratio on the error above
    the noise floor ((1 - explained) of active over the random walk's; docs/science.md §14)."""
    rows = []
    for s in seeds:
        a, r = runs.get((scene, protocol, "active", s)), runs.get((scene, protocol, "random", s))
        if a is not None and r is not None:
            rows.append((1e4 * a[0], 1e4 * r[0], a[0] / r[0], (1 - a[1]) / (1 - r[1])))
    return rows


def main() -> None:
    print("| scene | protocol | machine, seeds | active (1e-4) | random (1e-4) | active / random | median | "
          "above the floor, median |")
    print("|---|---|---|---|---|---|---|---|")
    for scene, protocol, sub in CELLS:
        stored = ratios(read(STORED, sub), scene, protocol, range(1, 4))
        here = read([HERE / "seeds-1-3", HERE / "seeds-4-6"], sub)
        for label, rows in (("first, 1-3 (§12)", stored), ("second, 1-3", ratios(here, scene, protocol, range(1, 4))),
                            ("second, 4-6", ratios(here, scene, protocol, range(4, 7))),
                            ("second, 1-6", ratios(here, scene, protocol, range(1, 7)))):
            if not rows:
                continue
            print(f"| {scene} | {protocol} | {label} | {', '.join(f'{a:.3f}' for a, *_ in rows)} | "
                  f"{', '.join(f'{r:.3f}' for _, r, *_ in rows)} | "
                  f"{', '.join(f'{q:.2f}' for *_, q, _ in rows)} | {np.median([q for *_, q, _ in rows]):.2f} | "
                  f"{np.median([f for *_, f in rows]):.2f} |")


if __name__ == "__main__":
    main()
