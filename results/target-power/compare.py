"""A tempered entropy target with the loop's planning (`[loop] target_power = 2`, this folder's
studies, active only) against the loop's default (`../speed-floor/fine`, power 1) and the random
walk (`../speed-floor/random`): the same scenes, seeds, budgets and test. Per-seed feature-cell
MSE, its ratios, and the ratio on the error above the noise floor.

    python results/target-power/compare.py   # from the project's root
"""

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
ARMS = {"power 2": (HERE, "active"), "default": (HERE.parent / "speed-floor" / "fine", "active"),
        "random": (HERE.parent / "speed-floor" / "random", "random")}


def rows() -> dict[tuple[str, str, str, int], dict[str, str]]:
    out = {}
    for arm, (where, strategy) in ARMS.items():
        for path in sorted(where.glob("*/results.csv")):
            for r in csv.DictReader(path.open()):
                if r["strategy"] == strategy:
                    out[(r["scene"], r["protocol"], arm, int(r["seed"]))] = r
    return out


def main() -> None:
    rs = rows()
    print("| scene | protocol | power 2 (1e-4) | default | power 2 / default | power 2 / random | median | "
          "above the floor / random, median | speed (mm/s) | AUC |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, protocol in sorted({k[:2] for k in rs if k[2] == "power 2"}):
        seeds = [s for s in (1, 2, 3) if all((scene, protocol, a, s) in rs for a in ARMS)]
        f = {a: [float(rs[(scene, protocol, a, s)]["feature_mse"]) for s in seeds] for a in ARMS}
        e = {a: [float(rs[(scene, protocol, a, s)]["explained_features"]) for s in seeds] for a in ARMS}
        mine = [rs[(scene, protocol, "power 2", s)] for s in seeds]
        q = [x / y for x, y in zip(f["power 2"], f["random"], strict=True)]
        above = [(1 - x) / (1 - y) for x, y in zip(e["power 2"], e["random"], strict=True)]
        print(f"| {scene} | {protocol} | {', '.join(f'{1e4 * v:.3f}' for v in f['power 2'])} | "
              f"{', '.join(f'{1e4 * v:.3f}' for v in f['default'])} | "
              f"{', '.join(f'{x / y:.2f}' for x, y in zip(f['power 2'], f['default'], strict=True))} | "
              f"{', '.join(f'{v:.2f}' for v in q)} | {np.median(q):.2f} | {np.median(above):.2f} | "
              f"{np.median([float(r['mean_speed_mm_s']) for r in mine]):.0f} | "
              f"{', '.join(r['salience_auc'][:5] for r in mine)} |")


if __name__ == "__main__":
    main()
