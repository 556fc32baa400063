"""The two weightings of the consolidation side by side (docs/science.md §31): per scene and
protocol, active over the random walk on the feature cells, paired by seed, for the online
model, the uniform consolidation (./*.jsonl; for the leaf at 12 m and leather_triangles at
205 s, §29's converged runs at 3e-4 in ../capacity/, the same procedure) and the one weighted as
the online draws (weighted/*.jsonl); then the weighted active model against the random walk's best of its three
(its lowest feature-cell MSE per seed, whichever model that is), and each strategy's best of
its three against the other's (chosen on the test set: an upper bound for both).

    python results/consolidation/weightings.py
"""

import json
from pathlib import Path

import numpy as np
from compare import read_rows  # this folder's (run as a script from the project's root)

HERE = Path(__file__).parent


def capacity_rows() -> dict[tuple[str, str, str, int], dict]:
    """§29's converged figures (the uniform consolidation) for the two cells it ran."""
    out = {}
    cap = HERE.parent / "capacity"
    for r in json.loads((cap / "converged-12m-lr3e-4.json").read_text())["rows"]:
        for seed, v in r["feature_mse_converged_by_seed"].items():
            out[(r["scene"], r["protocol"], r["arm"], int(seed))] = {
                "test_cond_mse_features": v,
                "online": {"test_cond_mse_features": r["feature_mse_online_by_seed"][seed]}}
    for name, v in json.loads((cap / "converged-205s-lr3e-4.json").read_text()).items():
        arm, _, seed = name.split()
        out[("leather_triangles", "time", arm, int(seed))] = {
            "test_cond_mse_features": v["feature_mse_converged_1e4"] * 1e-4,
            "online": {"test_cond_mse_features": v["feature_mse_online_1e4"] * 1e-4}}
    return out


def _mse(src, cell, strategy, seed, online=False):
    """A run's feature-cell MSE: its final model's, or its online model's."""
    d = src[(*cell, strategy, seed)]
    return (d["online"] if online else d)["test_cond_mse_features"]


def _fmt(v):
    return ", ".join(f"{x:.3f}" for x in v)


def main() -> None:
    uniform, weighted = {**capacity_rows(), **read_rows(HERE)}, read_rows(HERE / "weighted")
    print("| scene | protocol | seeds | online | uniform | weighted | median online | median uniform "
          "| median weighted | weighted active / best random (median) | best / best (median) |")
    print("|" + "---|" * 11)
    for scene, protocol in sorted({k[:2] for k in weighted}):
        seeds = sorted(s for s in (1, 2, 3) if all(
            (scene, protocol, st, s) in src for st in ("active", "random") for src in (uniform, weighted)))
        if not seeds:
            continue

        cell = (scene, protocol)
        on = [_mse(uniform, cell, "active", s, True) / _mse(uniform, cell, "random", s, True) for s in seeds]
        un = [_mse(uniform, cell, "active", s) / _mse(uniform, cell, "random", s) for s in seeds]
        we = [_mse(weighted, cell, "active", s) / _mse(weighted, cell, "random", s) for s in seeds]

        def lowest(strategy, seed, cell=cell):
            return min(_mse(uniform, cell, strategy, seed, True), _mse(uniform, cell, strategy, seed),
                       _mse(weighted, cell, strategy, seed))

        best = [_mse(weighted, cell, "active", s) / lowest("random", s) for s in seeds]
        both = [lowest("active", s) / lowest("random", s) for s in seeds]

        print(f"| {scene} | {protocol} | {','.join(map(str, seeds))} | {_fmt(on)} | {_fmt(un)} | {_fmt(we)} "
              f"| {np.median(on):.3f} | {np.median(un):.3f} | **{np.median(we):.3f}** "
              f"| {np.median(best):.3f} | {np.median(both):.3f} |")
    print()
    print("| scene | protocol | strategy | feature-cell MSE (1e-4) online -> uniform -> weighted, by seed |")
    print("|---|---|---|---|")
    for scene, protocol, strategy in sorted({k[:3] for k in weighted}):
        cells = []
        for s in (1, 2, 3):
            k = (scene, protocol, strategy, s)
            if k in weighted and k in uniform:
                u, w = uniform[k], weighted[k]
                cells.append(f"{1e4 * u['online']['test_cond_mse_features']:.3f} -> "
                             f"{1e4 * u['test_cond_mse_features']:.3f} -> {1e4 * w['test_cond_mse_features']:.3f}")
        print(f"| {scene} | {protocol} | {strategy} | {'; '.join(cells)} |")


if __name__ == "__main__":
    main()
