"""The closed loop (the paper's Fig. "Closed loop data collection"), for any plant.

    tare -> plan episode 0 on a uniform target
    for each episode:
        the gantry follows the plan; every `chunk_s` the raw streams are stored, aligned
        (online Kalman fusion, fixed lag), windowed into samples and fed to the trainer, which
        trains for the budget owed per second of data collected
        at `plan_lead` of the episode the next plan is computed (in a worker process) on the
        model's entropy map as it is then, and queued behind the current one
        at the end: evaluation on the held-out set, entropy map, salience, the episode saved

Time on the plant: in lockstep simulation the plant's clock is simulated time and the loop is
deterministic; planning runs in wall-clock parallel, and its cost to the sensor (a plan that
would have been late on a real-time rig) is accounted in `duty_cycle` without changing the
simulation. On a rig the clock is the host's, and `duty_cycle` is measured.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from hapctl.errors import ConfigError, DataError
from hapctl.loop.config import ERGODIC, SPREAD, TRAIN_FROM_SAMPLES, LoopConfig
from hapctl.loop.planning import ErgodicWorker, Plan, baseline_plan, truncate, truncate_time
from hapctl.loop.plants import Plant
from hapctl.loop.progress import Progress
from hapctl.loop.salience import salience_auc
from hapctl.loop.testset import TestSet

TACTILE_HZ = 100.0


@dataclass
class Streams:
    """Raw records of one stretch of plant time, as received."""

    commands: list[Any] = field(default_factory=list)
    status: list[Any] = field(default_factory=list)
    tags: list[Any] = field(default_factory=list)
    frames: list[Any] = field(default_factory=list)

    def extend(self, other: Streams) -> None:
        self.commands += other.commands
        self.status += other.status
        self.tags += other.tags
        self.frames += other.frames

    def tail(self, since_s: float) -> Streams:
        return Streams([r for r in self.commands if r.t_host_s >= since_s],
                       [r for r in self.status if r.t_host_s >= since_s],
                       [r for r in self.tags if r.t_host_s >= since_s],
                       [r for r in self.frames if r.t_host_s >= since_s])


def drain(plant: Plant) -> Streams:
    return Streams(plant.gantry.drain_commands(), plant.gantry.drain_status(),
                   plant.poses.drain(), plant.tactile.drain())


RECORD_FIELDS = {
    "/gantry/command": ("t_host_s", "t_due_s", "x_mm", "y_mm", "feed_mm_min"),
    "/gantry/status": ("t_host_s", "state", "x_mm", "y_mm", "z_mm", "feed_mm_min", "t_query_s"),
    "/camera/tag": ("t_host_s", "t_device_s", "frame_index", "x_mm", "y_mm", "tag_id"),
    "/biotac/frame": ("t_host_s", "t_device_s", "seq", "counts"),
}


def _record(rec: Any, names: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for n in names:
        v = getattr(rec, n)
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        out[n] = v
    return out


def write_raw(writer: Any, s: Streams) -> None:
    for topic, records in (("/gantry/command", s.commands), ("/gantry/status", s.status),
                           ("/camera/tag", s.tags), ("/biotac/frame", s.frames)):
        names = RECORD_FIELDS[topic]
        for r in records:
            writer.write(topic, float(r.t_host_s), _record(r, names))


@dataclass
class EpisodeResult:
    k: int
    plan: Plan
    target: np.ndarray
    entropy: np.ndarray
    samples: dict[str, np.ndarray]
    metrics: dict[str, Any]
    alignment: dict[str, Any]
    checkpoint: bytes


@dataclass
class Components:
    """What the loop composes: model trainer, alignment, planner settings, scene information."""

    trainer: Any  # hapctl.model.OnlineTrainer
    align_config: Any  # hapctl.align.AlignConfig
    limits: Any  # opt.limits.Limits
    planner: Any  # opt.planner.PlannerConfig (horizon and knots fix the episode)
    features: np.ndarray | None = None  # ground-truth feature mask over the workspace (sim)
    testset: TestSet | None = None
    references: Any = None  # hapctl.loop.references.ReferenceLevels of the test set, if known

    def __post_init__(self) -> None:
        from opt.errors import LimitsError
        from opt.planner import check_config

        try:
            check_config(self.limits, self.planner)
        except LimitsError as e:
            raise ConfigError(f"planner.{e}") from None


def grid_axes(workspace_mm: tuple[float, float, float, float], n: int) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, x1, y1 = workspace_mm
    xs = x0 + (np.arange(n) + 0.5) * (x1 - x0) / n
    ys = y0 + (np.arange(n) + 0.5) * (y1 - y0) / n
    return xs, ys


class Explorer:
    """Runs episodes of one strategy on one plant, saving each in the run store."""

    def __init__(self, plant: Plant, cfg: LoopConfig, parts: Components, store: Any,
                 progress: Progress | None = None,
                 on_episode: Callable[[EpisodeResult], None] | None = None) -> None:
        self.plant = plant
        self.cfg = cfg
        self.parts = parts
        self.store = store
        self.progress = progress or Progress(quiet=True)
        self.on_episode = on_episode
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 20]))
        self.workspace_mm = tuple(float(v) for v in parts.limits.workspace_mm)
        self.xs, self.ys = grid_axes(self.workspace_mm, cfg.entropy_cells)  # type: ignore[arg-type]
        self.episode_s = float(parts.planner.horizon_s)
        self.dt_plan = self.episode_s / parts.planner.knots
        self.tare: Any = None
        self.clocks: Any = None
        self.history: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (t, x, y) run so far
        self.spent_mm = 0.0
        self.idle_s = 0.0
        self.collect_s = 0.0
        self.wall0 = time.perf_counter()
        self._worker: ErgodicWorker | None = None
        self._recent = Streams()
        self._pending: list[Any] = []  # BioTac frames received but not yet windowed
        self._carry: list[Any] = []  # the last two windowed frames (the next window's start)

    # -- set-up ---------------------------------------------------------------------------
    def calibrate(self, rest_s: float = 1.0) -> None:
        """Tare at rest on the token and a first fit of the BioTac clock."""
        from hapctl.align import estimate_clocks
        from hapctl.align.clocks import refit_camera_clock, refit_status_clock
        from hapctl.loop.tare import Tare

        self.plant.advance(rest_s)
        s = drain(self.plant)
        if len(s.frames) < 10:
            raise DataError(f"only {len(s.frames)} BioTac frames in {rest_s:g} s at rest: is the "
                            "sensor streaming?")
        counts = np.stack([np.asarray(f.counts) for f in s.frames]).astype(float)
        base = np.median(counts, axis=0)
        noise = 1.4826 * np.median(np.abs(counts - base), axis=0)
        span = self.cfg.tare_span_counts
        self.tare = Tare(base, np.clip(base - span, 0, 4095), np.clip(base + span, 0, 4095),
                         np.maximum(noise, 1.0))
        try:
            self.clocks = estimate_clocks(tactile=s.frames, config=self.parts.align_config)
        except DataError as exc:
            if not self.plant.realtime:
                raise
            # One second cannot resolve a crystal's drift (a few ppm: microseconds), and a host
            # stall within it fails the drift fit (on the virtual rig, a starved machine's device
            # stamps wobble by milliseconds); the loop's refits over the run's frames take the drift
            self.clocks = estimate_clocks(tactile=s.frames, config=self.parts.align_config, fit_drift=False)
            self.store.log(f"the BioTac clock's drift could not be fitted on {rest_s:g} s at rest "
                           f"({exc}); its offset alone is used until the loop's refits take it")
        # the camera clock's offset (a second cannot tell its drift; the refits take it)
        self.clocks = refit_camera_clock(self.clocks, s.tags, self.parts.align_config)
        # the status reports' round trip from their queries (estimate_clocks measures it again
        # on every episode)
        self.clocks = refit_status_clock(self.clocks, s.status, self.parts.align_config)
        self._recent = s

    # -- planning -------------------------------------------------------------------------
    @property
    def motion(self) -> bool:
        """Whether the model is conditioned on the velocity too (`[model] motion_condition`)."""
        return bool(getattr(self.parts.trainer.config, "motion_condition", False))

    @property
    def ergodic(self) -> bool:
        return self.cfg.strategy in ERGODIC

    @property
    def replan_s(self) -> float:
        """Receding horizon (`[planner] replan_s` > 0, ergodic strategies): an episode runs only
        the first replan_s seconds of its plan, and the next plan starts where it ended, from
        rest (the gantry stops between episodes), with the history; inf: whole plans."""
        r = float(getattr(self.parts.planner, "replan_s", 0.0) or 0.0)
        return r if (r > 0 and self.ergodic) else math.inf

    def _worker_pool(self) -> ErgodicWorker:
        if self._worker is None:
            self._worker = ErgodicWorker(self.parts.limits, self.parts.planner)
        return self._worker

    def request_plan(self, target: np.ndarray, start: tuple[float, float, float, float]) -> Any:
        """A Future[Plan] (ergodic strategies) or a Plan (baselines) starting at `start`."""
        x, y, vx, vy = start
        if self.ergodic:
            # the episode being planned is the len(history)-th: lanes alternate x, y, x, ...
            axis = "y" if self.cfg.lane_axes == "alternate" and len(self.history) % 2 else "x"
            return self._worker_pool().submit(target, self.workspace_mm, (x, y), (vx, vy),  # type: ignore[arg-type]
                                              self.history, axis)
        path = min(self.cfg.baseline_speed_mm_s * min(self.episode_s, self.left_s()),
                   max(self.left_mm(), 1.0))
        return baseline_plan(self.cfg.strategy, path, self.parts.limits, (x, y), self.rng,
                             self.dt_plan)

    def current_target(self, x_recent: np.ndarray | None, c_recent: np.ndarray | None,
                       model: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """(target, entropy) on the entropy grid: the target from the model's entropy map for
        `active`, from its epistemic map for `epistemic`, from the two for `information`,
        uniform else; the entropy map always (the salience of what the model has learned).
        `model`: another model than the one the trainer serves (the consolidated one)."""
        from hapctl.model import (
            entropy_map,
            epistemic_map,
            information_map,
            latents_from_data,
            neyman_target,
            target_from_entropy,
            uniform_target,
        )

        model = self.parts.trainer.served_model if model is None else model
        latents = latents_from_data(model, x_recent, c_recent, self.cfg.latents, self.rng)
        ent = entropy_map(model, self.xs, self.ys, latents, tick=self.plant.service)
        floor, power = self.cfg.exploration_floor, self.cfg.target_power
        if self.parts.trainer.n_samples > 0:
            if self.cfg.strategy == "active":
                if self.cfg.target_allocation == "neyman":
                    return neyman_target(ent, model.config.data_dim, floor=floor), ent
                return target_from_entropy(ent, floor=floor, power=power), ent
            if self.cfg.strategy in SPREAD:
                seed = int(self.rng.integers(2**31))
                spread = epistemic_map(model, self.xs, self.ys, self.cfg.epistemic_passes, seed,
                                       tick=self.plant.service)
                if self.cfg.strategy == "information":
                    spread = information_map(ent, spread, model.config.data_dim)
                return target_from_entropy(spread, floor=floor, power=power), ent
        return uniform_target(ent.shape), ent

    # -- evaluation -----------------------------------------------------------------------
    def evaluate(self, entropy: np.ndarray, model: Any = None) -> dict[str, float]:
        """The metrics of `model` (default the served one) and of its entropy map."""
        from hapctl.model import conditional_mse, reconstruction_mse

        out: dict[str, float] = {}
        ts = self.parts.testset
        model = self.parts.trainer.served_model if model is None else model
        if ts is not None and len(ts):
            x = ts.x(self.tare.normalise)
            c = ts.conditions(self.motion)
            out["test_recon_mse"] = float(reconstruction_mse(model, x, c))
            out["test_cond_mse"] = float(conditional_mse(model, x, c))
            if ts.feature.any():
                out["test_cond_mse_features"] = float(conditional_mse(model, x[ts.feature], c[ts.feature]))
                out["test_var_features"] = float(np.mean(np.var(x[ts.feature], axis=0)))
            out.update(self._self_consistency(model, x, c))
            ref = self.parts.references
            if ref is not None:
                out["explained"] = ref.explained(out["test_cond_mse"])
                if "test_cond_mse_features" in out:
                    out["explained_features"] = ref.explained(out["test_cond_mse_features"], True)
        if self.parts.features is not None:
            try:
                out["salience_auc"] = salience_auc(entropy, self.parts.features)
            except DataError:
                pass
        return out

    def _self_consistency(self, model: Any, x_test: np.ndarray, c_test: np.ndarray,
                          radius_mm: float = 2.0, most: int = 5000) -> dict[str, float]:
        """The check before any comparison is trusted: the model predicts held-out data near
        its own samples about as well as it fits those samples. `train_cond_mse` on (up to
        `most` of) the samples it trained on, `test_cond_mse_near` on the test samples within
        `radius_mm` of one of them, and their ratio `near_ratio` (about 1 when the samples'
        labels and conditions mean what the test's do; the label defect showed as 3.5)."""
        from scipy.spatial import cKDTree

        from hapctl.model import conditional_mse

        n = self.parts.trainer.n_samples
        if n < 100:
            return {}
        xs, cs = self.parts.trainer.data()
        pick = np.random.default_rng(n).choice(n, size=min(n, most), replace=False)
        d, _ = cKDTree(cs[:, :2]).query(c_test[:, :2], distance_upper_bound=radius_mm)
        near = np.isfinite(d)
        if near.sum() < 50:
            return {}
        train = float(conditional_mse(model, xs[pick], cs[pick]))
        held = float(conditional_mse(model, x_test[near], c_test[near]))
        return {"train_cond_mse": train, "test_cond_mse_near": held,
                "near_ratio": held / max(train, 1e-12)}

    # -- one episode ----------------------------------------------------------------------
    def run(self, start_episode: int = 0) -> list[EpisodeResult]:
        """Episodes until the budget is spent. Returns their results (also saved)."""
        from hapctl.align import Aligner, estimate_clocks, make_windows
        from hapctl.align.clocks import guard_latencies, refit_camera_clock, refit_status_clock

        cfg = self.cfg
        trainer = self.parts.trainer
        results: list[EpisodeResult] = []
        if self.tare is None:
            self.calibrate()
        x0, y0 = self.plant.gantry.position_mm()
        # episode 0: uniform target (the paper); the sensor waits for this first plan
        t_req = time.perf_counter()
        from hapctl.model import uniform_target

        if start_episode == 0:  # the paper: the first round's target is uniform
            first = uniform_target((cfg.entropy_cells, cfg.entropy_cells))
        else:  # resuming: plan on the restored model
            first, _ = self.current_target(*self._recent_training([]))
        pending = self.request_plan(first, (x0, y0, 0.0, 0.0))
        plan = pending.result() if hasattr(pending, "result") else pending
        self.idle_s += time.perf_counter() - t_req
        target = first
        k = start_episode
        t_start = self.plant.now()
        all_frames: list[Any] = list(self._recent.frames)
        all_tags: list[Any] = list(self._recent.tags)
        all_status: list[Any] = list(self._recent.status)
        while self.left_mm() > 1e-6 and self.left_s() > 1e-6:
            plan = truncate_time(truncate(plan, self.left_mm()), min(self.left_s(), self.replan_s))
            tr = plan.traj
            while self.plant.gantry.busy():  # plans start from rest where the last one ended
                self.plant.advance(0.02)
            t_start = self.plant.now()
            self.plant.gantry.follow(tr.t - tr.t[0], tr.x, tr.y)
            if self.plant.realtime:  # the loop's silences while this episode moves
                self.plant.take_gap_max_s()
            t_end = t_start + float(tr.t[-1] - tr.t[0])
            last_episode = (plan.path_mm >= self.left_mm() - 1e-6
                            or float(tr.t[-1] - tr.t[0]) >= self.left_s() - 1e-6)
            wall_ep = time.perf_counter()
            aligner = Aligner(self.parts.align_config, self.clocks)
            prime = self._recent.tail(self.plant.now() - 3.0)
            use_cmd = bool(self.parts.align_config.use_commands)
            aligner.add(commands=prime.commands if use_cmd else None, status=prime.status,
                        tags=prime.tags)
            ep = Streams()
            # frames not yet windowed at the end of the last episode, and the two readings
            # before them, carry over: no reading is lost at an episode boundary
            pend_frames, carry = self._pending, self._carry
            samples: list[Any] = []
            loss = math.nan
            steps = 0
            next_plan: Any = None
            plan_submit_t = math.nan
            raw = self.store.raw_writer(k)
            try:
                while True:
                    now = self.plant.now()
                    # the episode ends when its plan has run out and the gantry has executed it
                    # (GRBL falls behind a plan where it slows at junctions)
                    if (now >= t_end - 1e-9 and not self.plant.gantry.busy()
                            and (next_plan is not None or last_episode)):
                        break
                    if now >= t_end + 120.0:
                        raise DataError("the gantry is still executing an episode two minutes "
                                        "after its plan ended")
                    self.plant.advance(min(cfg.chunk_s, max(t_end - now, 0.1)))
                    s = drain(self.plant)
                    write_raw(raw, s)
                    ep.extend(s)
                    aligner.add(commands=s.commands if use_cmd else None, status=s.status,
                                tags=s.tags)
                    pend_frames += s.frames
                    all_frames += s.frames
                    all_tags += s.tags
                    all_status += s.status
                    self._refit_tactile_clock(all_frames)
                    # window the frames old enough for the fixed-lag estimate
                    if pend_frames and math.isfinite(aligner.newest_sensor_s):
                        t_ok = aligner.newest_sensor_s - self.parts.align_config.lag_s
                        t_fr = self.clocks.tactile_to_host([f.t_device_s for f in pend_frames])
                        n_ok = int(np.searchsorted(t_fr, t_ok, side="right"))
                        ready, pend_frames = pend_frames[:n_ok], pend_frames[n_ok:]
                        batch = carry + ready
                        if len(ready) and len(batch) >= 3:
                            try:
                                smp = make_windows(batch, aligner, self.clocks, self.tare.normalise,
                                                   self.parts.align_config)
                            except DataError:
                                smp = None
                            if smp is not None:
                                samples.append(smp)
                                xs, cs = smp.training(self.motion)
                                if len(xs):
                                    trainer.add(xs, cs)
                            carry = batch[-2:]
                    # train for the data collected in this chunk
                    if trainer.n_samples >= TRAIN_FROM_SAMPLES:
                        info = trainer.train_for(len(s.frames) / TACTILE_HZ, tick=self.plant.service)
                        steps += int(info.get("steps", 0))
                        if math.isfinite(info.get("loss", math.nan)):
                            loss = float(info["loss"])
                    # plan the next episode on the model as it is now
                    now = self.plant.now()
                    if (next_plan is None and not last_episode
                            and now - t_start >= cfg.plan_lead * (t_end - t_start)):
                        xr, cr = self._recent_training(samples)
                        target_next, _ = self.current_target(xr, cr)
                        self.history.append((tr.t, tr.x, tr.y))
                        plan_submit_t = now
                        nxt = tr.end_state() if not math.isfinite(self.replan_s) else (*tr.end_state()[:2], 0.0, 0.0)
                        next_plan = (target_next, self.request_plan(target_next, nxt))
                    self.progress.update(episode=k, path_mm=self.spent_mm, samples=trainer.n_samples,
                                         train_loss=loss, phase="collecting")
            except Exception:  # a driver fault (from `advance`, or a poll inside the work): keep
                try:           # what arrived before it
                    write_raw(raw, drain(self.plant))
                except Exception as exc:  # the fault itself is what the caller reports
                    self.store.log(f"the streams after the fault were not saved: {exc!r}")
                raise
            finally:
                raw.close()
            t_done = self.plant.now()
            gap_s = self.plant.take_gap_max_s() if self.plant.realtime else None
            self.collect_s += t_done - t_start
            self._pending, self._carry = pend_frames, carry
            self._recent = ep.tail(self.plant.now() - 5.0)
            # the model's map after the episode, its metrics
            xr, cr = self._recent_training(samples)
            _, entropy = self.current_target(xr, cr)
            ev = self.evaluate(entropy)
            self.spent_mm += plan.path_mm
            # wait for the next plan; in real time the sensor idles if it is late
            if next_plan is not None:
                fut = next_plan[1]
                res = fut.result() if hasattr(fut, "result") else fut
                if self.plant.realtime:
                    late = max(0.0, self.plant.now() - t_done)
                else:  # lockstep: when would it have been ready on a real-time rig?
                    late = max(0.0, plan_submit_t + res.solve_s - t_done)
                self.idle_s += late
            # re-estimate the clocks on this episode, by one rule on every plant: the latencies
            # are fitted against the jog commands only when the alignment fuses them, else
            # against the status reports (GRBL runs an ergodic plan ~0.1 s behind the due times,
            # and a lag fitted to them would shift every label by the speed times 0.1 s); an
            # estimate that would move the labels by more than the filter's own uncertainty is
            # rejected and reported
            smp_all = _concat_samples(samples)
            latency_check = None
            try:
                ref = ep.commands if self.parts.align_config.use_commands else None
                new_clocks = estimate_clocks(commands=ref, status=ep.status, tags=ep.tags,
                                             tactile=all_frames[-6000:],
                                             config=self.parts.align_config)
                self.clocks, latency_check = guard_latencies(
                    self.clocks, new_clocks, ep.status, ep.tags,
                    smp_all["t_host_s"][smp_all["usable"]], self.parts.align_config, ref)
            except DataError:
                pass
            # the next episode's camera clock and status round trip, on the last minute's records
            # (a short episode's own are too few, and its estimate has none)
            self.clocks = refit_camera_clock(self.clocks, all_tags, self.parts.align_config)
            self.clocks = refit_status_clock(self.clocks, all_status, self.parts.align_config)
            duty = self.collect_s / max(self.collect_s + self.idle_s, 1e-9)
            metrics = {
                "episode": k, "path_mm": plan.path_mm, "cum_path_mm": self.spent_mm,
                "duration_s": float(t_done - t_start), "planned_s": float(t_end - t_start),
                "mean_speed_mm_s": plan.path_mm / max(float(t_done - t_start), 1e-9),
                "n_samples": int(trainer.n_samples), "episode_samples": len(smp_all["c"]),
                "usable_samples": int(np.count_nonzero(smp_all["usable"])),
                "plan_solve_s": plan.solve_s, "plan_iterations": plan.iterations,
                "plan_status": plan.status, "train_steps": steps, "train_loss": loss,
                "learning_rate": trainer.learning_rate,
                "duty_cycle": duty, "idle_s": self.idle_s,
                "wall_s": time.perf_counter() - wall_ep, **ev,
                "tare_clipped_fraction": float(self.tare.clipped_fraction),
                "label_error_rms_mm": label_error_rms_mm(smp_all, all_frames),
                "latency_shift_rms_mm": (latency_check.shift_rms_mm if latency_check else math.nan),
                "latency_accepted": bool(latency_check.accepted) if latency_check else True,
            }
            if gap_s is not None:  # a rig: the longest the gantry's driver went without a poll
                metrics["host_gap_max_s"] = gap_s
            result = EpisodeResult(k, plan, target, entropy, smp_all, metrics,
                                   self.clocks.to_dict(), _checkpoint_bytes(trainer))
            self.store.save_episode(
                k, plan=plan.arrays(), target=target, entropy=entropy, samples=smp_all,
                checkpoint=result.checkpoint, alignment={"clocks": result.alignment,
                                                         "tare": self.tare.to_mapping()},
                metrics=metrics, grid_extent_mm=self.workspace_mm)
            results.append(result)
            if self.on_episode is not None:
                self.on_episode(result)
            self.progress.update(episode=k, path_mm=self.spent_mm,
                                 test_mse=ev.get("test_cond_mse", math.nan),
                                 plan_s=plan.solve_s, phase="episode done")
            self.progress.episode_done(
                f"episode {k}: {self.spent_mm / 1000:.2f}/{cfg.budget_mm / 1000:.2f} m, "
                f"{trainer.n_samples} samples, test cond MSE {ev.get('test_cond_mse', math.nan):.4g}, "
                f"AUC {ev.get('salience_auc', math.nan):.3f}")
            if next_plan is None:
                break
            target = next_plan[0]
            plan = res
            k += 1
        return results

    # -- after the last episode ------------------------------------------------------------
    def consolidate(self) -> dict[str, Any] | None:
        """The consolidation after the last episode (`[loop] consolidate_max_steps`; None when
        it is off or there are too few samples to hold any out): every sample the run trained on,
        trained offline into a fresh model (or, with `consolidate_start = "online"`, into the
        online model) at `consolidate_learning_rate` until held-out
        stretches of the path stop improving (`hapctl.loop.references.consolidate`), evaluated
        like an episode's model and saved in the store (`consolidated/`). Returns its metrics."""
        from hapctl.loop.references import consolidate, consolidation_config
        from hapctl.model.train import model_checkpoint

        cfg, trainer = self.cfg, self.parts.trainer
        if cfg.consolidate_max_steps <= 0:
            return None
        x, c = trainer.data()
        if len(x) < 100:
            self.store.log(f"no consolidation: {len(x)} samples are too few to hold any out")
            return None
        self.progress.update(phase="consolidating")
        wall = time.perf_counter()
        lr = cfg.consolidate_learning_rate
        start = trainer.model_copy() if cfg.consolidate_start == "online" else None
        model, steps = consolidate(consolidation_config(trainer.config, lr), x, c, cfg.seed,
                                   cfg.consolidate_max_steps, cfg.consolidate_weighting, start)
        _, entropy = self.current_target(*self._recent_training([]), model=model)
        metrics = {"steps": steps, "max_steps": cfg.consolidate_max_steps, "learning_rate": lr,
                   "weighting": cfg.consolidate_weighting, "start": cfg.consolidate_start,
                   "n_samples": len(x), **self.evaluate(entropy, model),
                   "wall_s": time.perf_counter() - wall}
        self.store.save_consolidated(checkpoint=model_checkpoint(model), entropy=entropy,
                                     metrics=metrics, grid_extent_mm=self.workspace_mm)
        self.progress.episode_done(
            f"consolidated: {steps} steps at {lr:g} on {len(x)} samples, test cond MSE "
            f"{metrics.get('test_cond_mse', math.nan):.4g}, AUC {metrics.get('salience_auc', math.nan):.3f}")
        return metrics

    def left_mm(self) -> float:
        """Path left in the budget (mm)."""
        return self.cfg.budget_mm - self.spent_mm

    def left_s(self) -> float:
        """Time left in the budget (s of episodes as run; infinite without a time budget)."""
        return self.cfg.budget_s - self.collect_s if self.cfg.budget_s > 0 else math.inf

    def _refit_tactile_clock(self, frames: list[Any], span_s: float = 60.0) -> None:
        """Fit the BioTac clock to the frames of the last `span_s` (a few seconds at rest say
        little about drift; the fit sharpens as the run goes on)."""
        from dataclasses import replace

        from hapctl.align import estimate_clocks

        n = int(span_s * TACTILE_HZ)
        try:
            tac = estimate_clocks(tactile=frames[-n:], config=self.parts.align_config)
        except DataError:
            return
        if tac.tactile_source == "fit":
            self.clocks = replace(
                self.clocks, tactile_offset_s=tac.tactile_offset_s,
                tactile_drift_ppm=tac.tactile_drift_ppm, tactile_ref_host_s=tac.tactile_ref_host_s,
                tactile_source=tac.tactile_source, tactile_delay_median_s=tac.tactile_delay_median_s,
                tactile_frames=tac.tactile_frames)

    def _recent_training(self, samples: list[Any]) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The usable samples of the current round (for the latents of the entropy map)."""
        if samples:
            xs = np.concatenate([s.x[s.usable] for s in samples])
            cs = np.concatenate([s.training(self.motion)[1] for s in samples])
            if len(xs):
                return xs, cs
        n = self.parts.trainer.n_samples
        if n == 0:
            return None, None
        return self.parts.trainer.data(max(0, n - 3000), n)

    def close(self) -> None:
        if self._worker is not None:
            self._worker.close()
            self._worker = None


def _concat_samples(samples: list[Any]) -> dict[str, np.ndarray]:
    if not samples:
        return {"x": np.zeros((0, 57), np.float32), "c": np.zeros((0, 2)), "v": np.zeros((0, 2)),
                "t_host_s": np.zeros(0), "flags": np.zeros(0, np.int64),
                "usable": np.zeros(0, bool), "seq": np.zeros(0, np.int64)}
    return {"x": np.concatenate([s.x for s in samples]).astype(np.float32),
            "c": np.concatenate([s.c for s in samples]),
            "v": np.concatenate([s.v if s.v is not None else np.zeros_like(s.c) for s in samples]),
            "t_host_s": np.concatenate([s.t_host_s for s in samples]),
            "flags": np.concatenate([s.flags for s in samples]),
            "usable": np.concatenate([s.usable for s in samples]),
            "seq": np.concatenate([s.seq for s in samples]).astype(np.int64)}


def label_error_rms_mm(samples: dict[str, np.ndarray], frames: list[Any]) -> float:
    """Rms distance of the usable samples' positions from the truth (nan without it).

    A simulated frame carries where the carriage truly was at the end of its sample window
    (`x_mm`, `y_mm`); a sample's position is that of its last reading (`seq`), so this measures
    the whole chain of alignment: clocks, latencies and fusion."""
    if "seq" not in samples or not frames or not hasattr(frames[0], "x_mm"):
        return math.nan
    seq = np.array([f.seq for f in frames])
    truth = np.array([(f.x_mm, f.y_mm) for f in frames])
    d = label_distances_mm(samples, seq, truth)
    return float(np.sqrt(np.mean(d**2))) if len(d) else math.nan


def label_distances_mm(samples: dict[str, np.ndarray], seq: np.ndarray, truth_xy: np.ndarray,
                       modulo: int | None = None) -> np.ndarray:
    """The distance (mm) of each usable sample's position from the truth of its last reading,
    for the samples whose `seq` is among the truth's (`seq`, (n, 2) `truth_xy`); with `modulo`
    the seqs are compared modulo it (a bridge frame's seq wraps at 2^32, the decoder's runs on)."""
    u = np.asarray(samples["usable"], bool)
    if not np.any(u) or len(seq) == 0:
        return np.zeros(0)
    seq = np.asarray(seq, np.int64)
    want = np.asarray(samples["seq"], np.int64)[u]
    if modulo is not None:
        seq, want = seq % modulo, want % modulo
    order = np.argsort(seq, kind="stable")
    seq = seq[order]
    i = np.searchsorted(seq, want)
    found = (i < len(seq)) & (seq[np.minimum(i, len(seq) - 1)] == want)
    err = np.asarray(samples["c"], float)[u][found] - np.asarray(truth_xy, float)[order[i[found]]]
    return np.hypot(err[:, 0], err[:, 1])


def _checkpoint_bytes(trainer: Any) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(trainer.state_dict(), buf)
    return buf.getvalue()


FINAL_FIGURES = ("test_cond_mse", "test_recon_mse", "test_cond_mse_features", "explained",
                 "explained_features", "salience_auc")  # of the run's final model


def summary_of(metrics: list[dict[str, Any]], wall_s: float,
               consolidated: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run summary (`--json`) from the metrics of every episode, in order. The headline
    figures (`test_mse`, `test_cond_mse_features`, `explained`, ..., `salience_auc`) are the
    final model's: the last episode's, or with `consolidated` (the metrics of
    `Explorer.consolidate`) the consolidated model's, the last episode's then under `online`
    and the consolidation's own under `consolidated`. The by-episode lists are the online
    model's."""
    if not metrics:
        return {"episodes": 0, "wall_s": wall_s}
    last = metrics[-1]
    final = last if consolidated is None else consolidated
    out = {
        "episodes": len(metrics),
        "test_mse": final.get("test_cond_mse"),
        "test_recon_mse": final.get("test_recon_mse"),
        "test_cond_mse_features": final.get("test_cond_mse_features"),
        "test_mse_by_episode": [m.get("test_cond_mse") for m in metrics],
        "path_mm_by_episode": [m["cum_path_mm"] for m in metrics],
        "feature_mse_by_episode": [m.get("test_cond_mse_features") for m in metrics],
        "explained": final.get("explained"),
        "explained_features": final.get("explained_features"),
        "explained_features_by_episode": [m.get("explained_features") for m in metrics],
        "label_error_rms_mm": [m.get("label_error_rms_mm") for m in metrics],
        "time_s_by_episode": list(np.cumsum([m["duration_s"] for m in metrics]).tolist()),
        "salience_auc": final.get("salience_auc"),
        "salience_auc_by_episode": [m.get("salience_auc") for m in metrics],
        "duty_cycle": last["duty_cycle"],
        "path_mm": last["cum_path_mm"],
        "samples": last["n_samples"],
        "plan_solve_s_by_episode": [m["plan_solve_s"] for m in metrics],
        "mean_speed_mm_s": float(np.mean([m["mean_speed_mm_s"] for m in metrics])),
        "wall_s": wall_s,
    }
    if consolidated is not None:
        out["online"] = {k: last.get(k) for k in FINAL_FIGURES}
        out["consolidated"] = {k: v for k, v in consolidated.items() if k not in FINAL_FIGURES}
    return out


__all__ = ["Components", "EpisodeResult", "Explorer", "Streams", "asdict", "summary_of"]
