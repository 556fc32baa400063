"""How much did a run's model know of its test pass's noise? (docs/science.md §19)

Until `[loop] test_noise` existed, the simulated test pass ran in a World of the run's seed on
the seed's main noise stream: the stream the run itself reads with. The pass therefore repeated
the run's noise, glitches and drift walk reading for reading. This script scores runs' final
models on the test pass they were scored on (the stream their configuration names; "run" for a
run stored before the setting) and on the same raster read by the same unit with other streams
(`--streams`: "run", the run's own, or a noise seed). One JSON line per run: feature cells and
all, x 1e-4, and the run's worst label error over its episodes.

    python results/test-noise/streams.py RUN_STORE [RUN_STORE ...] [--streams run 991 992]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from hapctl.loop.testset import sim_testset, stored_noise_stream
from hapctl.model import conditional_mse
from hapctl.study.diagnostics import load_sim_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, nargs="+", help="run stores (a study's runs/<id>/store)")
    ap.add_argument("--streams", nargs="+", default=["991", "992"],
                    help='streams to score on besides the run\'s: "run" or noise seeds')
    a = ap.parse_args()
    try:
        extra = [None if s == "run" else int(s) for s in a.streams]
    except ValueError:
        ap.error(f'--streams: each must be "run" or a non-negative integer, got {a.streams}')
    for path in a.runs:
        run, scene, cfg, model, tare = load_sim_run(path)
        lc = cfg.loop
        stored = stored_noise_stream(run.config)
        out: dict[str, object] = {"scene": scene.name, "strategy": lc.strategy, "seed": lc.seed,
                                  "protocol": "time" if lc.budget_s > 0 else "path",
                                  "stored_stream": "run" if stored is None else stored}
        for stream in dict.fromkeys([stored, *extra]):  # the stored one first, each once
            ts = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s,
                             lc.feature_radius_mm, lc.test_axes, noise_seed=stream)
            per = np.asarray(conditional_mse(model, ts.x(tare.normalise),
                                             ts.conditions(cfg.model.motion_condition), reduction="none"))
            out[f"stream {'run' if stream is None else stream}"] = {
                "features_1e4": round(float(per[ts.feature].mean()) * 1e4, 4),
                "all_1e4": round(float(per.mean()) * 1e4, 4)}
        out["worst_label_error_rms_mm"] = round(max(float(ep.metrics.get("label_error_rms_mm", np.nan))
                                                    for ep in run.episodes), 3)
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
