"""The loop's default on the test pass of its own noise (docs/science.md §19): per scene and
protocol, both strategies' feature-cell MSE per seed, active over the random walk, the same
models' ratio on the old test pass (the run's own stream, from `streams.jsonl`), active's worst
explained fraction on the feature cells and its median salience AUC, the worst last-over-first
test MSE of either strategy, and the worst label error of any episode.

    python results/test-noise/compare.py   # from the project's root
"""

import csv
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent


def main() -> None:
    rs = {}
    for path in sorted(HERE.glob("*/results.csv")):
        for r in csv.DictReader(path.open()):
            rs[(r["scene"], r["protocol"], r["strategy"], int(r["seed"]))] = r
    old, label = {}, {}
    for line in (HERE / "streams.jsonl").read_text().splitlines():
        d = json.loads(line)
        key = (d["scene"], d["protocol"], d["strategy"], d["seed"])
        old[key] = d["stream run"]["features_1e4"]
        label[key] = d["worst_label_error_rms_mm"]
    print("| scene | protocol | active (1e-4) | random | active / random | median | median on the run's stream | "
          "explained, features, active (worst) | AUC active (median) | test MSE last / first (worst) | "
          "label error (worst, mm) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for scene, protocol in sorted({k[:2] for k in rs}):
        seeds = [s for s in (1, 2, 3) if all((scene, protocol, st, s) in rs for st in ("active", "random"))]
        a = [float(rs[(scene, protocol, "active", s)]["feature_mse"]) for s in seeds]
        r = [float(rs[(scene, protocol, "random", s)]["feature_mse"]) for s in seeds]
        q = [x / y for x, y in zip(a, r, strict=True)]
        q_old = [old[(scene, protocol, "active", s)] / old[(scene, protocol, "random", s)] for s in seeds]
        runs = [rs[(scene, protocol, st, s)] for st in ("active", "random") for s in seeds]
        fall = max(float(x["test_mse_by_episode"].split()[-1]) / float(x["test_mse_by_episode"].split()[0])
                   for x in runs)
        expl = min(float(rs[(scene, protocol, "active", s)]["explained_features"]) for s in seeds)
        auc = np.median([float(rs[(scene, protocol, "active", s)]["salience_auc"]) for s in seeds])
        worst_label = max(label[(scene, protocol, st, s)] for st in ("active", "random") for s in seeds)
        print(f"| {scene} | {protocol} | {', '.join(f'{1e4 * v:.3f}' for v in a)} | "
              f"{', '.join(f'{1e4 * v:.3f}' for v in r)} | {', '.join(f'{v:.3f}' for v in q)} | "
              f"**{np.median(q):.3f}** | {np.median(q_old):.3f} | {expl:.2f} | {auc:.3f} | {fall:.2f} | "
              f"{worst_label:.2f} |")


if __name__ == "__main__":
    main()
