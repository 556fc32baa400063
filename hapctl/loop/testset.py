"""The held-out test set: a dense raster pass over the scene by a separate sensor pass.

In simulation the pass runs in its own World with the run's seed (the same simulated BioTac
unit: baselines and gains come from the seed) over a lawnmower path of `lane_mm` lanes, and
keeps every window of three consecutive readings with the true carriage position at the last
of them. It is collected once per scene, seed and settings and cached as an .npz file.
Counts are stored raw, so that each run normalises them with its own tare.

The pass reads with its own noise stream (`[loop] test_noise = "own"`, `TEST_NOISE_SEED`). The
run's World reads with the seed's main stream, and a pass on that stream (`"run"`, every run
before the setting existed) repeats the run's noise, glitches and drift walk reading for
reading: the run's model has then learnt the test pass's drift from its own samples
(docs/science.md §19).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hapctl.errors import DataError
from hapctl.loop.config import TEST_NOISE

WINDOW = 3  # readings per training sample (the paper)
TEST_NOISE_SEED = 3  # the test pass's noise stream; the references' passes use 1 and 2


def noise_stream(test_noise: str) -> int | None:
    """The World noise stream of the test pass for `[loop] test_noise`: its own
    (`TEST_NOISE_SEED`), or None, the seed's main stream, which the run itself reads with."""
    if test_noise not in TEST_NOISE:
        raise DataError(f"test noise must be one of {', '.join(TEST_NOISE)}, got {test_noise!r}")
    return TEST_NOISE_SEED if test_noise == "own" else None


def stored_noise_stream(run_config: Any) -> int | None:
    """`noise_stream` of a stored run's configuration (a mapping): runs from before
    `[loop] test_noise` existed were scored on the run's own stream."""
    return noise_stream(str(run_config.get("loop", {}).get("test_noise", "run")))


@dataclass(frozen=True)
class TestSet:
    counts: np.ndarray  # (N, 3, 19) int: three consecutive readings, oldest first
    c: np.ndarray  # (N, 2) mm: true position at the last reading
    feature: np.ndarray  # (N,) bool: within the feature radius of an edge or object
    v: np.ndarray | None = None  # (N, 2) mm/s, set when passes are joined (`join`)
    pass_id: np.ndarray | None = None  # (N,) int: which joined pass each window comes from

    def __len__(self) -> int:
        return int(self.c.shape[0])

    @staticmethod
    def join(parts: list[TestSet]) -> TestSet:
        """Several passes as one set; each keeps its own velocities and its pass number."""
        if len(parts) == 1:
            return parts[0]
        return TestSet(np.concatenate([p.counts for p in parts]), np.concatenate([p.c for p in parts]),
                       np.concatenate([p.feature for p in parts]),
                       np.concatenate([p.velocity() for p in parts]),
                       np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)]))

    def passes(self) -> list[np.ndarray]:
        """The window indices of each pass, in order."""
        if self.pass_id is None:
            return [np.arange(len(self))]
        return [np.flatnonzero(self.pass_id == k) for k in np.unique(self.pass_id)]

    def velocity(self, period_s: float = 0.01) -> np.ndarray:
        """(N, 2) mm/s: the velocity over each window's last reading, from the true positions of
        consecutive windows (the pass keeps every window, one per reading); the first window of
        the pass takes its successor's."""
        if self.v is not None:
            return np.asarray(self.v, dtype=np.float64)
        c = np.asarray(self.c, dtype=np.float64)
        if len(c) < 2:
            return np.zeros_like(c)
        v = np.diff(c, axis=0) / period_s
        return np.concatenate([v[:1], v])

    def conditions(self, motion: bool) -> np.ndarray:
        """The model's conditions: positions, with velocities appended when `motion`."""
        return np.column_stack([self.c, self.velocity()]) if motion else self.c

    def x(self, normalise: Any) -> np.ndarray:
        """The (N, 57) normalised inputs, readings concatenated oldest first."""
        n = len(self)
        return np.asarray(normalise(self.counts.reshape(n * WINDOW, -1)), dtype=np.float32).reshape(n, -1)


def windows_from_frames(seq: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Indices i of frames that end a window of three consecutive sequence numbers."""
    seq = np.asarray(seq)
    if len(seq) < WINDOW:
        return np.zeros(0, dtype=int)
    ok = (seq[2:] - seq[1:-1] == 1) & (seq[1:-1] - seq[:-2] == 1)
    return np.nonzero(ok)[0] + 2


def raster_lanes(workspace_mm: tuple[float, float, float, float], lane_mm: float,
                 margin_mm: float = 0.5, offset_mm: float = 0.0, axis: str = "x") -> np.ndarray:
    """Corner points of a lawnmower over the workspace: lanes along x, `lane_mm` apart in y
    (the first `offset_mm` above the lowest); with `axis="y"` the same with x and y swapped."""
    if axis not in ("x", "y"):
        raise DataError(f"raster axis must be 'x' or 'y', got {axis!r}")
    if axis == "y":
        x0, y0, x1, y1 = workspace_mm
        return raster_lanes((y0, x0, y1, x1), lane_mm, margin_mm, offset_mm)[:, ::-1].copy()
    x0, y0, x1, y1 = workspace_mm
    xa, xb = x0 + margin_mm, x1 - margin_mm
    ys = np.arange(y0 + margin_mm + offset_mm, y1 - margin_mm + 1e-9, lane_mm)
    pts = []
    for i, y in enumerate(ys):
        a, b = (xa, xb) if i % 2 == 0 else (xb, xa)
        pts += [(a, y), (b, y)]
    return np.array(pts, dtype=float)


def collect_sim_testset(scene: Any, world_config: Any, seed: int, lane_mm: float,
                        speed_mm_s: float, feature_radius_mm: float, noise_seed: int | None = None,
                        offset_mm: float = 0.0, axis: str = "x") -> TestSet:
    """Run the raster pass in a fresh lockstep simulator and window its readings. With
    `noise_seed` the same BioTac unit reads with independent noise (sim.world.World); `axis`
    is the direction of the lanes (the loop's test set runs along x)."""
    from hapctl.loop.plants import SimPlant

    plant = SimPlant.create(scene, world_config, seed=seed, noise_seed=noise_seed)
    try:
        pts = raster_lanes(scene.workspace_mm, lane_mm, offset_mm=offset_mm, axis=axis)
        feed = speed_mm_s * 60.0
        gantry = plant.gantry
        gantry.move_to(float(pts[0, 0]), float(pts[0, 1]), feed)
        plant.rig.run_until_idle(timeout_s=600.0)
        gantry.drain_commands()
        plant.tactile.drain()  # the approach is not part of the pass
        for x, y in pts[1:]:
            gantry.move_to(float(x), float(y), feed)
        frames: list[Any] = []
        while gantry.busy():
            plant.advance(1.0)
            frames += plant.tactile.drain()
        plant.advance(0.1)
        frames += plant.tactile.drain()
    finally:
        plant.close()
    if len(frames) < WINDOW:
        raise DataError("the test pass produced no readings")
    seq = np.array([f.seq for f in frames])
    counts = np.stack([np.asarray(f.counts) for f in frames]).astype(np.int16)
    pos = np.array([(f.x_mm, f.y_mm) for f in frames], dtype=np.float64)  # ground truth
    ends = windows_from_frames(seq, counts)
    win = np.stack([counts[ends - 2], counts[ends - 1], counts[ends]], axis=1)
    c = pos[ends]
    feat = scene.feature_map().sample(c[:, 0], c[:, 1], "salient", radius_mm=feature_radius_mm)
    return TestSet(win, c, np.asarray(feat, dtype=bool))


def cache_dir() -> Path:
    """$HAPCTL_CACHE, or ~/.cache/hapctl."""
    env = os.environ.get("HAPCTL_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hapctl"


def scene_digest(scene: Any) -> str:
    """A digest of what a scene is (heights and materials), for cache keys."""
    return hashlib.sha256(np.ascontiguousarray(scene.height_mm).tobytes()
                          + np.ascontiguousarray(scene.material).tobytes()).hexdigest()


def cache_key(**parts: Any) -> str:
    """A short digest of `parts` (JSON, sorted keys)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cached_sim_testset(scene: Any, world_config: Any, seed: int, lane_mm: float,
                       speed_mm_s: float, feature_radius_mm: float,
                       directory: Path | None = None, noise_seed: int | None = TEST_NOISE_SEED,
                       offset_mm: float = 0.0, axis: str = "x") -> TestSet:
    """`collect_sim_testset`, cached by scene content, seed and every setting that shapes it.
    `noise_seed=None` reads with the seed's main stream, the one a run of that seed reads with."""
    from hapctl.config import to_mapping

    extra: dict[str, Any] = {} if noise_seed is None and offset_mm == 0.0 else {
        "noise_seed": noise_seed, "offset_mm": offset_mm}
    if axis != "x":  # keys of the loop's own (along-x) test sets stay as they were
        extra["axis"] = axis
    digest = cache_key(
        scene=scene_digest(scene), workspace=list(scene.workspace_mm),
        world=to_mapping(world_config) if world_config is not None else None,
        seed=seed, lane_mm=lane_mm, speed_mm_s=speed_mm_s,
        feature_radius_mm=feature_radius_mm, format=1, **extra)
    folder = (directory or cache_dir()) / "testsets"
    path = folder / f"{scene.name}-{seed}-{digest}.npz"
    if path.exists():
        with np.load(path) as z:
            return TestSet(z["counts"], z["c"], z["feature"])
    ts = collect_sim_testset(scene, world_config, seed, lane_mm, speed_mm_s, feature_radius_mm,
                             noise_seed, offset_mm, axis)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npz")
    np.savez(tmp, counts=ts.counts, c=ts.c, feature=ts.feature)
    os.replace(tmp, path)
    return ts


TEST_AXES = ("x", "xy")


def sim_testset(scene: Any, world_config: Any, seed: int, lane_mm: float, speed_mm_s: float,
                feature_radius_mm: float, axes: str = "xy", directory: Path | None = None,
                noise_seed: int | None = TEST_NOISE_SEED, offset_mm: float = 0.0) -> TestSet:
    """The test raster of `[loop] test_axes`: lanes along x (`"x"`, the paper's single raster), or
    a pass along x and one along y joined (`"xy"`): a model trained on paths run mostly one way
    is then scored in the other direction too. Each pass is cached by `cached_sim_testset`."""
    if axes not in TEST_AXES:
        raise DataError(f"test axes must be one of {', '.join(TEST_AXES)}, got {axes!r}")
    return TestSet.join([cached_sim_testset(scene, world_config, seed, lane_mm, speed_mm_s,
                                            feature_radius_mm, directory, noise_seed, offset_mm, axis)
                         for axis in axes])
