"""A stand-alone process that writes a run through the store API at a real-time pace, for the
SIGKILL tests (tests/runs/test_crash.py). Usage: python _crash_writer.py RUN_DIR N_EPISODES EPISODE_S

Creates the run (or resumes it when run.toml exists), writes BioTac frames at ~200 Hz and gantry
status at ~40 Hz with t_host_s = time.monotonic(), and reports on stdout what it has written:
`w EPISODE SEQ T` (after the write call returned), `saved K` (after save_episode returned).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from hapctl.runs import RunStore


def main() -> None:
    run_dir, n_episodes, episode_s = Path(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    rng = np.random.default_rng(7)
    if (run_dir / "run.toml").is_file():
        store, last = RunStore.resume(run_dir)
    else:
        scene = {"height_mm": rng.random((30, 30)), "features": rng.random((30, 30)) > 0.7}
        store = RunStore.create(run_dir, {"run": {"strategy": "active", "seed": 7}}, scene, {"cell_mm": 1.0})
        last = -1
    print(f"start {last}", flush=True)
    for k in range(last + 1, n_episodes):
        writer = store.raw_writer(k)
        t_start = time.monotonic()
        seq = 0
        while True:
            t = time.monotonic()
            if t - t_start >= episode_s:
                break
            writer.write("/biotac/frame", t, {"seq": seq, "t_device_s": t - t_start, "counts": rng.integers(0, 4096, 19)})
            if seq % 5 == 0:
                writer.write("/gantry/status", t, {"state": "Jog", "x_mm": seq * 0.1, "y_mm": 1.0, "z_mm": 0.0, "feed_mm_min": 600.0})
            if seq % 10 == 0:
                print(f"w {k} {seq} {t:.6f}", flush=True)
            seq += 1
            time.sleep(0.005)
        writer.close()
        n = 200
        store.save_episode(
            k,
            plan={"t_s": np.linspace(0, episode_s, 50), "x_mm": np.linspace(0, 10, 50), "y_mm": np.full(50, 1.0)},
            target=np.ones((16, 16)) / 256,
            entropy=rng.random((16, 16)),
            samples={"x": rng.random((n, 57)), "c": rng.random((n, 2)) * 145, "t_host_s": np.linspace(0, 1, n)},
            checkpoint=rng.bytes(1 << 20),
            alignment={"camera_offset_s": 0.01},
            metrics={"path_mm": 10.0, "cum_path_mm": 10.0 * (k + 1), "n_samples": n, "test_recon_mse": 0.1 / (k + 1)},
        )
        print(f"saved {k}", flush=True)
    store.write_summary({"episodes": n_episodes})
    store.close()
    print("finished", flush=True)


if __name__ == "__main__":
    main()
