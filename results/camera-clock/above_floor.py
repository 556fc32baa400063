"""Active over the random walk on the feature cells' error above the noise floor, per seed and in
the median, for the default's runs of §33 (docs/science.md §33, §14's reading of the bar).

Both strategies of a scene and seed share the test set and its reference levels, so the error
above the floor is (1 - explained_features) * (test_var_features - noise_floor_features), and the
ratio of two runs' excesses is (1 - explained_features_active) / (1 - explained_features_random):
the runs' CSVs are enough.

    python results/camera-clock/above_floor.py
"""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

HERE = Path(__file__).parent

for name in ("12m", "205s"):
    rows = {(r["scene"], r["strategy"], int(r["seed"])): r
            for r in csv.DictReader((HERE / f"{name}-runs.csv").open())}
    for scene in sorted({k[0] for k in rows}):
        ratios = [(1.0 - float(rows[scene, "active", s]["explained_features"]))
                  / (1.0 - float(rows[scene, "random", s]["explained_features"])) for s in (1, 2, 3)]
        print(f"{name:5s} {scene:18s} per seed {', '.join(f'{r:.3f}' for r in ratios)}"
              f"  median {statistics.median(ratios):.3f}")
