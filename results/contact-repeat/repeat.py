"""Is the simulated contact repeatable, and how smooth is it? (docs/science.md §16)

The noise floor pairs two passes of the test raster window by window, which is exact only if
the physics repeats. In one lockstep world, one lane along x at 60 mm/s is run three times, each
after a different approach; the windows' normal force and noiseless electrode response are
compared position by position. Then the ripple of the first pass: its deviation from a moving
average over 5 windows (3 mm), on the windows at least 10 mm from any feature (the bare token).

    python results/contact-repeat/repeat.py SCENE Y_MM   # e.g. leaf 130
"""

import sys

import numpy as np

from hapctl.loop.plants import SimPlant
from sim.scenes import load_scene

SPEED_MM_S = 60.0


def main(scene_name: str, y_mm: float) -> None:
    scene = load_scene(scene_name)
    plant = SimPlant.create(scene, None, seed=1)
    world, gantry = plant.rig.world, plant.gantry
    samples: list = []
    poll = world.poll_tactile

    def keep() -> list:
        out = poll()
        samples.extend(out)
        return out

    world.poll_tactile = keep  # the rig drains the world; the truth rides on its samples

    def run_to(x: float, y: float) -> list:
        samples.clear()
        gantry.move_to(x, y, SPEED_MM_S * 60.0)
        while gantry.busy():
            plant.advance(0.5)
        plant.advance(0.05)
        return list(samples)

    x0, _, x1, _ = scene.workspace_mm
    passes = []
    for approach in ((x0 + 2, y_mm), (x0 + 2, y_mm - 20), (x0 + 2, y_mm + 7)):
        run_to(*approach)
        run_to(x0 + 1, y_mm)
        passes.append(run_to(x1 - 1, y_mm))
    plant.close()

    def columns(fr: list) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x = np.array([f.x_mm for f in fr])
        bare = ~scene.feature_map().sample(x, np.array([f.y_mm for f in fr]), "salient", radius_mm=10.0)
        m = (x > x0 + 10) & (x < x1 - 10) & (np.array([f.speed_mm_s for f in fr]) > 0.9 * SPEED_MM_S)
        return x[m], np.array([f.force_n for f in fr])[m], np.stack([f.response_counts for f in fr])[m], bare[m]

    xa, fa, ra, bare = columns(passes[0])
    for k in (1, 2):
        xb, fb, rb, _ = columns(passes[k])
        rbi = np.stack([np.interp(xa, xb, rb[:, e]) for e in range(rb.shape[1])], axis=1)
        print(f"pass 0 against pass {k}: {len(xa)} windows; force differs by {np.abs(fa - np.interp(xa, xb, fb)).max():.2e} N "
              f"at most, the response by {np.abs(ra - rbi).max():.2e} counts")
    kernel = np.ones(5) / 5
    inner = np.zeros(len(xa), bool)
    inner[5:-5] = True
    use = inner & bare & (np.convolve(bare, np.ones(11), mode="same") >= 11)  # a run of bare windows
    if not use.any():
        sys.exit(f"no windows on the bare token at y = {y_mm} mm")
    df = (fa - np.convolve(fa, kernel, mode="same"))[use]
    dr = np.stack([(ra[:, e] - np.convolve(ra[:, e], kernel, mode="same"))[use] for e in range(ra.shape[1])], axis=1)
    print(f"on the bare token ({int(use.sum())} windows): mean force {fa[use].mean():.3f} N, ripple {np.sqrt(np.mean(df ** 2)):.4f} N rms; "
          f"response ripple {np.sqrt(np.mean(dr ** 2)):.2f} counts rms per value, {np.sqrt(np.mean(dr ** 2, axis=0)).max():.2f} "
          "on the worst electrode")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python results/contact-repeat/repeat.py SCENE Y_MM")
    main(sys.argv[1], float(sys.argv[2]))
