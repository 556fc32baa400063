"""Replay a run's own samples through a fresh online trainer and score it on the run's test set:
the trainer apart from the loop's planning (docs/science.md §13).

    python results/ema/replay.py RUN_DIR [DECAY ...]   # from the project's root; default 0.995

The usable samples of every episode go, in their order, into an OnlineTrainer of the run's model
configuration with `ema_decay` = DECAY, 50 windows (0.5 s of data) at a time, each followed by
the steps owed for them, as the loop feeds its trainer. The average does not change the training,
so every decay replays the same trained weights; the script prints, per decay, one JSON line with
the feature-cell MSE of the trained weights (`trained`), of the served average (`served`) and the
run's own figure (`reported`). A replay draws other batches than the run did (the loop's chunks
hold as many windows as arrived), so `trained` lands near `reported`, not on it: how far is the
spread of the final model that a constant-rate Adam leaves.
"""

import json
import sys
from pathlib import Path

from hapctl.loop.testset import sim_testset, stored_noise_stream
from hapctl.model.train import OnlineTrainer
from hapctl.study.diagnostics import feature_mse, load_sim_run, sample_conditions


def replay(run_dir: str, decay: float) -> dict[str, object]:
    run, scene, cfg, _online, tare = load_sim_run(run_dir)
    lc = cfg.loop
    trainer = OnlineTrainer(cfg.model.replace(ema_decay=decay), seed=lc.seed)
    for ep in run.episodes:
        x, c = sample_conditions(ep.samples, bool(cfg.model.motion_condition))
        for i in range(0, len(x), 50):
            trainer.add(x[i:i + 50], c[i:i + 50])
            if trainer.n_samples >= 16:
                trainer.train_for(len(x[i:i + 50]) / 100.0)
    axes = str(run.config.get("loop", {}).get("test_axes", "x"))
    ts = sim_testset(scene, cfg.sim, lc.seed, lc.test_lane_mm, lc.test_speed_mm_s, lc.feature_radius_mm, axes,
                     noise_seed=stored_noise_stream(run.config))
    trained = trainer.model
    trained.eval()
    return {"run": Path(run_dir).name, "ema_decay": decay, "steps": trainer.steps,
            "reported": float(run.episodes[-1].metrics["test_cond_mse_features"]),
            "trained": feature_mse(trained, tare, ts),
            "served": feature_mse(trainer.served_model, tare, ts)}


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for d in [float(v) for v in sys.argv[2:]] or [0.995]:
        print(json.dumps(replay(sys.argv[1], d)), flush=True)
