"""Paired per-seed ratios of feature-cell MSE against the random walk across the study
directories of this folder (same scenes, seeds, budgets and code; each scored with
[loop] test_axes = "xy").

    python results/direction-balanced/compare.py   # from the project's root
"""

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
ARMS = {"lawnmower": "active, lanes along x", "tour": "active, tour guess", "alternate": "active, lanes alternate"}


def rows() -> dict[tuple[str, str, str, int], dict[str, str]]:
    out = {}
    for folder, label in ARMS.items():
        for r in csv.DictReader((HERE / folder / "results.csv").open()):
            arm = label if r["strategy"] == "active" else r["strategy"]
            out[(r["scene"], r["protocol"], arm, int(r["seed"]))] = r
    return out


def main() -> None:
    rs = rows()
    print("| scene | protocol | arm | feature MSE (1e-4), median | speed (mm/s) | time (s) | AUC | / random, per seed | median |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scene, protocol, arm in sorted({k[:3] for k in rs}):
        seeds = sorted(k[3] for k in rs if k[:3] == (scene, protocol, arm))
        r = [rs[(scene, protocol, arm, s)] for s in seeds]
        fm = [float(x["feature_mse"]) for x in r]
        ratio = [float(x["feature_mse"]) / float(rs[(scene, protocol, "random", s)]["feature_mse"]) for s, x in zip(seeds, r, strict=True)]
        print(f"| {scene} | {protocol} | {arm} | {1e4 * np.median(fm):.3f} | "
              f"{np.median([float(x['mean_speed_mm_s']) for x in r]):.0f} | {np.median([float(x['time_s']) for x in r]):.0f} | "
              f"{np.median([float(x['salience_auc']) for x in r]):.3f} | {', '.join(f'{v:.2f}' for v in ratio)} | {np.median(ratio):.2f} |")


if __name__ == "__main__":
    main()
