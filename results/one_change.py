"""One controlled change to the loop's default, active only (or the strategy `--strategy`
names), against the default (`speed-floor/fine`) and the random walk (`speed-floor/random`): the
same scenes, seeds, budgets and test. Per-seed feature-cell MSE, its ratios, and the ratio on
the error above the noise floor (`(1 - explained_features)` of the arm over the random walk's;
docs/science.md §14).

    python results/one_change.py results/target-power "power 2"   # from the project's root
    python results/one_change.py FOLDER NAME BASE   # BASE: the default's studies, both strategies
    python results/one_change.py results/information information results/test-noise --strategy information

Without BASE the default is §12's (`speed-floor/fine`, `speed-floor/random`), scored on the test
pass of its time (`[loop] test_noise = "run"`, docs/science.md §19); a change run on the test
pass of its own compares with `test-noise`, the default run again so.
"""

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
BASE = {"default": (HERE / "speed-floor" / "fine", "active"), "random": (HERE / "speed-floor" / "random", "random")}


def rows(arms: dict[str, tuple[Path, str]]) -> dict[tuple[str, str, str, int], dict[str, str]]:
    out = {}
    for arm, (where, strategy) in arms.items():
        for path in sorted(where.glob("*/results.csv")):
            for r in csv.DictReader(path.open()):
                if r["strategy"] == strategy:
                    out[(r["scene"], r["protocol"], arm, int(r["seed"]))] = r
    return out


def table(folder: Path, name: str, base: dict[str, tuple[Path, str]] = BASE, strategy: str = "active") -> None:
    arms = {name: (folder, strategy), **base}
    rs = rows(arms)
    if not any(k[2] == name for k in rs):
        sys.exit(f"error: {folder}: no study of the {strategy} strategy in its subfolders (*/results.csv)")
    print(f"| scene | protocol | {name} (1e-4) | default | {name} / default | {name} / random | median | "
          "above the floor / random, median | speed (mm/s) | AUC |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, protocol in sorted({k[:2] for k in rs if k[2] == name}):
        seeds = [s for s in (1, 2, 3) if all((scene, protocol, a, s) in rs for a in arms)]
        f = {a: [float(rs[(scene, protocol, a, s)]["feature_mse"]) for s in seeds] for a in arms}
        e = {a: [float(rs[(scene, protocol, a, s)]["explained_features"]) for s in seeds] for a in arms}
        mine = [rs[(scene, protocol, name, s)] for s in seeds]
        q = [x / y for x, y in zip(f[name], f["random"], strict=True)]
        above = [(1 - x) / (1 - y) for x, y in zip(e[name], e["random"], strict=True)]
        print(f"| {scene} | {protocol} | {', '.join(f'{1e4 * v:.3f}' for v in f[name])} | "
              f"{', '.join(f'{1e4 * v:.3f}' for v in f['default'])} | "
              f"{', '.join(f'{x / y:.2f}' for x, y in zip(f[name], f['default'], strict=True))} | "
              f"{', '.join(f'{v:.2f}' for v in q)} | {np.median(q):.2f} | {np.median(above):.2f} | "
              f"{np.median([float(r['mean_speed_mm_s']) for r in mine]):.0f} | "
              f"{', '.join(r['salience_auc'][:5] for r in mine)} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="the arm's studies (in its subfolders)")
    ap.add_argument("name", help="the arm's name in the table")
    ap.add_argument("base", type=Path, nargs="?", help="the default's studies, both strategies")
    ap.add_argument("--strategy", default="active", help="the arm's strategy (default: active)")
    a = ap.parse_args()
    base = BASE if a.base is None else {"default": (a.base, "active"), "random": (a.base, "random")}
    table(a.folder, a.name, base, a.strategy)
