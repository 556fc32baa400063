"""The simulation benchmark: real-time factors of the PyBullet world (medians over repeats).

`run_sim_benchmark` slides the fingertip across the `leaf` scene at 120 mm/s (a closed
Lissajous path at constant speed that crosses the leaf's outline, midrib and veins many times),
driving the carriage directly through `World.step` in lockstep:

- `rtf_contact`: simulated seconds per wall-clock second for physics plus the tactile sensor
  (100 Hz electrode samples), no camera;
- `rtf_with_camera`: the same with 30 Hz camera frames rendered (1280 x 720);
- `steps_per_s`: physics steps per wall-clock second in the contact run.

Wall-clock figures depend on what else runs on the machine; the same figures from process CPU
time (`*_cpu`) say what one uncontended core would do. World construction is timed apart.
"""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import numpy as np

from hapctl.errors import ConfigError

SPEED_MM_S = 120.0


def leaf_path(n_steps: int, dt_s: float, speed_mm_s: float = SPEED_MM_S) -> tuple[np.ndarray, np.ndarray]:
    """Carriage setpoints at constant speed along a 1:2 Lissajous curve over the leaf."""
    theta = np.linspace(0.0, 2.0 * math.pi, 4001)
    x = 72.0 + 45.0 * np.sin(theta)
    y = 72.0 + 40.0 * np.sin(2.0 * theta + 0.6)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    dist = (np.arange(n_steps + 1) * speed_mm_s * dt_s) % s[-1]
    return np.interp(dist, s, x), np.interp(dist, s, y)


def _one_run(scene: Any, camera: bool, seconds: float, seed: int) -> dict[str, float]:
    from sim.world import World, WorldConfig

    t0 = time.perf_counter()
    xs, ys = leaf_path(1, 1e-3)
    world = World(scene, WorldConfig(camera=camera, start_mm=(float(xs[0]), float(ys[0]))), seed=seed)
    build_s = time.perf_counter() - t0
    try:
        n = round(seconds / world.dt_s)
        x, y = leaf_path(n, world.dt_s)
        step = world.step
        w0, c0 = time.perf_counter(), time.process_time()
        for k in range(1, n + 1):
            step(x[k], y[k])
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        samples = world.poll_tactile()
        frames = world.poll_frames()
    finally:
        world.close()
    sim_s = n * world.dt_s
    return {
        "rtf": sim_s / wall,
        "rtf_cpu": sim_s / cpu,
        "steps_per_s": n / wall,
        "steps_per_s_cpu": n / cpu,
        "build_s": build_s,
        "tactile_samples": len(samples),
        "frames": len(frames),
        "contact_fraction": float(np.mean([s.force_n > 0.02 for s in samples])) if samples else 0.0,
        "leaf_fraction": float(np.mean([s.material == "leaf" for s in samples])) if samples else 0.0,
    }


def run_sim_benchmark(seconds: float = 5.0, camera_seconds: float = 3.0, repeats: int = 3, seed: int = 0) -> dict[str, Any]:
    """Time the contact and the camera runs `repeats` times each; medians and all repeats."""
    if not (seconds > 0 and camera_seconds > 0 and repeats >= 1):
        raise ConfigError("need --seconds > 0, --camera-seconds > 0 and --repeats >= 1")
    from sim.scenes import load_scene

    scene = load_scene("leaf")
    contact = [_one_run(scene, False, seconds, seed + k) for k in range(repeats)]
    cam = [_one_run(scene, True, camera_seconds, seed + k) for k in range(repeats)]

    def med(runs: list[dict[str, float]], key: str) -> float:
        return float(statistics.median(r[key] for r in runs))

    return {
        "scene": "leaf",
        "speed_mm_s": SPEED_MM_S,
        "physics_hz": 1000.0,
        "seconds": seconds,
        "camera_seconds": camera_seconds,
        "repeats": repeats,
        "rtf_contact": med(contact, "rtf"),
        "rtf_with_camera": med(cam, "rtf"),
        "steps_per_s": med(contact, "steps_per_s"),
        "rtf_contact_cpu": med(contact, "rtf_cpu"),
        "rtf_with_camera_cpu": med(cam, "rtf_cpu"),
        "steps_per_s_cpu": med(contact, "steps_per_s_cpu"),
        "build_s": med(contact, "build_s"),
        "tactile_hz": med(contact, "tactile_samples") / seconds,
        "camera_fps": med(cam, "frames") / camera_seconds,
        "contact_fraction": med(contact, "contact_fraction"),
        "leaf_fraction": med(contact, "leaf_fraction"),
        "targets": {"rtf_contact": 8.0, "rtf_with_camera": 2.0},
        "rtf_contact_runs": [r["rtf"] for r in contact],
        "rtf_with_camera_runs": [r["rtf"] for r in cam],
    }
