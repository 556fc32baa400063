"""The online model fine-tuned at 3e-4, scored on the test set as it goes (docs/science.md §32):
per seed, each strategy's feature-cell MSE at each step count of warm/trajectory/*.json
(`trajectory.py --start online`, step 0 the online model itself) and active over the random
walk at equal steps, with the best step count the test set would pick for each.

    python results/consolidation/annealing.py
"""

import json
from pathlib import Path

HERE = Path(__file__).parent


def main() -> None:
    runs = {}  # (scene, protocol, strategy, seed) -> trajectory; files SCENE-STRATEGY-PROTOCOL-SEED.json
    for p in sorted((HERE / "warm" / "trajectory").glob("*.json")):
        scene, strategy, protocol, seed = p.stem.rsplit("-", 3)
        runs[(scene, protocol, strategy, seed)] = json.loads(p.read_text())["trajectory"]
    for scene, protocol in sorted({k[:2] for k in runs}):
        seeds = sorted(k[3] for k in runs if k[:3] == (scene, protocol, "active")
                       and (scene, protocol, "random", k[3]) in runs)
        if not seeds:
            continue
        print(f"{scene}, {protocol}: feature-cell MSE (1e-4) by steps of the fine-tune, and active / random")
        steps = [r["steps"] for r in runs[(scene, protocol, "active", seeds[0])]]
        print("| seed | strategy | " + " | ".join(str(s) for s in steps) + " | lowest |")
        print("|" + "---|" * (len(steps) + 3))
        for seed in seeds:
            a, r = runs[(scene, protocol, "active", seed)], runs[(scene, protocol, "random", seed)]
            for name, t in (("active", a), ("random", r)):
                v = [1e4 * x["feature_mse"] for x in t]
                print(f"| {seed} | {name} | " + " | ".join(f"{x:.3f}" for x in v) + f" | {min(v):.3f} |")
            ratio = [x["feature_mse"] / y["feature_mse"] for x, y in zip(a, r, strict=True)]
            best = min(x["feature_mse"] for x in a) / min(y["feature_mse"] for y in r)
            print(f"| {seed} | active / random | " + " | ".join(f"{x:.3f}" for x in ratio)
                  + f" | {best:.3f} |")
        print()


if __name__ == "__main__":
    main()
