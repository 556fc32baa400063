"""The default's six cells with the tags timed by their arrivals (results/consolidation/warm, the
same machine) and by the camera's stamps (this folder): active over the random walk per seed and
in the median, each run's change, and the label error of every episode.

    python results/camera-clock/compare.py
"""

from __future__ import annotations

import csv
import statistics
from pathlib import Path

HERE = Path(__file__).resolve().parent
OLD = HERE.parent / "consolidation" / "warm"


def runs(path: Path) -> dict[tuple[str, str, int], dict[str, str]]:
    return {(r["scene"], r["strategy"], int(r["seed"])): r for r in csv.DictReader(open(path))}


def labels(path: Path) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for r in csv.DictReader(open(path)):
        out.setdefault(r["run_id"], []).append(float(r["label_error_rms_mm"]))
    return out


def ratios(rows: dict, scene: str) -> list[float]:
    return [float(rows[(scene, "active", s)]["feature_mse"]) / float(rows[(scene, "random", s)]["feature_mse"])
            for s in (1, 2, 3)]


def main() -> None:
    for cell in ("12m", "205s"):
        old, new = runs(OLD / f"{cell}-runs.csv"), runs(HERE / f"{cell}-runs.csv")
        lo, ln = labels(HERE / f"{cell}-labels-arrival.csv"), labels(HERE / f"{cell}-labels.csv")
        print(f"== {cell}")
        for scene in sorted({k[0] for k in new}):
            a, b = ratios(old, scene), ratios(new, scene)
            print(f"{scene:18s} active/random by arrival {[round(r, 3) for r in a]} median {statistics.median(a):.3f}; "
                  f"by stamp {[round(r, 3) for r in b]} median {statistics.median(b):.3f}")
            for strat in ("active", "random"):
                ch = [float(new[(scene, strat, s)]["feature_mse"]) / float(old[(scene, strat, s)]["feature_mse"])
                      for s in (1, 2, 3)]
                print(f"    {strat:6s} feature-cell MSE by stamp / by arrival {[round(c, 3) for c in ch]}")
        eo = [e for v in lo.values() for e in v]
        en = [e for v in ln.values() for e in v]
        print(f"label error, {len(en)} episodes: by stamp median {statistics.median(en):.3f} max {max(en):.3f} mm; "
              f"by arrival ({len(eo)}) median {statistics.median(eo):.3f} max {max(eo):.3f} mm")


if __name__ == "__main__":
    main()
