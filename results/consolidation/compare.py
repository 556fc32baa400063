"""The consolidated runs against the same runs' online models (docs/science.md §30): per scene
and protocol, each strategy's feature-cell MSE per seed, online and consolidated, active over the
random walk paired by seed and its median, active's worst explained fraction on the feature
cells and median salience AUC, and the worst final-over-first test MSE of either strategy (the
final model's test MSE over episode 0's).

    python results/consolidation/compare.py [DIR]   # over DIR/*.jsonl (default: this folder's)
"""

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent


def read_rows(folder: Path) -> dict[tuple[str, str, str, int], dict]:
    """The JSON lines of `folder`/*.jsonl by (scene, protocol, strategy, seed)."""
    out = {}
    for path in sorted(folder.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            d = json.loads(line)
            protocol = "path" if "-path-" in d["run_id"] else "time"
            out[(d["scene"], protocol, d["strategy"], int(d["seed"]))] = d
    return out


def main() -> None:
    rows = read_rows(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
    print("| scene | protocol | active online -> consolidated (1e-4) | random online -> consolidated "
          "| active / random, online | consolidated | median online | median consolidated "
          "| active explained f (min) | active AUC (median) | final / first test MSE (max) |")
    print("|" + "---|" * 11)
    for scene, protocol in sorted({k[:2] for k in rows}):
        seeds = sorted(k[3] for k in rows if k[:3] == (scene, protocol, "active")
                       and (scene, protocol, "random", k[3]) in rows)
        if not seeds:
            continue
        a = [rows[(scene, protocol, "active", s)] for s in seeds]
        r = [rows[(scene, protocol, "random", s)] for s in seeds]

        def f(d, online):
            return (d["online"] if online else d)["test_cond_mse_features"]

        on = [f(x, True) / f(y, True) for x, y in zip(a, r, strict=True)]
        co = [f(x, False) / f(y, False) for x, y in zip(a, r, strict=True)]
        first = [d["test_mse"] / d["first_test_mse"] for d in a + r if d.get("first_test_mse")]

        def pair(ds):
            return ", ".join(f"{1e4 * f(d, True):.3f} -> {1e4 * f(d, False):.3f}" for d in ds)

        worst = f"{max(first):.3f}" if first else "-"
        print(f"| {scene} | {protocol} | {pair(a)} | {pair(r)} | {', '.join(f'{v:.3f}' for v in on)} "
              f"| {', '.join(f'{v:.3f}' for v in co)} | {np.median(on):.3f} | **{np.median(co):.3f}** "
              f"| {min(d['explained_features'] for d in a):.3f} "
              f"| {np.median([d['salience_auc'] for d in a]):.3f} | {worst} |")


if __name__ == "__main__":
    main()
