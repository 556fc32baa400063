"""ModelConfig: every number of the paper's CVAE, its condition encoding and its training budget.

The defaults are the paper's (section "Model Architecture") except where the paper says nothing
(learning rate, KL weight, the training budget, the variance bounds) and the condition encoding:
`fourier` is the default because the plain scaled coordinates of the paper fail the
position-dependence test (tests/model/test_salience.py; DESIGN.md, "What a quick feasibility study
found"). `plain` stays selectable for the studies that compare the two.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

from hapctl.config import check

Encoding = Literal["plain", "fourier"]
Coupling = Literal["append", "gate"]

# Fields that define the network's weights and what its inputs mean. A checkpoint whose values of
# these differ from the configured model cannot be loaded into it (CheckpointError names them).
ARCHITECTURE_FIELDS = (
    "data_dim",
    "cond_dim",
    "latent_dim",
    "depth",
    "first_width",
    "taper",
    "workspace_mm",
    "condition_encoding",
    "fourier_features",
    "fourier_bandwidth_mm",
    "fourier_seed",
    "motion_condition",
    "motion_scale_mm_s",
    "motion_coupling",
    "grid_cell_mm",
    "grid_channels",
    "logvar_min",
    "logvar_max",
)

# Architecture fields added after checkpoints were first written, with the value that a
# checkpoint without them was made with.
ARCHITECTURE_LATER = {"grid_cell_mm": 0.0, "grid_channels": 8, "motion_coupling": "append"}


@dataclass(frozen=True)
class ModelConfig:
    """The CVAE and its online training. Units per field; validated when built."""

    data_dim: int = 57
    """Data input D: three consecutive 19-electrode readings, each value normalised to [0, 1]."""
    cond_dim: int = 2
    """Condition: the sensor position (x_mm, y_mm) in the scene frame."""
    latent_dim: int = 6
    """Latent dimension; the encoder outputs a diagonal Gaussian (mu, logvar) over it."""
    depth: int = 4
    """Hidden fully connected layers in each half (encoder, decoder)."""
    first_width: int = 300
    """Width of the encoder's first hidden layer (and the decoder's last: the halves mirror)."""
    taper: float = 0.8
    """Each next encoder layer is `taper` times as wide (rounded): 300, 240, 192, 154."""
    leaky_slope: float = 0.01
    """Negative slope of the leaky ReLU on every hidden layer (torch's default)."""
    dropout: float = 0.2
    """Dropout probability after every hidden activation, during training only."""
    init_a: float = math.sqrt(5.0)
    """Kaiming-uniform `a` of every weight (sqrt(5) is torch's default for nn.Linear)."""
    batch_size: int = 256
    """Samples per optimiser step."""
    workspace_mm: tuple[float, float, float, float] = (0.0, 0.0, 145.0, 145.0)
    """Rectangle x0, y0, x1, y1 (mm) the condition is scaled over inside the model."""
    condition_encoding: Encoding = "fourier"
    """`plain`: coordinates scaled to [-1, 1] (the paper). `fourier`: random Fourier features."""
    fourier_features: int = 64
    """Random frequencies of the `fourier` encoding; it feeds 2 * fourier_features values (cos, sin)."""
    fourier_bandwidth_mm: float = 8.0
    """Length scale l (mm) of the `fourier` encoding: frequencies ~ N(0, 1/l^2) rad/mm per axis.
    Smaller resolves finer spatial structure; of the order of the sensor's footprint."""
    fourier_seed: int = 0
    """Seed of the random frequencies (stored in the weights as a buffer)."""
    motion_condition: bool = False
    """Condition on the sensor's velocity too: c = (x_mm, y_mm, vx_mm_s, vy_mm_s). A BioTac's
    readings depend on how it slides (skin shear, the tilted fingertip leading or trailing over
    an edge), not only on where it is; the paper conditions on position alone."""
    motion_scale_mm_s: float = 60.0
    """Velocities enter the network divided by this (mm/s); also the speed at which entropy and
    epistemic maps are evaluated, averaged over `MAP_HEADINGS` directions."""
    motion_coupling: Coupling = "append"
    """How the velocity (`motion_condition`) enters. `append`: the scaled velocity v is appended to
    the encoded position (the default). `gate`: besides, the decoder's mean (before its sigmoid)
    gets a term linear in v with gains read off its last hidden layer, mean = sigmoid(a(h) +
    B_x(h) v_x + B_y(h) v_y): a sliding contact's friction lies along the velocity and the skin's
    shear response grows with it, so the readings have a part that changes sign with the direction
    of sliding at every place. docs/science.md §35: it fits the leaf's noiseless signal closer, and
    in the loop it helps the random walk, not active; off by default."""
    grid_cell_mm: float = 0.0
    """A learnt feature grid in the condition: with a cell > 0 (mm), the position also enters as
    `grid_channels` values read bilinearly off a trainable grid of nodes this far apart over the
    workspace (clamped to its edge outside it), beside the Fourier features. Each node's values
    are fitted only by the samples within one cell of it: a local prior (a sensor's reading is a
    function of the surface under it), where the Fourier features' weights are shared by the whole
    scene. The grid starts at zero, so a new model is the Fourier model's. 0: no grid (the
    default; the paper has none). docs/science.md §34."""
    grid_channels: int = 8
    """Values per node of the feature grid (`grid_cell_mm`)."""
    nll_beta: float = 0.0
    """beta of the beta-NLL (Seitzer et al., "On the pitfalls of heteroscedastic uncertainty
    estimation with probabilistic neural networks", ICLR 2022): each sample's NLL is weighted by
    its predicted sigma^(2 beta), held constant in the gradient (and normalised over the batch).
    0 is the plain Gaussian NLL (the paper), whose gradient on the mean is divided by sigma^2, so
    the mean is fitted least where the predicted noise is highest; 1 gives the mean the gradient
    of a squared error. The optimum sigma^2 stays the expected squared error for every beta."""
    kl_weight: float = 1.0
    """Weight beta of the KL term: loss = NLL + beta * KL (per sample, averaged over the batch)."""
    learning_rate: float = 1e-3
    """Adam learning rate (the first, with a decay: `learning_rate_half_life_s`)."""
    learning_rate_half_life_s: float = 0.0
    """A decay of the learning rate over the data: after t seconds of data credited to the
    trainer (`OnlineTrainer.train_for`), Adam's step is learning_rate * 2^(-t / half life), and
    never under `learning_rate_min`. A large step while data is scarce, a smaller one as it
    accumulates (docs/science.md §24-§25). Steps outside the data budget (`train_steps`) take the
    rate of the data credited so far. 0: a constant rate (the default)."""
    learning_rate_min: float = 0.0
    """Floor of the decayed learning rate; at most `learning_rate`."""
    weight_decay: float = 0.0
    """Adam (L2) weight decay."""
    steps_per_data_s: float = 20.0
    """Training budget: optimiser steps owed per second of newly collected data."""
    replay_cell_mm: float = 0.0
    """Balanced replay: with a cell size > 0 (mm), each optimiser step draws its batch with
    probability inversely proportional to how many samples the trainer holds in the same square
    cell of the scene (by position), so the batches are spread evenly over the area visited
    however unevenly a strategy visited it: a covariate-shift correction of the training
    distribution towards the test raster's even one (docs/science.md §26). The weights are
    those of the samples held when a `train_for` call begins. 0: every sample alike (uniform
    draws, the default)."""
    replay_power: float = -1.0
    """With `replay_cell_mm` > 0, a sample's draw probability is proportional to the samples in
    its cell to this power: -1 spreads the batches evenly over the cells visited (balanced
    replay), 0 draws every sample alike, +1 weighs the cells a strategy visited often more
    still (emphasised replay, docs/science.md §26). A strategy that visits the scene evenly is
    hardly changed by either."""
    ema_decay: float = 0.0
    """Polyak averaging of the weights: with d > 0 the trainer also keeps an exponential moving
    average of its weights, moved (1 - d) of the way to the trained weights after every
    optimiser step, and serves that average wherever the model is read (entropy and epistemic
    maps, evaluation, checkpoints' `model`); training goes on on the trained weights. The
    average spans about 1 / (1 - d) steps: 200 at 0.995, 10 s of data at 20 steps per data
    second; it lags the trained weights by about as much, which shows in the first episode.
    0: the trained weights themselves (the paper; the default). docs/science.md §13: at 0.995
    the final model of a replayed run is 2-5 % better for every strategy; in the loop the random
    walk gains up to 7 % (median 3 %), active up to 4 % on the leaf and leather_triangles but
    loses on 3 of 6 acrylic_shapes runs, so active's lead shrinks and the default stays 0."""
    logvar_min: float = -14.0
    """Soft lower bound of the decoder's log sigma^2 (sigma = 0.0009 at -14)."""
    logvar_max: float = 2.0
    """Soft upper bound of the decoder's log sigma^2."""

    def __post_init__(self) -> None:
        for name in ("data_dim", "cond_dim", "latent_dim", "depth", "first_width", "batch_size",
                     "fourier_features", "grid_channels"):
            value = getattr(self, name)
            check(isinstance(value, int) and not isinstance(value, bool) and value > 0, name,
                  f"must be a positive integer, got {value!r}")
        check(self.cond_dim == 2, "cond_dim", f"the condition is a 2-d position, got {self.cond_dim}")
        check(0.0 < self.taper <= 1.0, "taper", f"must be in (0, 1], got {self.taper}")
        check(min(self.widths) >= 1, "taper", f"layers taper to zero width: {self.widths}")
        check(0.0 <= self.leaky_slope < 1.0, "leaky_slope", f"must be in [0, 1), got {self.leaky_slope}")
        check(0.0 <= self.dropout < 1.0, "dropout", f"must be in [0, 1), got {self.dropout}")
        check(math.isfinite(self.init_a) and self.init_a >= 0.0, "init_a",
              f"must be finite and >= 0, got {self.init_a}")
        check(len(self.workspace_mm) == 4 and all(math.isfinite(v) for v in self.workspace_mm),
              "workspace_mm", f"must be 4 finite numbers x0, y0, x1, y1, got {self.workspace_mm!r}")
        x0, y0, x1, y1 = self.workspace_mm
        check(x1 > x0 and y1 > y0, "workspace_mm", f"is empty: {self.workspace_mm!r}")
        check(self.condition_encoding in ("plain", "fourier"), "condition_encoding",
              f"must be 'plain' or 'fourier', got {self.condition_encoding!r}")
        check(math.isfinite(self.fourier_bandwidth_mm) and self.fourier_bandwidth_mm > 0.0,
              "fourier_bandwidth_mm", f"must be positive, got {self.fourier_bandwidth_mm}")
        check(math.isfinite(self.motion_scale_mm_s) and self.motion_scale_mm_s > 0.0,
              "motion_scale_mm_s", f"must be positive, got {self.motion_scale_mm_s}")
        check(self.motion_coupling in ("append", "gate"), "motion_coupling",
              f"must be 'append' or 'gate', got {self.motion_coupling!r}")
        check(self.motion_coupling == "append" or self.motion_condition, "motion_coupling",
              f"{self.motion_coupling!r} needs motion_condition = true")
        check(math.isfinite(self.grid_cell_mm) and self.grid_cell_mm >= 0.0, "grid_cell_mm",
              f"must be >= 0 (0: no grid), got {self.grid_cell_mm}")
        if self.grid_cell_mm > 0.0:
            check(self.grid_shape[0] * self.grid_shape[1] <= 1_000_000, "grid_cell_mm",
                  f"{self.grid_cell_mm} mm makes {self.grid_shape} nodes over the workspace; "
                  f"at most a million")
        check(math.isfinite(self.nll_beta) and 0.0 <= self.nll_beta <= 1.0, "nll_beta",
              f"must be in [0, 1], got {self.nll_beta}")
        check(math.isfinite(self.kl_weight) and self.kl_weight >= 0.0, "kl_weight",
              f"must be >= 0, got {self.kl_weight}")
        check(math.isfinite(self.learning_rate) and self.learning_rate > 0.0, "learning_rate",
              f"must be positive, got {self.learning_rate}")
        check(math.isfinite(self.learning_rate_half_life_s) and self.learning_rate_half_life_s >= 0.0,
              "learning_rate_half_life_s",
              f"must be >= 0 (0: a constant rate), got {self.learning_rate_half_life_s}")
        check(math.isfinite(self.learning_rate_min) and 0.0 <= self.learning_rate_min <= self.learning_rate,
              "learning_rate_min",
              f"must be in [0, learning_rate = {self.learning_rate}], got {self.learning_rate_min}")
        check(math.isfinite(self.weight_decay) and self.weight_decay >= 0.0, "weight_decay",
              f"must be >= 0, got {self.weight_decay}")
        check(math.isfinite(self.steps_per_data_s) and self.steps_per_data_s >= 0.0,
              "steps_per_data_s", f"must be >= 0, got {self.steps_per_data_s}")
        check(math.isfinite(self.replay_cell_mm) and self.replay_cell_mm >= 0.0, "replay_cell_mm",
              f"must be >= 0 (0: uniform draws), got {self.replay_cell_mm}")
        check(math.isfinite(self.replay_power) and -4.0 <= self.replay_power <= 4.0, "replay_power",
              f"must be in [-4, 4], got {self.replay_power}")
        check(math.isfinite(self.ema_decay) and 0.0 <= self.ema_decay < 1.0, "ema_decay",
              f"must be in [0, 1), got {self.ema_decay}")
        check(math.isfinite(self.logvar_min) and math.isfinite(self.logvar_max)
              and self.logvar_max > self.logvar_min, "logvar_max",
              f"must exceed logvar_min ({self.logvar_min}), got {self.logvar_max}")

    def learning_rate_at(self, data_s: float) -> float:
        """Adam's step after `data_s` seconds of data (see `learning_rate_half_life_s`)."""
        if self.learning_rate_half_life_s == 0.0:
            return self.learning_rate
        decayed = self.learning_rate * 2.0 ** (-max(data_s, 0.0) / self.learning_rate_half_life_s)
        return max(decayed, self.learning_rate_min)

    @property
    def widths(self) -> tuple[int, ...]:
        """Encoder hidden widths, first to last; the decoder uses them reversed."""
        return tuple(round(self.first_width * self.taper**i) for i in range(self.depth))

    @property
    def cond_width(self) -> int:
        """Columns of a condition array: the position, and the velocity with `motion_condition`."""
        return self.cond_dim + (2 if self.motion_condition else 0)

    @property
    def cond_features(self) -> int:
        """Number of values the encoded condition feeds into each half."""
        pos = self.cond_dim if self.condition_encoding == "plain" else 2 * self.fourier_features
        grid = self.grid_channels if self.grid_cell_mm > 0.0 else 0
        return pos + grid + (2 if self.motion_condition else 0)

    @property
    def grid_shape(self) -> tuple[int, int]:
        """Nodes (rows along y, columns along x) of the feature grid: the first at the
        workspace's lower corner, `grid_cell_mm` apart, enough to reach its far edges."""
        x0, y0, x1, y1 = self.workspace_mm
        cell = self.grid_cell_mm
        return (math.ceil((y1 - y0) / cell - 1e-9) + 1, math.ceil((x1 - x0) / cell - 1e-9) + 1)

    def replace(self, **changes: object) -> ModelConfig:
        """A copy with `changes` applied (validated)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def architecture(self) -> dict[str, object]:
        """The fields that define the weights (see ARCHITECTURE_FIELDS), as plain values."""
        out: dict[str, object] = {}
        for name in ARCHITECTURE_FIELDS:
            value = getattr(self, name)
            out[name] = list(value) if isinstance(value, tuple) else value
        return out
