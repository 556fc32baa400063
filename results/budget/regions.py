"""Active over the random walk by region of the feature cells, at every episode end of active's.

Reads the lines `results/heading/directions.py --episodes` prints for runs of both strategies
(one line per episode: that episode's model, by region) and the studies' `results.csv` (each
episode's budget). As `by_budget.py` does, the random walk's figure is interpolated at each of
active's episode ends, linearly in log MSE against the budget. Per seed, then the median.

    python results/heading/directions.py --episodes runs/default/time/runs/* > time.jsonl
    python results/budget/regions.py time.jsonl runs/default/time/results.csv
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from by_budget import AXIS, at_budget, episode_ends  # the sibling script

REGIONS = ("all", "near_edge", "interior", "outer")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("lines", type=Path, help="the output of directions.py --episodes")
    ap.add_argument("results", type=Path, nargs="+", help="results.csv of the studies of those runs")
    a = ap.parse_args()
    budget: dict[str, tuple[np.ndarray, str, str, int, str]] = {}
    for path in a.results:
        for r in csv.DictReader(path.open()):
            budget[r["run_id"]] = (episode_ends(r), r["scene"], r["strategy"], int(r["seed"]),
                                   AXIS[r["protocol"]][2])
    curves: dict[tuple[str, str, int], dict[str, list[float]]] = {}
    for line in a.lines.open():
        d = json.loads(line)
        if d["run"] not in budget:
            sys.exit(f"error: {d['run']}: not a run of {', '.join(map(str, a.results))}")
        _, scene, strategy, seed, _ = budget[d["run"]]
        c = curves.setdefault((scene, strategy, seed), {g: [] for g in REGIONS})
        for g in REGIONS:
            c[g].append(d[f"test_{g}"])
    ends = {(sc, st, s): (b, u) for b, sc, st, s, u in budget.values()}
    print("| scene | budget | " + " | ".join(f"{g}: active / random by seed, median" for g in REGIONS) + " |")
    print("|---|---|" + "---|" * len(REGIONS))
    for scene in sorted({k[0] for k in curves}):
        seeds = sorted(s for (sc, st, s) in curves if sc == scene and st == "active"
                       and (sc, "random", s) in curves)
        if not seeds:
            continue
        n = min(len(curves[(scene, "active", s)]["all"]) for s in seeds)
        unit = ends[(scene, "active", seeds[0])][1]
        for i in range(n):
            at = [ends[(scene, "active", s)][0][i] for s in seeds]  # active's episode ends
            cells = []
            for g in REGIONS:
                q = []
                for s, b in zip(seeds, at, strict=True):
                    rb = ends[(scene, "random", s)][0]
                    rm = np.asarray(curves[(scene, "random", s)][g])
                    q.append(curves[(scene, "active", s)][g][i] / at_budget(b, rb, rm))
                cells.append(", ".join(f"{x:.2f}" for x in q) + f"; **{np.median(q):.2f}**")
            print(f"| {scene} | {np.median(at):.1f} {unit} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
