"""Active over the random walk at every budget a run passed through, not only at its end.

Every run scores its model on the test set after each episode (`feature_mse_by_episode`, with
`path_mm_by_episode` and `time_s_by_episode`). The two strategies' episodes end at different
budgets (active's plans are 30 s, the random walk's episodes 1.8 m), so the random walk's curve is
interpolated at each of active's episode ends: linearly in log MSE against the budget, between
its own episode ends, which lie at most 1.8 m or 25 s apart (a run's last episode end, where
the budget stops both, may lie up to 1 % past the random walk's: its last figure is taken). Equal path reads the `path` studies
by path, equal time the `time` studies by time. Per seed, then the median over seeds.

    python results/budget/by_budget.py                      # the default, results/test-noise
    python results/budget/by_budget.py results/heading --base results/test-noise
    python results/budget/by_budget.py DIR --json > out.jsonl

DIR holds studies in subfolders (`*/results.csv`). With --base, active's runs come from DIR and
the random walk's from BASE (for a change that was run on active alone).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
AXIS = {"path": ("path_mm_by_episode", 1e-3, "m"), "time": ("time_s_by_episode", 1.0, "s")}


def episode_ends(row: dict[str, str]) -> np.ndarray:
    """A results.csv row's budget at each episode end, in m (path) or s (time)."""
    key, scale, _ = AXIS[row["protocol"]]
    return np.array(row[key].split(), dtype=float) * scale


def at_budget(budget: float, ends: np.ndarray, mse: np.ndarray) -> float:
    """A curve of MSE by episode end read at `budget`, linearly in log MSE between its ends."""
    return float(np.exp(np.interp(budget, ends, np.log(mse))))


def curves(folder: Path, strategy: str) -> dict[tuple[str, str, int], tuple[np.ndarray, np.ndarray]]:
    """(scene, protocol, seed) -> (budget at each episode end, feature-cell MSE there)."""
    out = {}
    for path in sorted(folder.glob("*/results.csv")):
        for r in csv.DictReader(path.open()):
            if r["strategy"] != strategy or r["protocol"] not in AXIS:
                continue
            budget = episode_ends(r)
            mse = np.array(r["feature_mse_by_episode"].split(), dtype=float)
            if len(budget) != len(mse) or len(mse) == 0:
                sys.exit(f"error: {path}: run {r['run_id']} has {len(budget)} episode ends and "
                         f"{len(mse)} feature-cell MSEs")
            out[(r["scene"], r["protocol"], int(r["seed"]))] = (budget, mse)
    return out


def ratios(active: dict, random: dict) -> list[dict]:
    """One row per scene, protocol and active episode end: the per-seed ratios and their median."""
    rows = []
    for scene, protocol in sorted({k[:2] for k in active}):
        seeds = sorted(s for (sc, p, s) in active if (sc, p) == (scene, protocol) and (sc, p, s) in random)
        if not seeds:
            continue
        n = min(len(active[(scene, protocol, s)][0]) for s in seeds)
        for i in range(n):
            budgets, q = [], []
            for s in seeds:
                b, m = active[(scene, protocol, s)]
                rb, rm = random[(scene, protocol, s)]
                if b[i] > rb[-1] * 1.01:
                    break  # past the random walk's last episode: nothing to compare with
                budgets.append(b[i])
                q.append(m[i] / at_budget(b[i], rb, rm))
            if len(q) == len(seeds):
                rows.append({"scene": scene, "protocol": protocol, "episode": i,
                             "budget": float(np.median(budgets)), "unit": AXIS[protocol][2],
                             "ratio_by_seed": q, "median": float(np.median(q))})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder", nargs="?", type=Path, default=HERE.parent / "test-noise")
    ap.add_argument("--base", type=Path, help="take the random walk's runs from here")
    ap.add_argument("--json", action="store_true", help="one JSON line per row instead of a table")
    a = ap.parse_args()
    active = curves(a.folder, "active")
    random = curves(a.base or a.folder, "random")
    if not active or not random:
        sys.exit(f"error: {a.folder}{' and ' + str(a.base) if a.base else ''}: need runs of both "
                 "`active` and `random` in */results.csv")
    rows = ratios(active, random)
    if a.json:
        for r in rows:
            print(json.dumps(r))
        return
    print("| scene | protocol | budget | active / random by seed | median |")
    print("|---|---|---|---|---|")
    for r in rows:
        by = ", ".join(f"{x:.2f}" for x in r["ratio_by_seed"])
        print(f"| {r['scene']} | {r['protocol']} | {r['budget']:.1f} {r['unit']} | {by} | {r['median']:.2f} |")


if __name__ == "__main__":
    main()
