"""Paired per-seed ratios of feature-cell MSE across the study directories of this folder
(same scenes, seeds and budgets, each scored with [loop] test_axes = "xy"; README.md says at
which commits): the speed floor with the fine KL measure (`fine`), the speed floor alone, the arm
with neither (`default`: the loop's default before the fine measure), each against the random
walk, and each change against the arm it changes; the same ratios on the error above the noise
floor; and how every strategy's test MSE falls.

    python results/speed-floor/compare.py   # from the project's root
"""

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
ARMS = ("fine", "floor", "default", "random")
CHANGES = (("floor", "default"), ("fine", "floor"), ("fine", "default"))


def rows() -> dict[tuple[str, str, str, int], dict[str, str]]:
    out = {}
    for arm in ARMS:
        for path in sorted((HERE / arm).glob("*/results.csv")):  # 12m, time, 12m-acrylic
            for r in csv.DictReader(path.open()):
                out[(r["scene"], r["protocol"], arm, int(r["seed"]))] = r
    return out


def ratio(rs, scene, protocol, a, b, seeds) -> list[float]:
    return [float(rs[(scene, protocol, a, s)]["feature_mse"]) / float(rs[(scene, protocol, b, s)]["feature_mse"])
            for s in seeds if (scene, protocol, a, s) in rs and (scene, protocol, b, s) in rs]


def main() -> None:
    rs = rows()
    print("| scene | protocol | arm | feature MSE (1e-4) per seed | speed (mm/s) | time (s) | path (m) | AUC | / random, per seed | median |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, protocol, arm in sorted({k[:3] for k in rs}, key=lambda k: (k[0], k[1], ARMS.index(k[2]))):
        seeds = sorted(k[3] for k in rs if k[:3] == (scene, protocol, arm))
        r = [rs[(scene, protocol, arm, s)] for s in seeds]

        def med(key: str, r: list = r) -> float:
            return float(np.median([float(x[key]) for x in r]))

        q = ratio(rs, scene, protocol, arm, "random", seeds) if arm != "random" else []
        fm = ", ".join(f"{1e4 * float(x['feature_mse']):.3f}" for x in r)
        print(f"| {scene} | {protocol} | {arm} | {fm} | "
              f"{med('mean_speed_mm_s'):.0f} | {med('time_s'):.0f} | {med('path_mm') / 1000:.1f} | "
              f"{med('salience_auc'):.3f} | {', '.join(f'{v:.2f}' for v in q) or '-'} | "
              f"{f'{np.median(q):.2f}' if q else '-'} |")
    print()
    print("| scene | protocol | change | per seed | median |")
    print("|---|---|---|---|---|")
    for scene, protocol in sorted({k[:2] for k in rs}):
        for a, b in CHANGES:
            q = ratio(rs, scene, protocol, a, b, (1, 2, 3))
            if q:
                print(f"| {scene} | {protocol} | {a} / {b} | {', '.join(f'{v:.2f}' for v in q)} | {np.median(q):.2f} |")


def above_floor() -> None:
    """Active / random on the feature cells' error above the noise floor, per seed: (mse -
    noise_floor) of each, from `explained_features` = (test_var - mse) / (test_var -
    noise_floor). A seed's test set, and so its test_var and noise_floor, is the same for every
    strategy, so the ratio is (1 - explained_active) / (1 - explained_random)."""
    rs = rows()
    print()
    print("| scene | protocol | arm | whole error / random, per seed | median | above the floor / random, per seed | median |")
    print("|---|---|---|---|---|---|---|")
    for scene, protocol, arm in sorted({k[:3] for k in rs if k[2] != "random"},
                                       key=lambda k: (k[0], k[1], ARMS.index(k[2]))):
        seeds = [s for s in (1, 2, 3) if (scene, protocol, arm, s) in rs and (scene, protocol, "random", s) in rs]
        whole = ratio(rs, scene, protocol, arm, "random", seeds)
        above = [(1 - float(rs[(scene, protocol, arm, s)]["explained_features"]))
                 / (1 - float(rs[(scene, protocol, "random", s)]["explained_features"])) for s in seeds]
        if above:
            print(f"| {scene} | {protocol} | {arm} | {', '.join(f'{v:.2f}' for v in whole)} | {np.median(whole):.2f} | "
                  f"{', '.join(f'{v:.2f}' for v in above)} | {np.median(above):.2f} |")


def learning() -> None:
    """Every run's last episode's test MSE over its first, the worst over seeds, per strategy
    and scene: the studies of every arm, and of `strategies/` (uniform, epistemic and raster
    with the loop's default since §12)."""
    worst: dict[tuple[str, str, str, str], float] = {}
    for path in sorted(HERE.glob("*/*/results.csv")):
        for r in csv.DictReader(path.open()):
            t = [float(v) for v in r["test_mse_by_episode"].split()]
            arm = path.parent.parent.name if r["strategy"] == "active" else r["strategy"]
            key = (arm, r["scene"], r["protocol"], path.parent.name)
            worst[key] = max(worst.get(key, 0.0), t[-1] / t[0])
    print()
    print("| arm or strategy | scene | protocol | study | test MSE last / first, worst seed |")
    print("|---|---|---|---|---|")
    for (arm, scene, protocol, study), v in sorted(worst.items()):
        print(f"| {arm} | {scene} | {protocol} | {study} | {v:.2f} |")


if __name__ == "__main__":
    main()
    above_floor()
    learning()
