"""One controlled change to the loop's default run for both strategies, against the default: the
same scenes, seeds, budgets and test. Per seed: each strategy's feature-cell MSE, active over the
random walk with the change and without it, and what the change did to each strategy's figure.

    python results/both_strategies.py results/nll-beta "beta 1"   # from the project's root
    python results/both_strategies.py FOLDER NAME --base DIR      # DIR: the default's studies

The default (`--base`) is `replicate/seeds-1-3`, run on a machine of the kind the later studies
ran on (docs/science.md §16-§17: default runs reproduce its figures there in every digit).
`results/ema/compare.py` calls this with §12's default, which has one folder per strategy.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
STRATEGIES = ("active", "random")

Key = tuple[str, str, str, str, int]  # scene, protocol, strategy, arm, seed


def rows(folder: Path, base: dict[str, Path]) -> dict[Key, dict[str, str]]:
    out: dict[Key, dict[str, str]] = {}
    for arm, dirs in (("change", dict.fromkeys(STRATEGIES, folder)), ("before", base)):
        for strategy, where in dirs.items():
            for path in sorted(where.glob("*/results.csv")):
                for r in csv.DictReader(path.open()):
                    if r["strategy"] == strategy:
                        out[(r["scene"], r["protocol"], strategy, arm, int(r["seed"]))] = r
    return out


def table(folder: Path, name: str, base: dict[str, Path]) -> None:
    rs = rows(folder, base)
    cells = sorted({(k[0], k[1]) for k in rs if k[3] == "change"})
    if not cells:
        sys.exit(f"error: {folder}: no study in its subfolders (*/results.csv)")

    def fm(*key: object) -> float:
        return float(rs[key]["feature_mse"])  # type: ignore[index]

    print(f"| scene | protocol | active, {name} (1e-4) | random, {name} | active / random, {name} | median | "
          f"before | {name} / before, active | {name} / before, random | AUC active, {name} |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, protocol in cells:
        seeds = [s for s in (1, 2, 3) if all((scene, protocol, st, arm, s) in rs
                                              for st in STRATEGIES for arm in ("change", "before"))]
        if not seeds:
            continue
        a = [fm(scene, protocol, "active", "change", s) for s in seeds]
        r = [fm(scene, protocol, "random", "change", s) for s in seeds]
        q = [x / y for x, y in zip(a, r, strict=True)]
        q0 = [fm(scene, protocol, "active", "before", s) / fm(scene, protocol, "random", "before", s)
              for s in seeds]
        ga = [x / fm(scene, protocol, "active", "before", s) for x, s in zip(a, seeds, strict=True)]
        gr = [x / fm(scene, protocol, "random", "before", s) for x, s in zip(r, seeds, strict=True)]
        auc = np.median([float(rs[(scene, protocol, "active", "change", s)]["salience_auc"]) for s in seeds])

        def f(v: list[float], d: int = 2, scale: float = 1.0) -> str:
            return ", ".join(f"{scale * x:.{d}f}" for x in v)

        print(f"| {scene} | {protocol} | {f(a, 3, 1e4)} | {f(r, 3, 1e4)} | {f(q, 3)} | **{np.median(q):.3f}** | "
              f"{np.median(q0):.3f} | {f(ga)} | {f(gr)} | {auc:.3f} |")


def learning(folder: Path) -> None:
    """Every run's last episode's test MSE over its first, the worst over seeds, per strategy,
    scene and protocol."""
    worst: dict[tuple[str, str, str], float] = {}
    for path in sorted(folder.glob("*/results.csv")):
        for r in csv.DictReader(path.open()):
            t = [float(v) for v in r["test_mse_by_episode"].split()]
            key = (r["strategy"], r["scene"], r["protocol"])
            worst[key] = max(worst.get(key, 0.0), t[-1] / t[0])
    print()
    print("| strategy | scene | protocol | test MSE last / first, worst seed |")
    print("|---|---|---|---|")
    for (strategy, scene, protocol), v in sorted(worst.items()):
        print(f"| {strategy} | {scene} | {protocol} | {v:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="the change's studies: FOLDER/*/results.csv, both strategies")
    ap.add_argument("name", help="the change's name in the table's header")
    ap.add_argument("--base", type=Path, default=HERE / "replicate" / "seeds-1-3",
                    help="the default's studies, both strategies")
    a = ap.parse_args()
    for where in (a.folder, a.base):
        if not where.is_dir():
            ap.error(f"{where}: no such folder")
    table(a.folder, a.name, dict.fromkeys(STRATEGIES, a.base))
    learning(a.folder)


if __name__ == "__main__":
    main()
