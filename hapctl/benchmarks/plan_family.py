"""The planning benchmark's family of targets and their reference solves.

Synthetic targets are drawn from a seed (`synthetic_targets`): thin lines and polylines 1-3 mm
wide, Y and T junctions, rings, groups of spots of different sizes and weights, a single hot spot
over a 5 % floor, edges and corners. Real targets are the entropy maps of simulated runs of every
built-in scene (`entropy_targets`: the last episode's map of each run, turned into the planner's
target by `hapctl.model.target_from_entropy` with the loop's 5 % exploration floor). All are
100 x 100 grids over the 145 mm token (rows = y upwards).

The references are long converged solves of the standard problem (`reference_solve`: several
starts, many iterations, a large limited-memory Hessian, tight stopping), computed once and
stored with the targets in `data/plan_family.npz`, whose SHA-256 is in `data/plan_family.sha256`
(checked by tests/opt/test_plan_family.py, which also re-scores stored reference paths).

Regenerate (the runs first, then the file; minutes per target on one core)::

    for s in leaf tape acrylic_shapes leather_n leather_triangles token_edge; do
      hapctl sim run --scene $s --budget-mm 4000 --seed 0 --out runs/whole_$s --no-report
    done
    OMP_NUM_THREADS=1 python -m hapctl.benchmarks.plan_family --runs runs --out hapctl/benchmarks/data
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

N_CELLS = 100
TOKEN_MM = 145.0
FAMILY_SEED = 14
SCENES = ("leaf", "tape", "acrylic_shapes", "leather_n", "leather_triangles", "token_edge")
DATA_DIR = Path(__file__).resolve().parent / "data"
DATA_FILE = DATA_DIR / "plan_family.npz"
HASH_FILE = DATA_DIR / "plan_family.sha256"

# the reference solve: several starts, long, large memory, tight stopping
REFERENCE_MAX_ITER = 200
REFERENCE_LBFGS_MEMORY = 20
REFERENCE_OBJ_CHANGE_TOL = 1e-7
REFERENCE_STARTS: tuple[tuple[str, int], ...] = (("tour", 0), ("lawnmower", 14))


SUB = 10  # supersamples per cell and axis of the rendered shapes (a 1 mm band is ~7 of them)


def _centres(n: int = N_CELLS, sub: int = SUB) -> tuple[np.ndarray, np.ndarray]:
    """Supersampled cell coordinates (mm): arrays (n * sub, n * sub) of x and y."""
    c = (np.arange(n * sub) + 0.5) * TOKEN_MM / (n * sub)
    X, Y = np.meshgrid(c, c, indexing="xy")
    return X, Y


def _pool(fine: np.ndarray, sub: int = SUB) -> np.ndarray:
    n = fine.shape[0] // sub
    return fine.reshape(n, sub, n, sub).mean(axis=(1, 3))


def _seg_dist(X: np.ndarray, Y: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    d = q - p
    L2 = float(d @ d)
    t = np.clip(((X - p[0]) * d[0] + (Y - p[1]) * d[1]) / max(L2, 1e-12), 0.0, 1.0)
    return np.hypot(X - (p[0] + t * d[0]), Y - (p[1] + t * d[1]))


def polyline(points: np.ndarray, width_mm: float) -> np.ndarray:
    """Area share of every cell covered by a band of `width_mm` around the polyline (round caps)."""
    X, Y = _centres()
    pts = np.asarray(points, float)
    d = np.full(X.shape, np.inf)
    for a, b in itertools.pairwise(pts):
        d = np.minimum(d, _seg_dist(X, Y, a, b))
    return _pool((d <= width_mm / 2).astype(float))


def ring(cx: float, cy: float, a: float, b: float, width_mm: float, angle: float = 0.0) -> np.ndarray:
    """A thin elliptical ring (semi-axes a, b mm) of `width_mm`."""
    X, Y = _centres()
    c, s = math.cos(angle), math.sin(angle)
    u = (X - cx) * c + (Y - cy) * s
    v = -(X - cx) * s + (Y - cy) * c
    r = np.hypot(u / a, v / b)
    # distance to the ellipse, to first order: (r - 1) / |grad r|
    g = np.hypot(u / a**2, v / b**2) / np.maximum(r, 1e-9)
    d = np.abs(r - 1.0) / np.maximum(g, 1e-9)
    return _pool((d <= width_mm / 2).astype(float))


def spots(centres: np.ndarray, sigmas: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """A sum of Gaussian spots, each of total mass `weight`."""
    X, Y = _centres(sub=1)
    out = np.zeros(X.shape)
    for (cx, cy), s, w in zip(centres, sigmas, weights, strict=True):
        g = np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * s * s))
        out += w * g / g.sum()
    return out


def _norm(a: np.ndarray) -> np.ndarray:
    return a / a.sum()


def synthetic_targets(seed: int = FAMILY_SEED) -> dict[str, np.ndarray]:
    """The generated targets, by name, drawn from `seed` (each sums to 1)."""
    rng = np.random.default_rng(seed)

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi))

    def pt(margin: float = 15.0) -> np.ndarray:
        return rng.uniform(margin, TOKEN_MM - margin, 2)

    out: dict[str, np.ndarray] = {}
    # straight lines through the token at random angles, 1, 2 and 3 mm wide
    for w in (1.0, 2.0, 3.0):
        ang = u(0, math.pi)
        c = pt(45.0)
        half = u(40, 60)
        d = half * np.array([math.cos(ang), math.sin(ang)])
        out[f"line_{w:.0f}mm"] = polyline(np.array([c - d, c + d]), w)
    # polylines of 3-5 vertices (zigzags, open shapes)
    for w in (1.0, 2.0, 3.0):
        n = int(rng.integers(3, 6))
        pts = [pt(15.0)]
        for _ in range(n):
            for _try in range(50):
                ang = u(0, 2 * math.pi)
                nxt = pts[-1] + u(30, 60) * np.array([math.cos(ang), math.sin(ang)])
                if np.all((nxt > 12) & (nxt < TOKEN_MM - 12)):
                    break
            pts.append(np.clip(nxt, 12, TOKEN_MM - 12))
        out[f"polyline_{w:.0f}mm"] = polyline(np.array(pts), w)
    # Y and T junctions (three arms meeting at a point)
    for kind in ("Y", "T"):
        c = pt(50.0)
        base = u(0, 2 * math.pi)
        angs = [base, base + 2 * math.pi / 3, base + 4 * math.pi / 3] if kind == "Y" else \
            [base, base + math.pi, base + math.pi / 2]
        w = u(1.0, 3.0)
        band = np.zeros((N_CELLS, N_CELLS))
        for a in angs:
            end = c + u(35, 50) * np.array([math.cos(a), math.sin(a)])
            band = np.maximum(band, polyline(np.array([c, np.clip(end, 8, TOKEN_MM - 8)]), w))
        out[f"junction_{kind}"] = band
    # rings: a small circle, a large ellipse, two rings side by side
    c = pt(50.0)
    out["ring_small"] = ring(float(c[0]), float(c[1]), 22.0, 22.0, 2.0)
    out["ring_ellipse"] = ring(72.5 + u(-8, 8), 72.5 + u(-8, 8), 55.0, 35.0, 1.5, u(0, math.pi))
    out["rings_two"] = np.maximum(ring(42.0, 72.5 + u(-20, 20), 24.0, 24.0, 2.5),
                                  ring(105.0, 72.5 + u(-20, 20), 18.0, 18.0, 1.5))
    # spots of different sizes and weights
    for n in (2, 3, 5):
        cs = np.array([pt(15.0) for _ in range(n)])
        sig = rng.uniform(2.0, 12.0, n)
        wts = rng.uniform(0.2, 1.0, n)
        out[f"spots_{n}"] = spots(cs, sig, wts / wts.sum())
    # a single hot spot over a 5 % floor (the loop's exploration floor)
    for name, c in (("hotspot_floor", pt(30.0)), ("hotspot_floor_corner", np.array([u(12, 25), u(120, 133)]))):
        hot = spots(c[None, :], np.array([u(3.0, 6.0)]), np.array([1.0]))
        out[name] = 0.95 * hot + 0.05 * _norm(np.ones((N_CELLS, N_CELLS)))
    # edges and corners
    e = 3.0  # mm band along an edge
    out["edge_left"] = polyline(np.array([[e / 2, 0.0], [e / 2, TOKEN_MM]]), e)
    out["edges_corner"] = polyline(np.array([[e / 2, TOKEN_MM], [e / 2, e / 2], [TOKEN_MM, e / 2]]), e)
    x0, y0 = u(25, 45), u(25, 45)
    x1, y1 = x0 + u(50, 75), y0 + u(45, 70)
    out["rectangle_outline"] = polyline(np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]), 2.0)
    cx, cy = pt(40.0)
    out["object_corner"] = polyline(np.array([[cx - 40, cy], [cx, cy], [cx, cy + 40]]), 2.0)
    return {k: _norm(v) for k, v in out.items()}


def entropy_targets(runs_dir: Path, scenes: tuple[str, ...] = SCENES) -> dict[str, np.ndarray]:
    """The planner's target from the last episode's entropy map of `runs_dir/whole_<scene>`,
    resampled onto the 100 x 100 token grid (zero outside the map's extent)."""
    from hapctl.model import target_from_entropy
    from opt.grid import TargetGrid
    from opt.planner import _resample

    out = {}
    for s in scenes:
        eps = sorted((runs_dir / f"whole_{s}" / "episodes").iterdir())
        last = eps[-1]
        ent = np.load(last / "entropy.npy")
        done = json.loads((last / "DONE").read_text())
        extent = tuple(done.get("grid_extent_mm") or (0.0, 0.0, TOKEN_MM, TOKEN_MM))
        tgt = target_from_entropy(ent, floor=0.05)
        grid = _resample(TargetGrid(tgt, extent), (0.0, 0.0, TOKEN_MM, TOKEN_MM), N_CELLS, N_CELLS)  # type: ignore[arg-type]
        out[f"entropy_{s}"] = _norm(grid)
    return out


def standard_problem() -> tuple[Any, tuple[float, float]]:
    from opt.limits import Limits

    return Limits(120.0, 500.0, (0.0, 0.0, TOKEN_MM, TOKEN_MM)), (72.5, 72.5)


def reference_solve(values: np.ndarray,
                    starts: tuple[tuple[str, int], ...] = REFERENCE_STARTS) -> dict[str, Any]:
    """The long converged solve of the standard problem on one target: every start (the
    planner's `init` guess and lane count) solved to REFERENCE_MAX_ITER iterations with
    REFERENCE_LBFGS_MEMORY pairs and a tight objective-change test; the lowest objective wins."""
    from opt.grid import TargetGrid
    from opt.planner import Planner, PlannerConfig

    limits, start = standard_problem()
    target = TargetGrid(values, limits.workspace_mm)
    best: Any = None
    runs = []
    for init, n in starts:
        cfg = PlannerConfig(max_iter=REFERENCE_MAX_ITER, lbfgs_memory=REFERENCE_LBFGS_MEMORY,
                            obj_change_tol=REFERENCE_OBJ_CHANGE_TOL, acceptable_iter=15,
                            init=init, init_lanes=n, max_wall_s=600.0)  # type: ignore[arg-type]
        res = Planner(limits, cfg).solve(target, start)
        runs.append({"init": init, "lanes": n, "objective": res.objective, "iterations": res.iterations,
                     "status": res.status, "solve_cpu_s": res.solve_cpu_s,
                     "kl_sigma5": res.evaluate(target, limits.workspace_mm)["kl_sigma5"]})
        if not res.status.startswith("fallback"):
            if best is None or res.objective < best.objective:
                best = res
    if best is None:
        raise RuntimeError("no reference start gave a feasible plan")
    fig = best.evaluate(target, limits.workspace_mm)
    return {"path": np.vstack([best.t, best.x, best.y]), "objective": float(best.objective),
            "figures": {k: float(fig[k]) for k in ("kl_sigma5", "erg_K20", "erg_K10", "path_mm")},
            "starts": runs}


def save_family(out_dir: Path, targets: dict[str, np.ndarray], refs: dict[str, dict[str, Any]],
                meta: dict[str, Any]) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    names = sorted(targets)
    arrays: dict[str, np.ndarray] = {"names": np.array(names)}
    for n in names:
        arrays[f"target/{n}"] = targets[n]
        arrays[f"ref_path/{n}"] = np.asarray(refs[n]["path"], float)
    summary = {n: {**refs[n]["figures"], "objective": refs[n]["objective"], "starts": refs[n]["starts"]}
               for n in names}
    arrays["meta"] = np.array(json.dumps({**meta, "references": summary}))
    path = out_dir / DATA_FILE.name
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    (out_dir / HASH_FILE.name).write_text(f"{digest}  {DATA_FILE.name}\n")
    return path


def load_family(path: Path = DATA_FILE) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]], dict[str, Any]]:
    """(targets, reference figures, metadata) of the stored family."""
    from hapctl.errors import DataError

    if not path.is_file():
        raise DataError(f"no planning family at {path} (regenerate: python -m hapctl.benchmarks.plan_family)")
    with np.load(path, allow_pickle=False) as z:
        names = [str(n) for n in z["names"]]
        targets = {n: np.asarray(z[f"target/{n}"]) for n in names}
        meta = json.loads(str(z["meta"]))
    return targets, meta.pop("references"), meta


def reference_paths(path: Path = DATA_FILE) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {str(n): np.asarray(z[f"ref_path/{n}"]) for n in z["names"]}


def file_digest(path: Path = DATA_FILE) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=Path, default=Path("runs"), help="folder with whole_<scene> runs")
    ap.add_argument("--out", type=Path, default=DATA_DIR)
    ap.add_argument("--seed", type=int, default=FAMILY_SEED)
    ap.add_argument("--cache", type=Path, default=None, help="keep each target's reference here (resumable)")
    ap.add_argument("--synthetic-only", action="store_true", help="only the generated targets (no runs)")
    ap.add_argument("--reverse", action="store_true", help="solve in reverse order (a second process on the same cache)")
    ap.add_argument("--scenes", nargs="*", default=list(SCENES), help="scenes whose runs give entropy targets")
    ap.add_argument("--no-save", action="store_true", help="only fill the cache")
    a = ap.parse_args(argv)
    targets = synthetic_targets(a.seed)
    if not a.synthetic_only:
        targets.update(entropy_targets(a.runs, tuple(a.scenes)))
    refs: dict[str, dict[str, Any]] = {}
    for name in (sorted(targets, reverse=True) if a.reverse else list(targets)):
        v = targets[name]
        t0 = time.process_time()
        cached = a.cache / f"{name}.json" if a.cache else None
        if cached is not None and cached.is_file():
            refs[name] = json.loads(cached.read_text())
            refs[name]["path"] = np.asarray(refs[name]["path"])
            continue
        refs[name] = reference_solve(v)
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            cached.write_text(json.dumps({**refs[name], "path": refs[name]["path"].tolist()}))
        f = refs[name]["figures"]
        print(f"{name:22s} kl {f['kl_sigma5']:.4f} erg_K20 {f['erg_K20'] * 1e6:.4f}e-6 "
              f"({time.process_time() - t0:.0f} s cpu) {[s['iterations'] for s in refs[name]['starts']]}",
              flush=True)
    meta = {"seed": a.seed, "scenes": list(SCENES), "max_iter": REFERENCE_MAX_ITER,
            "lbfgs_memory": REFERENCE_LBFGS_MEMORY, "obj_change_tol": REFERENCE_OBJ_CHANGE_TOL,
            "starts": [list(x) for x in REFERENCE_STARTS]}
    if not a.no_save:
        print(save_family(a.out, targets, refs, meta))


if __name__ == "__main__":
    main()
