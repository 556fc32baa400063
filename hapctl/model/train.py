"""Online training of the CVAE while data arrives, with a budget counted per second of data.

`OnlineTrainer.add` may be called from a collection thread while `train_for` runs in another:
each optimiser step draws its batch (uniformly, with replacement) from all samples added so far
(with `config.replay_cell_mm` > 0, from those held when the call began, each with a probability
set by the samples in its cell of the scene: `replay_weights`).
`train_for(collected_s)` runs the steps owed for that many seconds of newly collected data,
`config.steps_per_data_s * collected_s`, carrying the fractional remainder to the next call, so
that how much the model trains does not depend on how fast the machine is. All randomness of
training (batches, dropout, reparameterisation noise) comes from one generator seeded with
`seed`, and the initial weights from `seed` too: two trainers fed the same data in the same
order (lockstep) end bit-for-bit equal. Training runs on `threads` torch threads (default 1,
set for the calling thread during `train_for` and restored after): results then do not depend on
the machine's core count, the other core stays free for collection and entropy maps, and a busy
machine does not stall an OpenMP team at every one of the ~100 small kernels of a step.

With `config.ema_decay` > 0 the trainer also keeps a moving average of its weights (torch's
`AveragedModel` with an exponential average, updated after every step) and serves it as
`served_model`: entropy maps, evaluation and checkpoints read the average, while the optimiser
goes on with the trained weights. A constant-rate Adam ends a run at a noisy point; on the
runs of docs/science.md §13 the average's final model is 2-5 % better from the same data.

A non-finite loss stops training with TrainingDiverged; the model and optimiser are put back to
the state after the last call that finished with finite weights. Checkpoints are plain
`torch.save` dicts of tensors and numbers (loaded with `weights_only=True`); one from another
architecture raises CheckpointError naming the mismatched fields.
"""

from __future__ import annotations

import copy
import io
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from hapctl.config import from_mapping, to_mapping
from hapctl.errors import CheckpointError, ConfigError, DataError, TrainingDiverged
from hapctl.model.config import ARCHITECTURE_FIELDS, ARCHITECTURE_LATER, ModelConfig
from hapctl.model.cvae import CVAE
from hapctl.model.data import check_pairs

CHECKPOINT_FORMAT = "hapctl.cvae/1"


def _seeded_model(config: ModelConfig, seed: int) -> CVAE:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return CVAE(config)


def _architecture_mismatch(saved: dict[str, Any], config: ModelConfig) -> list[str]:
    mine = config.architecture()
    diffs = []
    for name in ARCHITECTURE_FIELDS:
        theirs = saved.get(name, ARCHITECTURE_LATER.get(name, "<missing>"))
        if isinstance(theirs, tuple):
            theirs = list(theirs)
        if theirs != mine[name]:
            diffs.append(f"{name}: checkpoint {theirs!r}, model {mine[name]!r}")
    return diffs


def _read_checkpoint(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"checkpoint not found: {p}")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt or foreign file
        raise CheckpointError(f"{p} is not a readable checkpoint: {exc}") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{p} is not a hapctl CVAE checkpoint (format {found!r}, "
                              f"expected {CHECKPOINT_FORMAT!r})")
    return state


def _load_weights(model: CVAE, weights: dict[str, torch.Tensor], where: str) -> None:
    mine = model.state_dict()
    missing = sorted(set(mine) - set(weights))
    extra = sorted(set(weights) - set(mine))
    if missing or extra:
        raise CheckpointError(f"{where}: weights do not match the model (missing {missing[:3]}, "
                              f"unexpected {extra[:3]})")
    for key, tensor in weights.items():
        if tuple(tensor.shape) != tuple(mine[key].shape):
            raise CheckpointError(f"{where}: {key} has shape {tuple(tensor.shape)} in the checkpoint, "
                                  f"{tuple(mine[key].shape)} in the model")
    model.load_state_dict(weights)


def config_from_checkpoint(path: str | Path) -> ModelConfig:
    """The ModelConfig a checkpoint was saved with."""
    state = _read_checkpoint(path)
    try:
        return from_mapping(ModelConfig, state["config"])
    except (KeyError, ConfigError) as exc:
        raise CheckpointError(f"{path}: invalid model config in the checkpoint: {exc}") from exc


def load_model(path: str | Path, config: ModelConfig | None = None) -> CVAE:
    """A CVAE with the weights of checkpoint `path` (eval mode). With `config`, the checkpoint's
    architecture must match it (CheckpointError names the fields that differ)."""
    return model_from_state(_read_checkpoint(path), str(path), config)


def model_from_state(state: dict[str, Any], where: str, config: ModelConfig | None = None) -> CVAE:
    """The CVAE (eval mode) of a checkpoint dict already read (e.g. an episode's `model.pt`
    bytes through `torch.load`); with `config`, the architecture must match it."""
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{where} is not a hapctl CVAE checkpoint")
    if config is None:
        try:
            config = from_mapping(ModelConfig, state["config"])
        except (KeyError, ConfigError) as exc:
            raise CheckpointError(f"{where}: invalid model config in the checkpoint: {exc}") from exc
    diffs = _architecture_mismatch(state.get("config", {}), config)
    if diffs:
        raise CheckpointError(f"{where}: checkpoint of another architecture: " + "; ".join(diffs))
    model = CVAE(config)
    _load_weights(model, state["model"], where)
    model.eval()
    return model


def model_checkpoint(model: CVAE) -> bytes:
    """The weights of `model` as checkpoint bytes (`torch.save`) that `model_from_state` reads,
    as it reads an episode's `model.pt`; weights only, no optimiser state to train on from."""
    buf = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, "config": to_mapping(model.config),
                "model": copy.deepcopy(model.state_dict())}, buf)
    return buf.getvalue()


def replay_weights(c: np.ndarray, cell_mm: float, power: float = -1.0) -> np.ndarray:
    """Draw probabilities of samples at positions `c[:, :2]` (mm) for replay by cell: each
    sample's is (the samples in its `cell_mm` square cell) ** power, normalised. At -1 (balanced
    replay) every occupied cell is drawn from equally often; at 0 every sample alike."""
    cells = np.floor(np.asarray(c, dtype=np.float64)[:, :2] / cell_mm).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    w = counts[inverse.ravel()].astype(np.float64) ** power
    return w / w.sum()


def online_draw_weights(n: int, first: int) -> np.ndarray:
    """Each of `n` samples' share (in arrival order) of the batches an online trainer drew from
    them: with batches drawn uniformly from the samples held at each step, steps taken at an
    equal rate per sample added and none before `first` samples were held, sample i (1-based)
    was drawn at each step with j >= i samples held with probability 1/j, so its share is
    proportional to the sum of 1/j over j from max(i, first) to n (about ln(n / i)): the early
    samples were drawn far more often than the last ones."""
    if n < 1:
        raise DataError(f"no samples to weigh (n = {n})")
    inv = 1.0 / np.arange(1, n + 1, dtype=np.float64)
    inv[: max(min(first, n), 1) - 1] = 0.0
    w = np.cumsum(inv[::-1])[::-1]
    return w / w.sum()


class OnlineTrainer:
    """Trains a CVAE on a growing, thread-safe dataset; budget in steps per second of data."""

    def __init__(self, config: ModelConfig | None = None, seed: int = 0, threads: int | None = 1) -> None:
        self.config = cfg = config if config is not None else ModelConfig()
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(f"seed must be an integer, got {seed!r}")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ConfigError(f"threads must be a positive integer or None, got {threads!r}")
        self.seed = seed
        self.threads = threads
        self.model = _seeded_model(cfg, seed)
        self.model.train()
        self._ema = self._make_average() if cfg.ema_decay > 0.0 else None
        self.generator = torch.Generator().manual_seed(seed + 1)
        self.optimizer = self._make_optimizer()
        self._data_lock = threading.Lock()
        self._train_lock = threading.Lock()
        self._step_lock = threading.RLock()  # held during each optimiser step and weight swap
        self._x = torch.empty((0, cfg.data_dim), dtype=torch.float32)
        self._c = torch.empty((0, cfg.cond_width), dtype=torch.float32)
        self._n = 0
        self._draw_weights: torch.Tensor | None = None
        self.steps = 0  # optimiser steps taken in total
        self.data_s = 0.0  # seconds of data credited through train_for
        self._owed = 0.0  # fractional steps carried to the next call
        self._good = self._snapshot()

    def _make_average(self) -> AveragedModel:
        avg = AveragedModel(self.model, multi_avg_fn=get_ema_multi_avg_fn(self.config.ema_decay))
        avg.eval()
        avg.requires_grad_(False)
        return avg

    @property
    def served_model(self) -> CVAE:
        """The weights the trainer serves to whoever reads the model (maps, evaluation,
        checkpoints' `model`): the moving average with `ema_decay` > 0, else `model`, the
        weights being trained. Read it between steps (`model_copy` takes a frozen copy)."""
        if self._ema is None:
            return self.model
        served = self._ema.module
        assert isinstance(served, CVAE)
        return served

    def _make_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.model.parameters(), lr=self.config.learning_rate,
                                weight_decay=self.config.weight_decay, fused=True)

    def start_from(self, model: CVAE) -> None:
        """Take `model`'s weights (a CVAE of this trainer's architecture) as the weights to
        train, with the optimiser and the moving average started afresh: a fine-tune from
        another model (the consolidation's `consolidate_start = "online"`). CheckpointError
        when `model` is of another architecture."""
        diffs = _architecture_mismatch(to_mapping(model.config), self.config)
        if diffs:
            raise CheckpointError("the model to start from is of another architecture: " + "; ".join(diffs))
        with self._train_lock, self._step_lock:
            _load_weights(self.model, model.state_dict(), "the model to start from")
            self.model.train()
            if self._ema is not None:
                self._ema = self._make_average()
            self.optimizer = self._make_optimizer()
            self._good = self._snapshot()

    # ------------------------------------------------------------------ data
    def add(self, x: np.ndarray, c: np.ndarray) -> int:
        """Append samples: `x` (N, 57) in [0, 1], `c` (N, 2) positions in mm. Thread-safe.

        Returns the number of samples held after the append. Bad input raises DataError and
        adds nothing."""
        xa, ca = check_pairs(x, c, self.config.data_dim, allow_empty=True,
                             cond_width=self.config.cond_width)
        n_new = xa.shape[0]
        with self._data_lock:
            need = self._n + n_new
            if need > self._x.shape[0]:
                cap = max(1024, need, 2 * self._x.shape[0])
                x_buf = torch.empty((cap, self.config.data_dim), dtype=torch.float32)
                c_buf = torch.empty((cap, self.config.cond_width), dtype=torch.float32)
                x_buf[: self._n] = self._x[: self._n]
                c_buf[: self._n] = self._c[: self._n]
                # Readers hold references to the old buffers and read only rows they saw filled.
                self._x, self._c = x_buf, c_buf
            self._x[self._n: need] = torch.from_numpy(xa)
            self._c[self._n: need] = torch.from_numpy(ca)
            self._n = need
            return need

    @property
    def n_samples(self) -> int:
        with self._data_lock:
            return self._n

    def data(self, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the samples [start, stop) added so far: (x (N, 57), c (N, 2) mm)."""
        with self._data_lock:
            n = self._n
            stop = n if stop is None else min(stop, n)
            start = max(0, min(start, stop))
            return self._x[start:stop].numpy().copy(), self._c[start:stop].numpy().copy()

    def _batch_source(self) -> tuple[torch.Tensor, torch.Tensor, int]:
        with self._data_lock:
            return self._x, self._c, self._n

    def set_draw_weights(self, weights: np.ndarray | None) -> None:
        """Draw each batch from the samples held now with these probabilities (one per sample,
        non-negative, normalised here) instead of uniformly; None: uniformly again. For a fixed
        dataset (an offline consolidation): samples added later are never drawn while weights
        are set. Not with `config.replay_cell_mm` > 0, which sets its own."""
        if weights is None:
            self._draw_weights = None
            return
        if self.config.replay_cell_mm > 0:
            raise ConfigError("draw weights and replay by cell (model.replay_cell_mm > 0) exclude "
                              "each other")
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.n_samples,) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise DataError(f"draw weights must be {self.n_samples} finite non-negative numbers, "
                            f"not all zero (got shape {w.shape})")
        self._draw_weights = torch.from_numpy(w / w.sum())

    # ------------------------------------------------------------------ training
    def owed_steps(self, collected_s: float) -> int:
        """How many steps `train_for(collected_s)` would run now."""
        return math.floor(self._owed + self.config.steps_per_data_s * collected_s + 1e-9)

    def train_for(self, collected_s: float, tick: Callable[[], None] | None = None) -> dict[str, float]:
        """Run the optimiser steps owed for `collected_s` seconds of newly collected data.

        `tick`, if given, is called after every step (a real-time loop services its devices
        there: a few seconds of steps must not silence the gantry's driver). Returns a summary:
        steps run, total steps, mean loss / NLL / KL of those steps, samples held, elapsed wall
        time and steps per second. Raises DataError when steps are owed but no data has been
        added, TrainingDiverged on a non-finite loss (weights restored)."""
        if not (isinstance(collected_s, int | float) and math.isfinite(collected_s) and collected_s >= 0):
            raise ConfigError(f"collected_s must be a finite number >= 0, got {collected_s!r}")
        with self._train_lock:
            n_steps = self.owed_steps(collected_s)
            if n_steps > 0 and self.n_samples == 0:
                raise DataError("no data to train on: add samples before training (empty dataset)")
            self._owed = self._owed + self.config.steps_per_data_s * collected_s - n_steps
            self.data_s += float(collected_s)
            self._set_learning_rate()
            return self._train(n_steps, tick)

    def train_steps(self, n_steps: int) -> dict[str, float]:
        """Run exactly `n_steps` steps outside the per-second budget (benchmarks, warm starts)."""
        if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 0:
            raise ConfigError(f"n_steps must be an integer >= 0, got {n_steps!r}")
        with self._train_lock:
            if n_steps > 0 and self.n_samples == 0:
                raise DataError("no data to train on: add samples before training (empty dataset)")
            return self._train(n_steps)

    @property
    def learning_rate(self) -> float:
        """The step the optimiser takes now: the config's schedule at the data credited so far."""
        return self.config.learning_rate_at(self.data_s)

    def _set_learning_rate(self) -> None:
        lr = self.learning_rate
        with self._step_lock:
            for group in self.optimizer.param_groups:
                group["lr"] = lr

    def _train(self, n_steps: int, tick: Callable[[], None] | None = None) -> dict[str, float]:
        prev = torch.get_num_threads()
        if self.threads is not None and self.threads != prev:
            torch.set_num_threads(self.threads)
        try:
            t0 = time.perf_counter()
            sums = self._run_steps(n_steps, tick)
            elapsed = time.perf_counter() - t0
        finally:
            if torch.get_num_threads() != prev:
                torch.set_num_threads(prev)
        if n_steps > 0:
            if not all(bool(torch.isfinite(p).all()) for p in self.model.parameters()):
                self._restore_good()
                raise TrainingDiverged(f"weights became non-finite by step {self.steps}; "
                                       f"restored the last good state (step {self._good['steps']})")
            self._good = self._snapshot()
        k = max(n_steps, 1)
        return {
            "steps": float(n_steps),
            "total_steps": float(self.steps),
            "loss": sums[0] / k if n_steps else float("nan"),
            "nll": sums[1] / k if n_steps else float("nan"),
            "kl": sums[2] / k if n_steps else float("nan"),
            "n_samples": float(self.n_samples),
            "elapsed_s": elapsed,
            "steps_per_s": n_steps / elapsed if n_steps and elapsed > 0 else float("nan"),
            "learning_rate": float(self.optimizer.param_groups[0]["lr"]),
        }

    def _run_steps(self, n_steps: int, tick: Callable[[], None] | None = None) -> tuple[float, float, float]:
        model, opt, gen = self.model, self.optimizer, self.generator
        batch = self.config.batch_size
        model.train()
        s_loss = s_nll = s_kl = 0.0
        # draw weights, or replay by cell, draw from the samples held now with their weights;
        # else every step draws uniformly from all samples held at that step
        fixed = self._draw_weights is not None or self.config.replay_cell_mm > 0
        held = self._batch_source() if n_steps > 0 and fixed else None
        weights = self._draw_weights
        if held is not None and weights is None:
            weights = torch.from_numpy(replay_weights(
                held[1][: held[2]].numpy(), self.config.replay_cell_mm, self.config.replay_power))
        for _ in range(n_steps):
            x_buf, c_buf, n = held or self._batch_source()
            with self._step_lock:
                if weights is None:
                    idx = torch.randint(n, (batch,), generator=gen)
                else:
                    idx = torch.multinomial(weights, batch, replacement=True, generator=gen)
                loss, nll, kl = model.loss(x_buf[idx], c_buf[idx], generator=gen)
                value = float(loss.item())
                if not math.isfinite(value):
                    step = self.steps
                    self._restore_good()
                    raise TrainingDiverged(f"non-finite loss ({value}) at step {step}; restored the "
                                           f"last good state (step {self._good['steps']})")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if self._ema is not None:
                    self._ema.update_parameters(model)
                self.steps += 1
            s_loss += value
            s_nll += float(nll.detach())
            s_kl += float(kl.detach())
            if tick is not None:
                tick()
        return s_loss, s_nll, s_kl

    def model_copy(self) -> CVAE:
        """A frozen copy of the served weights (`served_model`; eval mode, no gradients), taken
        between two optimiser steps: map entropy or evaluate on it while training goes on."""
        with self._step_lock:
            copy_ = copy.deepcopy(self.served_model)
        copy_.eval()
        copy_.requires_grad_(False)
        return copy_

    def _snapshot(self) -> dict[str, Any]:
        return {
            "model": copy.deepcopy(self.model.state_dict()),
            "average": copy.deepcopy(self._ema.state_dict()) if self._ema is not None else None,
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
            "generator": self.generator.get_state(),
            "steps": self.steps,
        }

    def _restore_good(self) -> None:
        good = self._good
        with self._step_lock:
            self.model.load_state_dict(good["model"])
            if self._ema is not None:
                self._ema.load_state_dict(good["average"])
            self.optimizer.load_state_dict(copy.deepcopy(good["optimizer"]))
            self.generator.set_state(good["generator"])
            self.steps = good["steps"]

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue training (not the data): weights, optimiser, RNG, counters.

        `model` holds the served weights (`served_model`), what a reader of the checkpoint
        evaluates; with `ema_decay` > 0 the trained weights are under `trained_model` and the
        average's count under `averaged_steps`."""
        with self._train_lock:
            extra: dict[str, Any] = {}
            if self._ema is not None:
                extra = {"trained_model": copy.deepcopy(self.model.state_dict()),
                         "averaged_steps": int(self._ema.n_averaged.item())}
            return {
                "format": CHECKPOINT_FORMAT,
                "config": to_mapping(self.config),
                "model": copy.deepcopy(self.served_model.state_dict()),
                **extra,
                "optimizer": copy.deepcopy(self.optimizer.state_dict()),
                "generator": self.generator.get_state(),
                "seed": self.seed,
                "steps": self.steps,
                "data_s": self.data_s,
                "owed": self._owed,
            }

    def load_state_dict(self, state: dict[str, Any], where: str = "state") -> None:
        """Load a `state_dict()`; CheckpointError when it is of another architecture."""
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{where} is not a hapctl CVAE checkpoint")
        diffs = _architecture_mismatch(state.get("config", {}), self.config)
        if diffs:
            raise CheckpointError(f"{where}: checkpoint of another architecture: " + "; ".join(diffs))
        trained: dict[str, torch.Tensor] = state.get("trained_model") or state["model"]
        with self._train_lock, self._step_lock:
            _load_weights(self.model, trained, where)
            if self._ema is not None:
                # a checkpoint without an average (ema_decay 0) starts one from its weights
                self._ema = self._make_average()
                if "trained_model" in state:
                    _load_weights(self.served_model, state["model"], where)
                    self._ema.n_averaged.fill_(int(state.get("averaged_steps", 1)))
            try:
                self.optimizer.load_state_dict(state["optimizer"])
            except (KeyError, ValueError) as exc:
                raise CheckpointError(f"{where}: optimiser state does not match: {exc}") from exc
            self.generator.set_state(state["generator"])
            self.steps = int(state["steps"])
            self.data_s = float(state["data_s"])
            self._owed = float(state["owed"])
            for group in self.optimizer.param_groups:  # training settings come from the config
                group["weight_decay"] = self.config.weight_decay
            self._set_learning_rate()  # the config's schedule at the checkpoint's data seconds
            self._good = self._snapshot()

    def save(self, path: str | Path) -> Path:
        """Write a checkpoint (atomically: a temporary file renamed into place)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, p)
        return p

    def load(self, path: str | Path) -> None:
        """Load a checkpoint written by `save` (torch.load with weights_only=True)."""
        self.load_state_dict(_read_checkpoint(path), where=str(path))
