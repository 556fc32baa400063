"""Settings of the closed loop (the `[loop]` table of a run's TOML)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from hapctl.config import check

Strategy = Literal["active", "epistemic", "information", "uniform", "random", "raster"]
STRATEGIES: tuple[str, ...] = ("active", "epistemic", "information", "uniform", "random", "raster")
ERGODIC: tuple[str, ...] = ("active", "epistemic", "information", "uniform")  # planned by the ergodic planner
SPREAD: tuple[str, ...] = ("epistemic", "information")  # plan on the spread over dropout masks
TEST_NOISE: tuple[str, ...] = ("own", "run")  # the test pass's noise stream (`test_noise`)
CONSOLIDATION_WEIGHTINGS: tuple[str, ...] = ("uniform", "online")  # `consolidate_weighting`
CONSOLIDATION_STARTS: tuple[str, ...] = ("fresh", "online")  # `consolidate_start`
TRAIN_FROM_SAMPLES = 16  # the loop's online trainer takes its first step once it holds this many


@dataclass(frozen=True)
class LoopConfig:
    """How a run explores. Every strategy spends the same path budget under the same limits."""

    strategy: Strategy = "active"
    """active: plan on the entropy of the decoder's output (the paper; aleatoric: high where the
    signal is irreducibly variable); epistemic: plan on the model's own uncertainty, the spread of
    its prediction over dropout masks (high where data is missing); information: plan on the
    expected information gain of a reading, 0.5 log(1 + spread / predicted noise variance)
    (`hapctl.model.information_map`: the epistemic spread measured against the aleatoric noise);
    uniform: ergodic coverage of a uniform target (the same machinery without the model's
    feedback); random: a random walk; raster: a lawnmower path."""
    budget_mm: float = 20_000.0
    """Total path length of the run (mm); the last episode is cut where the budget runs out."""
    budget_s: float = 0.0
    """Time budget of the run (s of episodes, as the gantry ran them); 0: none. With both, the
    run ends at whichever is spent first: set `budget_mm` high for an equal-time protocol."""
    vmax_mm_s: float = 0.0
    """Speed limit of every plan, per axis (mm/s); 0: the gantry's own. Never above the gantry's."""
    amax_mm_s2: float = 0.0
    """Acceleration limit of every plan, per axis (mm/s^2); 0: the gantry's own."""
    chunk_s: float = 0.5
    """Plant time between two updates of alignment and training (s)."""
    plan_lead: float = 0.5
    """Share of an episode after which the next episode is planned (on the model as it is then)."""
    entropy_cells: int = 50
    """Cells per axis of the entropy map and of the planner's target."""
    latents: int = 8
    """Latent vectors averaged in each entropy map (drawn from the preceding round's data)."""
    epistemic_passes: int = 16
    """Dropout masks whose spread makes the `epistemic` and `information` strategies' maps."""
    exploration_floor: float = 0.05
    """Least share of the target's mass on the low-entropy part of the scene."""
    target_power: float = 1.0
    """Tempering of the target (`active`, `epistemic`, `information`): the shifted map is raised
    to this power before it is normalised. 1 is the paper's target; above 1 the mass gathers on
    the cells the model is least sure of (docs/science.md §10)."""
    target_allocation: Literal["entropy", "neyman"] = "entropy"
    """How `active` turns its entropy map into a target: "entropy", mass in proportion to the
    entropy above its least value (the paper), or "neyman", mass in proportion to the predicted
    noise's standard deviation, exp(H / dim) (Neyman's allocation: it minimises the summed
    variance of local means for a given number of samples; `hapctl.model.neyman_target`)."""
    baseline_speed_mm_s: float = 60.0
    """Mean speed used to size a random-walk or raster episode: path per episode = this times
    the planner's horizon (`[planner] horizon_s`, the duration of an episode)."""
    test_lane_mm: float = 4.0
    """Lane spacing of the dense raster pass that collects the held-out test set (mm)."""
    test_speed_mm_s: float = 60.0
    """Speed of the test raster pass (mm/s)."""
    lane_axes: Literal["x", "alternate"] = "alternate"
    """Direction of the lanes of the ergodic planner's lawnmower guess: "alternate" (x, y, x,
    ... by episode) or "x" every episode (the runs before it). The solve keeps much of its
    guess, so plans of one direction train a velocity-conditioned model in that direction only;
    alternating took active / random from 0.78-0.86 to 0.69-0.74 at equal path and from
    0.90-0.96 to 0.78-0.84 at equal time (docs/science.md §8)."""
    test_axes: Literal["x", "xy"] = "xy"
    """Directions of the test raster's lanes: "xy", a pass along x and one along y (a model
    conditioned on the sensor's velocity is scored in both directions; docs/science.md §8), or
    "x", the one pass along x that every run before it was scored on."""
    test_noise: Literal["own", "run"] = "own"
    """Noise stream of the simulated test pass: "own", a stream of its own (the test raster is a
    pass of its own, with its own noise and drift), or "run", the stream the run itself reads
    with, so that the test repeats the run's noise, glitches and drift walk reading for reading
    and the run's model has learnt the test's drift (every run before this setting existed was
    scored so; docs/science.md §19)."""
    feature_radius_mm: float = 5.0
    """Cells within this distance of an edge or object count as feature cells in the metrics (mm)."""
    tare_span_counts: float = 800.0
    """Half-width of the normalisation range around the rest value of each electrode (counts):
    pressing lowers a BioTac's electrode counts and lifting off raises them, each by up to about
    the ~1000-count span of the electrode's response."""
    reference_levels: bool = True
    """Report the scene's reference levels beside the learning curve (noise floor, ceiling;
    hapctl.loop.references), computed once per scene, seed and settings and cached."""
    ceiling_lane_mm: float = 2.0
    """Lane spacing of the dense raster the ceiling model is trained on (mm)."""
    ceiling_max_steps: int = 10_000
    """Most optimiser steps of the ceiling model (it stops earlier when it has converged); 0: no
    ceiling (the test variance and the noise floor only: sweeps skip the dense raster and the
    offline training, minutes per scene and seed)."""
    consolidate_max_steps: int = 0
    """After the last episode, train a fresh model offline on all the run's samples until
    held-out stretches of its path stop improving, at most this many optimiser steps (the
    reference ceiling's procedure, `hapctl.loop.references.consolidate`), and make it the run's
    final model: the summary's figures are then the consolidated model's, the online model's
    under `online` (docs/science.md §30). Compute after the exploration, not sensor time. 0:
    none, the online model is the result (the paper)."""
    consolidate_learning_rate: float = 3e-4
    """Learning rate of the consolidation (the rate at which the default model fits a scene
    closest; docs/science.md §29)."""
    consolidate_weighting: str = "uniform"
    """How the consolidation weighs the run's samples: "uniform", every sample alike; "online",
    as the online trainer's batches drew them (each step from the samples held then, so the
    early samples far more often than the late; docs/science.md §31)."""
    consolidate_start: str = "fresh"
    """Where the consolidation starts: "fresh", a newly initialised model (seeded like the
    run's); "online", the online model's final weights, fine-tuned (a fresh optimiser at
    `consolidate_learning_rate`). The online model has trained on the held-out blocks too, so
    with "online" their score favours stopping early; it is checked before the first step as
    well, so the online model itself is kept when no step improves on it (docs/science.md §32)."""
    seed: int = 0

    def __post_init__(self) -> None:
        check(self.strategy in STRATEGIES, "loop.strategy", f"must be one of {', '.join(STRATEGIES)}")
        check(self.budget_mm > 0, "loop.budget_mm", "must be positive")
        check(self.budget_s >= 0, "loop.budget_s", "must not be negative (0: no time budget)")
        check(self.vmax_mm_s >= 0, "loop.vmax_mm_s", "must not be negative (0: the gantry's)")
        check(self.amax_mm_s2 >= 0, "loop.amax_mm_s2", "must not be negative (0: the gantry's)")
        check(0 < self.chunk_s <= 10.0, "loop.chunk_s", "must be in (0, 10] s")
        check(0.0 <= self.plan_lead < 1.0, "loop.plan_lead", "must be in [0, 1)")
        check(self.entropy_cells >= 4, "loop.entropy_cells", "must be at least 4")
        check(self.latents >= 1, "loop.latents", "must be at least 1")
        check(self.epistemic_passes >= 2, "loop.epistemic_passes", "must be at least 2")
        check(0.0 <= self.exploration_floor < 1.0, "loop.exploration_floor", "must be in [0, 1)")
        check(0.0 < self.target_power <= 10.0, "loop.target_power", "must be in (0, 10]")
        check(self.target_allocation in ("entropy", "neyman"), "loop.target_allocation",
              "must be \"entropy\" or \"neyman\"")
        check(self.target_allocation == "entropy" or self.target_power == 1.0, "loop.target_power",
              "tempers the paper's entropy target only: leave it at 1 with target_allocation = \"neyman\"")
        check(self.baseline_speed_mm_s > 0, "loop.baseline_speed_mm_s", "must be positive")
        check(self.test_lane_mm > 0, "loop.test_lane_mm", "must be positive")
        check(self.test_speed_mm_s > 0, "loop.test_speed_mm_s", "must be positive")
        check(self.test_axes in ("x", "xy"), "loop.test_axes", "must be \"x\" or \"xy\"")
        check(self.test_noise in TEST_NOISE, "loop.test_noise", f"must be one of {', '.join(TEST_NOISE)}")
        check(self.lane_axes in ("x", "alternate"), "loop.lane_axes", "must be \"x\" or \"alternate\"")
        check(self.tare_span_counts > 0, "loop.tare_span_counts", "must be positive")
        check(self.feature_radius_mm >= 0, "loop.feature_radius_mm", "must not be negative")
        check(self.ceiling_lane_mm > 0, "loop.ceiling_lane_mm", "must be positive")
        check(self.ceiling_max_steps >= 0, "loop.ceiling_max_steps",
              "must be 0 (no ceiling) or more")
        check(self.consolidate_max_steps >= 0, "loop.consolidate_max_steps",
              "must be 0 (no consolidation) or more")
        check(0 < self.consolidate_learning_rate <= 0.1, "loop.consolidate_learning_rate",
              "must be in (0, 0.1]")
        check(self.consolidate_weighting in CONSOLIDATION_WEIGHTINGS, "loop.consolidate_weighting",
              f"must be one of {', '.join(CONSOLIDATION_WEIGHTINGS)}")
        check(self.consolidate_start in CONSOLIDATION_STARTS, "loop.consolidate_start",
              f"must be one of {', '.join(CONSOLIDATION_STARTS)}")
