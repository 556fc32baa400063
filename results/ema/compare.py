"""Paired per-seed ratios of feature-cell MSE for the moving average of the weights
(`[model] ema_decay = 0.995`, this folder's studies, both strategies) against the loop's
default before it (`../speed-floor/fine` for active, `../speed-floor/random` for the random
walk; the same scenes, seeds, budgets and test, README.md says at which commits).

    python results/ema/compare.py   # from the project's root
"""

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
BASE = {"active": HERE.parent / "speed-floor" / "fine", "random": HERE.parent / "speed-floor" / "random"}

Key = tuple[str, str, str, str, int]  # scene, protocol, strategy, arm, seed


def rows() -> dict[Key, dict[str, str]]:
    out: dict[Key, dict[str, str]] = {}
    for arm, dirs in (("ema", {"active": HERE, "random": HERE}), ("before", BASE)):
        for strategy, where in dirs.items():
            for path in sorted(where.glob("*/results.csv")):
                for r in csv.DictReader(path.open()):
                    if r["strategy"] == strategy:
                        out[(r["scene"], r["protocol"], strategy, arm, int(r["seed"]))] = r
    return out


def fm(rs: dict[Key, dict[str, str]], *key: object) -> float:
    return float(rs[key]["feature_mse"])  # type: ignore[index]


def main() -> None:
    rs = rows()
    cells = sorted({(k[0], k[1]) for k in rs if k[3] == "ema"})
    print("| scene | protocol | active, ema (1e-4) | random, ema | active / random, ema | median | before | "
          "ema / before, active | ema / before, random | AUC active, ema |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scene, protocol in cells:
        seeds = [s for s in (1, 2, 3) if all((scene, protocol, st, arm, s) in rs
                                              for st in ("active", "random") for arm in ("ema", "before"))]
        if not seeds:
            continue
        a = [fm(rs, scene, protocol, "active", "ema", s) for s in seeds]
        r = [fm(rs, scene, protocol, "random", "ema", s) for s in seeds]
        q = [x / y for x, y in zip(a, r, strict=True)]
        q0 = [fm(rs, scene, protocol, "active", "before", s) / fm(rs, scene, protocol, "random", "before", s)
              for s in seeds]
        ga = [x / fm(rs, scene, protocol, "active", "before", s) for x, s in zip(a, seeds, strict=True)]
        gr = [x / fm(rs, scene, protocol, "random", "before", s) for x, s in zip(r, seeds, strict=True)]
        auc = np.median([float(rs[(scene, protocol, "active", "ema", s)]["salience_auc"]) for s in seeds])

        def f(v: list[float], d: int = 2, scale: float = 1.0) -> str:
            return ", ".join(f"{scale * x:.{d}f}" for x in v)

        print(f"| {scene} | {protocol} | {f(a, 3, 1e4)} | {f(r, 3, 1e4)} | {f(q)} | **{np.median(q):.2f}** | "
              f"{np.median(q0):.2f} | {f(ga)} | {f(gr)} | {auc:.3f} |")


def learning() -> None:
    """Every run's last episode's test MSE over its first, the worst over seeds, per strategy,
    scene and protocol."""
    worst: dict[tuple[str, str, str], float] = {}
    for path in sorted(HERE.glob("*/results.csv")):
        for r in csv.DictReader(path.open()):
            t = [float(v) for v in r["test_mse_by_episode"].split()]
            key = (r["strategy"], r["scene"], r["protocol"])
            worst[key] = max(worst.get(key, 0.0), t[-1] / t[0])
    print()
    print("| strategy | scene | protocol | test MSE last / first, worst seed |")
    print("|---|---|---|---|")
    for (strategy, scene, protocol), v in sorted(worst.items()):
        print(f"| {strategy} | {scene} | {protocol} | {v:.2f} |")


if __name__ == "__main__":
    main()
    learning()
