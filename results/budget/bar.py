"""Issue 10's bar, item by item, for studies of `active` and `random` at any budget.

Per scene and protocol: active over the random walk on the feature cells (per seed, median),
active's worst explained fraction on the feature cells (bar: at least 0.6), its median salience
AUC (bar on acrylic_shapes: at least 0.9), the worst test MSE last over first episode of either
strategy (bar: at most 0.7), and, where the study's run stores were kept, the worst label error of
any episode (bar: at most 0.3 mm rms).

    python results/budget/bar.py STUDY [STUDY ...]    # study folders (results.csv, runs/)
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np


def label_error(study: Path, run_id: str) -> float | None:
    """The worst per-episode label error of a run, from its store (None when not kept)."""
    metrics = study / "runs" / run_id / "store" / "metrics.jsonl"
    if not metrics.is_file():
        return None
    return max(json.loads(line)["label_error_rms_mm"] for line in metrics.read_text().splitlines())


def main() -> None:
    studies = [Path(a) for a in sys.argv[1:]]
    if not studies:
        sys.exit("error: give study folders (each with results.csv)")
    rs: dict[tuple[str, str, str, int], tuple[Path, dict[str, str]]] = {}
    for study in studies:
        if not (study / "results.csv").is_file():
            sys.exit(f"error: {study}: no results.csv")
        for r in csv.DictReader((study / "results.csv").open()):
            rs[(r["scene"], r["protocol"], r["strategy"], int(r["seed"]))] = (study, r)
    print("| scene | protocol | budget | active / random by seed | median | explained, features, "
          "active (worst) | AUC active (median) | test MSE last / first (worst) | label error "
          "(worst, mm) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for scene, protocol in sorted({k[:2] for k in rs}):
        seeds = sorted(s for (sc, p, st, s) in rs if (sc, p, st) == (scene, protocol, "active")
                       and (sc, p, "random", s) in rs)
        if not seeds:
            continue
        act = [rs[(scene, protocol, "active", s)][1] for s in seeds]
        q = [float(a["feature_mse"]) / float(rs[(scene, protocol, "random", s)][1]["feature_mse"])
             for a, s in zip(act, seeds, strict=True)]
        both = [rs[(scene, protocol, st, s)] for st in ("active", "random") for s in seeds]
        curves = [np.array(r["test_mse_by_episode"].split(), dtype=float) for _, r in both]
        falls = [c[-1] / c[0] for c in curves]
        labels = [label_error(study, r["run_id"]) for study, r in both]
        worst_label = "-" if None in labels else f"{max(v for v in labels if v is not None):.3f}"
        budget = (f"{float(act[0]['budget_s']):g} s" if protocol == "time"
                  else f"{float(act[0]['budget_mm']) / 1e3:g} m")
        print(f"| {scene} | {protocol} | {budget} | {', '.join(f'{x:.3f}' for x in q)} | "
              f"**{np.median(q):.3f}** | {min(float(a['explained_features']) for a in act):.2f} | "
              f"{np.median([float(a['salience_auc']) for a in act]):.3f} | {max(falls):.2f} | "
              f"{worst_label} |")


if __name__ == "__main__":
    main()
