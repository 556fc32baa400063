"""Each strategy's error on the signal above the in-sample fit, by region of the feature cells.

Reads pairs of `results/ceiling-bound/noiseless.py --regions` outputs for one scene and seed:
first the plain run (the default model trained the ceiling's way on the noisy test windows,
`trained_noisy`), then the `--score` run of the loop's final models. Every figure is against the
noiseless windows (the error on the signal, x 1e-4). Per region: the in-sample fit, each
strategy's error and its excess over the fit, and that excess weighted by the region's share of
the feature windows (what the region adds to the feature-cell figure's excess; the three add up
to it). Last, both strategies' summed excess and active's over the random walk's.

    python results/budget/gaps.py IN_SAMPLE.json RUNS.json [IN_SAMPLE.json RUNS.json ...]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

REGIONS = ("near_edge", "interior", "outer")


def load(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        sys.exit(f"error: {path}: {exc}")


def main() -> None:
    args = [Path(a) for a in sys.argv[1:]]
    if not args or len(args) % 2:
        sys.exit("error: give pairs of files, IN_SAMPLE.json RUNS.json: the outputs of noiseless.py "
                 "--regions without and with --score")
    print("| pair | region | windows | in-sample | active | random | active above | random above | "
          "active above, weighted | random above, weighted |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for fit_path, runs_path in zip(args[::2], args[1::2], strict=True):
        fit, runs = load(fit_path), load(runs_path)
        if "trained_noisy" not in fit:
            sys.exit(f"error: {fit_path}: not the output of a plain (training) run of noiseless.py")
        n = runs.get("feature_windows_by_region")
        if n is None:
            sys.exit(f"error: {runs_path}: no feature_windows_by_region (run noiseless.py --regions --score)")
        by = {v["strategy"]: v["on_noiseless_features_by_region_1e4"]
              for v in runs.values() if isinstance(v, dict) and "strategy" in v}
        if not {"active", "random"} <= by.keys():
            sys.exit(f"error: {runs_path}: needs the final models of an active and a random run")
        ref = fit["trained_noisy"]["on_noiseless_features_by_region_1e4"]
        windows = sum(n[g] for g in REGIONS)
        weighted = {s: {g: (by[s][g] - ref[g]) * n[g] / windows for g in REGIONS} for s in ("active", "random")}
        for g in REGIONS:
            print(f"| {runs_path.name} | {g} | {n[g]} | {ref[g]:.3f} | {by['active'][g]:.3f} | "
                  f"{by['random'][g]:.3f} | {by['active'][g] - ref[g]:.3f} | {by['random'][g] - ref[g]:.3f} | "
                  f"{weighted['active'][g]:.3f} | {weighted['random'][g]:.3f} |")
        a, r = sum(weighted["active"].values()), sum(weighted["random"].values())
        print(f"| {runs_path.name} | all (active / random: {a / r:.2f}) | {windows} | | | | | | {a:.3f} | {r:.3f} |")


if __name__ == "__main__":
    main()
