"""Helpers for the run-store tests: small synthetic runs written through the real store API."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hapctl.runs import RunStore

CONFIG: dict[str, Any] = {
    "run": {"strategy": "active", "seed": 11, "scene": "leaf", "budget_mm": 3000.0},
    "model": {"latent": 6, "widths": [300, 240], "lr": 1e-3, "optional_thing": None},
}


def synthetic_scene(n: int = 40) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    y, x = np.mgrid[0:n, 0:n]
    r = np.hypot(x - n * 0.6, y - n * 0.4)
    height = np.where(r < n * 0.25, 0.3, 0.0)
    features = np.abs(r - n * 0.25) < 2.0
    meta = {"cell_mm": 145.0 / n, "extent_mm": [0.0, 0.0, 145.0, 145.0], "workspace_mm": [5.0, 5.0, 140.0, 140.0]}
    return {"height_mm": height, "material": (r < n * 0.25).astype(np.int8), "features": features}, meta


def episode_arrays(k: int, rng: np.random.Generator, grid: int = 24, n: int = 300) -> dict[str, Any]:
    """The artifacts of one synthetic episode: a spiral path, a bump of entropy, random samples."""
    t = np.linspace(0.0, 30.0, 200)
    x = 72.5 + (20 + 3 * k) * np.cos(t / 3) * (t / 30)
    y = 72.5 + (20 + 3 * k) * np.sin(t / 3) * (t / 30)
    gy, gx = np.mgrid[0:grid, 0:grid]
    entropy = -40 + 5 * np.exp(-((gx - grid * 0.6) ** 2 + (gy - grid * 0.4) ** 2) / (2 * (grid / 8) ** 2)) + 0.1 * rng.standard_normal((grid, grid))
    target = np.full((grid, grid), 1.0 / grid**2) if k == 0 else np.exp(entropy - entropy.max())
    path_mm = float(np.hypot(np.diff(x), np.diff(y)).sum())
    return {
        "plan": {"t_s": t, "x_mm": x, "y_mm": y, "vx": np.gradient(x, t), "vy": np.gradient(y, t)},
        "target": target,
        "entropy": entropy,
        "samples": {
            "x": rng.random((n, 57)).astype(np.float32),
            "c": np.column_stack([rng.uniform(0, 145, n), rng.uniform(0, 145, n)]),
            "t_host_s": np.sort(rng.uniform(30 * k, 30 * (k + 1), n)),
            "flags": rng.integers(0, 4, n).astype(np.uint8),
        },
        "checkpoint": rng.bytes(4096),
        "alignment": {"camera_offset_s": 0.012 + 0.001 * k, "gantry_latency_s": 0.08, "drift_ppm": float("nan")},
        "metrics": {
            "path_mm": path_mm,
            "cum_path_mm": path_mm * (k + 1),
            "n_samples": n,
            "test_recon_mse": 0.05 / (k + 1),
            "test_cond_mse": 0.08 / (k + 1) ** 0.5,
            "salience_auc": 0.5 + 0.04 * k,
            "plan_solve_s": 0.4 + 0.05 * k,
            "train_steps": 200 * (k + 1),
            "train_loss": 1.0 / (k + 1),
            "duty_cycle": 0.99,
            "wall_s": 31.0,
        },
        "path": {"t_s": t, "x_mm": x + 0.2, "y_mm": y - 0.2},
    }


def write_raw(store: RunStore, k: int, rng: np.random.Generator, seconds: float = 2.0) -> int:
    """Raw streams of episode k at the rig's rates; returns the number of messages."""
    n = 0
    with store.raw_writer(k) as raw:
        t0 = 30.0 * k
        for i in range(int(seconds * 100)):
            t = t0 + i / 100
            raw.write("/biotac/frame", t, {"seq": i, "t_device_s": 5.0 + t * 1.0001, "counts": rng.integers(1800, 2300, 19)})
            n += 1
            if i % 10 == 0:
                raw.write("/gantry/command", t, {"t_due_s": t + 0.1, "x_mm": 50.0 + i, "y_mm": 60.0, "feed_mm_min": 3000.0})
                raw.write("/gantry/status", t, {"state": "Jog", "x_mm": 50.0 + i * 0.9, "y_mm": 60.0, "z_mm": -1.0, "feed_mm_min": 2900.0})
                n += 2
            if i % 3 == 0:
                raw.write("/camera/tag", t, {"t_device_s": float("nan") if i == 0 else t - 0.03, "frame_index": i // 3, "x_mm": 50.0 + i * 0.9, "y_mm": 60.1, "tag_id": 0})
                n += 1
    return n


def make_run(path: Path, rng: np.random.Generator, n_episodes: int, *, raw: bool = True, summary: bool = True) -> Path:
    scene, meta = synthetic_scene()
    store = RunStore.create(path, CONFIG, scene, meta)
    for k in range(n_episodes):
        if raw:
            write_raw(store, k, rng, seconds=0.5)
        store.save_episode(k, **episode_arrays(k, rng))
    if summary:
        store.write_summary({"test_mse": 0.01, "episodes": n_episodes})
    store.close()
    return path


@pytest.fixture
def small_run(tmp_path: Path, rng: np.random.Generator) -> Path:
    return make_run(tmp_path / "run", rng, 3)
