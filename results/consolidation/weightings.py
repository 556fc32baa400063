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

HERE = Path(__file__).parent


def rows(folder: Path) -> dict[tuple[str, str, str, int], dict]:
    out = {}
    for path in sorted(folder.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            d = json.loads(line)
            protocol = "path" if "-path-" in d["run_id"] else "time"
            out[(d["scene"], protocol, d["strategy"], int(d["seed"]))] = d
    return out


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


def main() -> None:
    uniform, weighted = {**capacity_rows(), **rows(HERE)}, rows(HERE / "weighted")
    print("| scene | protocol | seeds | online | uniform | weighted | median online | median uniform "
          "| median weighted | weighted active / best random (median) | best / best (median) |")
    print("|" + "---|" * 11)
    for scene, protocol in sorted({k[:2] for k in weighted}):
        seeds = sorted(s for s in (1, 2, 3) if all(
            (scene, protocol, st, s) in src for st in ("active", "random") for src in (uniform, weighted)))
        if not seeds:
            continue

        def f(src, strategy, seed, online=False):
            d = src[(scene, protocol, strategy, seed)]
            return (d["online"] if online else d)["test_cond_mse_features"]

        on = [f(uniform, "active", s, True) / f(uniform, "random", s, True) for s in seeds]
        un = [f(uniform, "active", s) / f(uniform, "random", s) for s in seeds]
        we = [f(weighted, "active", s) / f(weighted, "random", s) for s in seeds]
        def lowest(strategy, seed):
            return min(f(uniform, strategy, seed, True), f(uniform, strategy, seed), f(weighted, strategy, seed))

        best = [f(weighted, "active", s) / lowest("random", s) for s in seeds]
        both = [lowest("active", s) / lowest("random", s) for s in seeds]

        def fmt(v):
            return ", ".join(f"{x:.3f}" for x in v)

        print(f"| {scene} | {protocol} | {','.join(map(str, seeds))} | {fmt(on)} | {fmt(un)} | {fmt(we)} "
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
