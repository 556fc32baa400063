"""OnlineTrainer: bad input, the per-second budget, lockstep repeatability, threads, checkpoints,
divergence."""

from __future__ import annotations

import threading
from typing import cast

import numpy as np
import pytest
import torch
from torch import nn

from hapctl.errors import CheckpointError, ConfigError, DataError, TrainingDiverged
from hapctl.model.config import ModelConfig
from hapctl.model.train import (
    OnlineTrainer,
    config_from_checkpoint,
    load_model,
    online_draw_weights,
    replay_weights,
)

SMALL = ModelConfig(batch_size=32, steps_per_data_s=10.0)


def _data(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    c = rng.uniform(0, 145, (n, 2))
    x = np.clip(0.4 + 0.1 * np.sin(c[:, :1] / 10.0) + 0.02 * rng.standard_normal((n, 57)), 0, 1)
    return x, c


def _weights(tr: OnlineTrainer) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in tr.model.state_dict().items()}


def _same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def test_add_rejects_bad_input_and_adds_nothing(rng) -> None:
    tr = OnlineTrainer(SMALL, seed=0)
    x, c = _data(rng, 10)
    with pytest.raises(DataError, match=r"shape \(N, 57\)"):
        tr.add(x[:, :56], c)
    with pytest.raises(DataError, match=r"shape \(N, 2\)"):
        tr.add(x, c[:, :1])
    with pytest.raises(DataError, match="10 rows but the data has 9"):
        tr.add(x[:9], c)
    bad = x.copy()
    bad[3, 20] = np.nan
    with pytest.raises(DataError, match=r"NaN.*row 3 .*electrode 2 of reading 2"):
        tr.add(bad, c)
    bad = x.copy()
    bad[4, 56] = 1.2
    with pytest.raises(DataError, match=r"outside \[0, 1\].*1.2 at row 4 .*electrode 19 of reading 3"):
        tr.add(bad, c)
    badc = c.copy()
    badc[2, 1] = np.inf
    with pytest.raises(DataError, match="NaN/inf positions, first at row 2"):
        tr.add(x, badc)
    assert tr.n_samples == 0
    assert tr.add(x, c) == 10
    assert tr.add(np.zeros((0, 57)), np.zeros((0, 2))) == 10


def test_training_on_an_empty_dataset_is_an_error() -> None:
    tr = OnlineTrainer(SMALL, seed=0)
    with pytest.raises(DataError, match="empty dataset"):
        tr.train_for(1.0)
    assert tr.train_for(0.0)["steps"] == 0  # nothing owed, nothing to complain about
    with pytest.raises(ConfigError, match="collected_s"):
        tr.train_for(-1.0)
    with pytest.raises(ConfigError, match="collected_s"):
        tr.train_for(float("nan"))


def test_budget_is_steps_per_second_of_data_with_carry(rng) -> None:
    tr = OnlineTrainer(SMALL, seed=0)  # 10 steps per second of data
    tr.add(*_data(rng, 100))
    assert tr.train_for(0.25)["steps"] == 2  # 2.5 owed: 2 now, 0.5 carried
    assert tr.train_for(0.25)["steps"] == 3  # 0.5 + 2.5
    assert tr.train_for(0.01)["steps"] == 0
    assert tr.train_for(0.09)["steps"] == 1
    r = tr.train_for(3.0)
    assert r["steps"] == 30 and r["total_steps"] == 36 == tr.steps
    assert tr.data_s == pytest.approx(3.6)
    assert np.isfinite(r["loss"]) and r["n_samples"] == 100


def test_lockstep_runs_are_bit_for_bit_repeatable(rng) -> None:
    chunks = [_data(rng, 60) for _ in range(3)]
    runs = []
    for _ in range(2):
        tr = OnlineTrainer(SMALL, seed=7)
        losses = []
        for x, c in chunks:
            tr.add(x, c)
            losses.append(tr.train_for(0.7)["loss"])
        runs.append((_weights(tr), losses))
    assert _same(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    other = OnlineTrainer(SMALL, seed=8)
    assert not _same(_weights(other), runs[0][0])


def test_the_tick_comes_after_every_step_and_changes_nothing(rng) -> None:
    """A real-time loop polls its drivers from the tick, once per optimiser step; the weights
    are those of a run without it, and a fault raised there ends the call."""
    x, c = _data(rng, 80)
    plain, ticked = OnlineTrainer(SMALL, seed=3), OnlineTrainer(SMALL, seed=3)
    plain.add(x, c)
    ticked.add(x, c)
    calls: list[int] = []
    info = ticked.train_for(2.3, tick=lambda: calls.append(ticked.steps))
    assert plain.train_for(2.3)["steps"] == info["steps"] == 23
    assert calls == list(range(1, 24))  # after each step, with the step counted
    assert _same(_weights(plain), _weights(ticked))

    def fault() -> None:
        raise RuntimeError("the gantry faulted")

    with pytest.raises(RuntimeError, match="the gantry faulted"):
        ticked.train_for(1.0, tick=fault)
    assert ticked.steps == 24  # the step before the fault was whole


def test_feeding_from_a_thread_while_training(rng) -> None:
    tr = OnlineTrainer(SMALL, seed=0)
    tr.add(*_data(rng, 50))
    chunks = [_data(rng, 37) for _ in range(40)]

    def feed() -> None:
        for x, c in chunks:
            tr.add(x, c)

    t = threading.Thread(target=feed)
    t.start()
    for _ in range(6):
        tr.train_for(0.5)
    t.join()
    assert tr.n_samples == 50 + 40 * 37
    x_all, c_all = tr.data()
    np.testing.assert_array_equal(x_all[-37:], chunks[-1][0].astype(np.float32))
    np.testing.assert_array_equal(c_all[50:87], chunks[0][1].astype(np.float32))
    assert all(torch.isfinite(p).all() for p in tr.model.parameters())


def test_checkpoint_round_trip_continues_identically(tmp_path, rng) -> None:
    x, c = _data(rng, 200)
    a = OnlineTrainer(SMALL, seed=3)
    a.add(x, c)
    a.train_for(1.05)
    path = a.save(tmp_path / "ck" / "model.pt")
    b = OnlineTrainer(SMALL, seed=99)
    b.add(x, c)
    b.load(path)
    assert _same(_weights(a), _weights(b))
    assert (b.steps, b.data_s) == (a.steps, a.data_s)
    ra, rb = a.train_for(1.05), b.train_for(1.05)
    assert ra["steps"] == rb["steps"] == 11  # the carried half step came along
    assert ra["loss"] == rb["loss"]
    assert _same(_weights(a), _weights(b))
    # load_model / config_from_checkpoint for evaluation
    assert config_from_checkpoint(path) == SMALL
    m = load_model(path)
    assert not m.training
    state = torch.load(path, weights_only=True)  # plain tensors and numbers only
    assert state["format"] == "hapctl.cvae/1"


def test_checkpoint_of_another_architecture_names_the_mismatch(tmp_path, rng) -> None:
    a = OnlineTrainer(ModelConfig(first_width=200), seed=0)
    path = a.save(tmp_path / "m.pt")
    with pytest.raises(CheckpointError, match="first_width: checkpoint 200, model 300"):
        OnlineTrainer(ModelConfig(), seed=0).load(path)
    with pytest.raises(CheckpointError, match="condition_encoding: checkpoint 'fourier', model 'plain'"):
        load_model(path, ModelConfig(first_width=200, condition_encoding="plain"))
    # training settings may differ: the configured ones win
    b = OnlineTrainer(ModelConfig(first_width=200, learning_rate=5e-4), seed=0)
    b.load(path)
    assert b.optimizer.param_groups[0]["lr"] == 5e-4


def test_the_optimiser_steps_at_the_scheduled_rate_of_the_data_credited(tmp_path, rng) -> None:
    cfg = SMALL.replace(learning_rate=1e-3, learning_rate_half_life_s=2.0, learning_rate_min=1e-4)
    tr = OnlineTrainer(cfg, seed=0)
    tr.add(*_data(rng, 200))
    rates = []
    for _ in range(5):
        info = tr.train_for(1.0)
        rates.append(info["learning_rate"])
        assert tr.optimizer.param_groups[0]["lr"] == info["learning_rate"] == tr.learning_rate
    assert rates == pytest.approx([1e-3 * 2 ** -0.5, 5e-4, 1e-3 * 2 ** -1.5, 2.5e-4, 1e-3 * 2 ** -2.5])
    # a checkpoint continues on the schedule at its data seconds, not at the first rate
    path = tr.save(tmp_path / "m.pt")
    again = OnlineTrainer(cfg, seed=0)
    again.load(path)
    assert again.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3 * 2 ** -2.5)
    # the step is the schedule's: one step owed for two seconds of data (2.5e-4 on a one-second
    # half life) moves the same weights a quarter as far as at the constant 1e-3 (Adam's first
    # step is lr times a sign-like ratio that does not depend on lr)
    one_step = SMALL.replace(learning_rate=1e-3, steps_per_data_s=0.5)
    x, c = _data(rng, 200)
    moves = []
    for t in (OnlineTrainer(one_step, seed=0),
              OnlineTrainer(one_step.replace(learning_rate_half_life_s=1.0), seed=0)):
        t.add(x, c)
        before = _weights(t)
        assert t.train_for(2.0)["steps"] == 1
        moves.append(sum(float((t.model.state_dict()[k] - before[k]).abs().sum()) for k in before))
    assert moves[1] / moves[0] == pytest.approx(0.25, rel=1e-3)


def test_bad_checkpoint_files(tmp_path) -> None:
    tr = OnlineTrainer(SMALL, seed=0)
    with pytest.raises(CheckpointError, match="not found"):
        tr.load(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        tr.load(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not a hapctl CVAE checkpoint"):
        tr.load(other)
    evil = tmp_path / "evil.pt"
    torch.save({"format": "hapctl.cvae/1", "payload": threading.Lock}, evil)  # needs pickle
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        tr.load(evil)  # weights_only=True refuses arbitrary objects


def test_divergence_stops_and_keeps_the_last_good_weights(rng) -> None:
    tr = OnlineTrainer(SMALL, seed=0)
    tr.add(*_data(rng, 100))
    tr.train_for(0.5)
    good, good_steps = _weights(tr), tr.steps
    with torch.no_grad():  # a numerical blow-up between calls
        cast(nn.Linear, tr.model.decoder[1]).weight[0, 0] = float("nan")
    with pytest.raises(TrainingDiverged, match="non-finite loss"):
        tr.train_for(0.5)
    assert _same(_weights(tr), good) and tr.steps == good_steps
    tr.train_for(0.5)  # and training can go on from there
    assert tr.steps == good_steps + 5


def test_divergence_inside_a_call_restores_the_call_start(rng, monkeypatch) -> None:
    tr = OnlineTrainer(SMALL, seed=0)
    tr.add(*_data(rng, 100))
    tr.train_for(0.3)
    good = _weights(tr)
    real_step = tr.optimizer.step
    calls = {"n": 0}

    def poisoned_step(*args, **kwargs):
        calls["n"] += 1
        out = real_step(*args, **kwargs)
        if calls["n"] == 3:
            with torch.no_grad():
                tr.model.enc_mu.weight.fill_(float("inf"))
        return out

    monkeypatch.setattr(tr.optimizer, "step", poisoned_step)
    with pytest.raises(TrainingDiverged):
        tr.train_for(1.0)
    assert _same(_weights(tr), good)


def test_trainer_threads_are_its_own_and_restored(rng) -> None:
    x, c = _data(rng, 100)
    results = []
    for caller_threads in (1, 2):
        torch.set_num_threads(caller_threads)
        tr = OnlineTrainer(SMALL, seed=4)  # threads=1 by default
        tr.add(x, c)
        tr.train_for(0.5)
        assert torch.get_num_threads() == caller_threads  # restored
        results.append(_weights(tr))
    torch.set_num_threads(1)
    assert _same(*results)  # independent of the caller's thread count
    with pytest.raises(ConfigError, match="threads"):
        OnlineTrainer(SMALL, threads=0)


def test_model_copy_is_frozen_while_training_goes_on(rng) -> None:
    from hapctl.model.entropy import cell_centres, entropy_map

    tr = OnlineTrainer(SMALL, seed=0)
    tr.add(*_data(rng, 200))
    tr.train_for(0.5)
    frozen = tr.model_copy()
    assert not frozen.training and not any(p.requires_grad for p in frozen.parameters())
    assert _same(frozen.state_dict(), tr.served_model.state_dict())
    xs = cell_centres(0, 145, 8)
    z = np.zeros((2, 6), dtype=np.float32)
    before = entropy_map(frozen, xs, xs, z)
    done = threading.Event()

    def train() -> None:
        tr.train_for(2.0)
        done.set()

    t = threading.Thread(target=train)
    t.start()
    copies = [tr.model_copy() for _ in range(3)]  # between steps, while training runs
    t.join()
    assert done.is_set() and tr.model.training
    np.testing.assert_array_equal(entropy_map(frozen, xs, xs, z), before)
    assert not _same(frozen.state_dict(), _weights(tr))
    assert all(np.isfinite(entropy_map(m, xs, xs, z)).all() for m in copies)


EMA = SMALL.replace(ema_decay=0.9)
PLAIN = SMALL.replace(ema_decay=0.0)


def test_the_moving_average_is_the_recursion_over_the_trained_weights(rng) -> None:
    """Served weights with `ema_decay` d, against the recursion e_1 = w_1, e_k = d e_(k-1) +
    (1 - d) w_k over the weights of a trainer without an average, step by step: the average does
    not change the training, and it is what the trainer serves."""
    x, c = _data(rng, 200)
    plain, averaged = OnlineTrainer(PLAIN, seed=5), OnlineTrainer(EMA, seed=5)
    for tr in (plain, averaged):
        tr.add(x, c)
    assert plain.served_model is plain.model
    expected: dict[str, torch.Tensor] = {}
    for _ in range(12):
        plain.train_steps(1)
        w = {k: v.double() for k, v in plain.model.named_parameters()}
        expected = w if not expected else {k: 0.9 * expected[k] + 0.1 * w[k] for k in w}
    averaged.train_steps(12)
    assert _same(_weights(plain), _weights(averaged))  # training itself is untouched
    served = dict(averaged.served_model.named_parameters())
    for k, v in expected.items():
        torch.testing.assert_close(served[k].double(), v, rtol=1e-5, atol=1e-6)
    # 12 steps of a 10-step average lag the trained weights: the two differ
    assert not _same(averaged.served_model.state_dict(), _weights(averaged))
    frozen = averaged.model_copy()
    assert _same(frozen.state_dict(), averaged.served_model.state_dict())
    assert not frozen.training and not averaged.served_model.training


def test_a_checkpoint_with_an_average_serves_it_and_continues_identically(tmp_path, rng) -> None:
    x, c = _data(rng, 200)
    a = OnlineTrainer(EMA, seed=3)
    a.add(x, c)
    a.train_for(1.05)
    path = a.save(tmp_path / "model.pt")
    # a reader of the checkpoint evaluates the served (averaged) weights
    assert _same(load_model(path).state_dict(), a.served_model.state_dict())
    b = OnlineTrainer(EMA, seed=99)
    b.add(x, c)
    b.load(path)
    assert _same(_weights(a), _weights(b))
    a.train_for(1.05)
    b.train_for(1.05)
    assert _same(_weights(a), _weights(b))
    assert _same(a.served_model.state_dict(), b.served_model.state_dict())
    # a checkpoint without an average: training continues from its weights, the average starts there
    p0 = OnlineTrainer(PLAIN, seed=3)
    p0.add(x, c)
    p0.train_for(1.05)
    d = OnlineTrainer(EMA, seed=0)
    d.add(x, c)
    d.load(p0.save(tmp_path / "plain.pt"))
    assert _same(_weights(d), _weights(p0))
    assert _same(d.served_model.state_dict(), _weights(p0))


def test_divergence_restores_the_average_too(rng) -> None:
    tr = OnlineTrainer(EMA, seed=0)
    tr.add(*_data(rng, 100))
    tr.train_for(0.5)
    good = {k: v.clone() for k, v in tr.served_model.state_dict().items()}
    with torch.no_grad():
        cast(nn.Linear, tr.model.decoder[1]).weight[0, 0] = float("nan")
    with pytest.raises(TrainingDiverged):
        tr.train_for(0.5)
    assert _same(tr.served_model.state_dict(), good)



def test_replay_weights_are_one_over_the_samples_in_a_cell() -> None:
    c = np.array([[0.1, 0.1], [0.2, 2.4], [3.0, 0.1], [2.6, 2.4], [0.4, 0.4], [-0.1, 0.2]])
    # cells of 2.5 mm: (0, 0) holds three samples, (1, 0) two and (-1, 0) one; each of the three
    # cells is drawn from a third of the time
    w = replay_weights(c, 2.5)
    np.testing.assert_allclose(w * 3, [1 / 3, 1 / 3, 1 / 2, 1 / 2, 1 / 3, 1.0])
    assert w.sum() == pytest.approx(1.0)
    # power 0: every sample alike; +1: each in proportion to its cell's count (9 + 4 + 1 = 14)
    np.testing.assert_allclose(replay_weights(c, 2.5, 0.0), np.full(6, 1 / 6))
    np.testing.assert_allclose(replay_weights(c, 2.5, 1.0) * 14, [3, 3, 2, 2, 3, 1])


def _recording(tr: OnlineTrainer) -> list[np.ndarray]:
    """The first condition column of every batch `tr` draws from now on."""
    drawn: list[np.ndarray] = []
    real_loss = tr.model.loss

    def recording_loss(xb, cb, generator=None):
        drawn.append(cb[:, 0].numpy().copy())
        return real_loss(xb, cb, generator=generator)

    tr.model.loss = recording_loss  # type: ignore[method-assign]
    return drawn


def _two_corners(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """900 samples in one corner of the scene (x < 2 mm) and 100 in the other (x > 100 mm)."""
    x, c = _data(rng, 1000)
    c[:900] = rng.uniform(0.0, 2.0, (900, 2))
    c[900:] = rng.uniform(100.0, 102.0, (100, 2))
    return x, c


@pytest.mark.parametrize("cell_mm, power, share", [(0.0, -1.0, 0.1), (2.5, -1.0, 0.5), (2.5, 0.0, 0.1),
                                                    (2.5, 1.0, 0.1 * 0.1 / (0.9 * 0.9 + 0.1 * 0.1))])
def test_replay_by_cell_draws_the_cells_as_its_power_says(rng, cell_mm: float, power: float,
                                                          share: float) -> None:
    """900 samples in one corner of the scene and 100 in the other: uniform draws take a tenth of
    their batches from the second, balanced replay half, emphasised replay (+1) 1.2 %."""
    tr = OnlineTrainer(ModelConfig(batch_size=256, replay_cell_mm=cell_mm, replay_power=power), seed=0)
    tr.add(*_two_corners(rng))
    drawn = _recording(tr)
    tr.train_steps(20)
    got = float(np.mean(np.concatenate(drawn) > 50.0))
    assert got == pytest.approx(share, abs=0.03 if share > 0.05 else 0.006)


def test_balanced_replay_is_bit_for_bit_repeatable_in_lockstep(rng) -> None:
    cfg = ModelConfig(batch_size=32, steps_per_data_s=10.0, replay_cell_mm=5.0)
    a, b = OnlineTrainer(cfg, seed=3), OnlineTrainer(cfg, seed=3)
    for _ in range(3):
        x, c = _data(rng, 200)
        for tr in (a, b):
            tr.add(x, c)
            tr.train_for(1.0)
    assert a.steps == b.steps == 30 and _same(_weights(a), _weights(b))
    plain = OnlineTrainer(ModelConfig(batch_size=32, steps_per_data_s=10.0), seed=3)
    plain.add(*a.data())
    plain.train_for(3.0)
    assert not _same(_weights(plain), _weights(a))


def test_online_draw_weights_follow_the_rule_one_sample_at_a_time() -> None:
    """The rule summed directly: one sample arrives, then one step draws from all held; each
    held sample's share of that step is 1/n. No steps before `first` are held."""
    n, first = 300, 16
    direct = np.zeros(n)
    for held in range(first, n + 1):
        direct[:held] += 1.0 / held
    np.testing.assert_allclose(online_draw_weights(n, first), direct / direct.sum(), rtol=1e-12)
    w = online_draw_weights(n, first)
    assert np.all(np.diff(w) <= 0) and w[0] == w[first - 1] and w[0] / w[-1] > 30
    np.testing.assert_allclose(online_draw_weights(5, first=1), np.array([137, 77, 47, 27, 12]) / 300)


def test_online_draw_weights_are_an_online_trainers_share_of_draws(rng) -> None:
    """An OnlineTrainer fed 40 chunks of 50 samples, each followed by the steps owed for it,
    draws each quarter of the samples (in arrival order) as often as the weights say: the first
    quarter about 0.6 of all draws, the last about 0.07, not a quarter each."""
    x, c = _data(rng, 2000)
    c[:, 0] = np.arange(2000)  # the arrival index, recorded through the batches
    tr = OnlineTrainer(ModelConfig(batch_size=256, steps_per_data_s=5.0), seed=0)
    drawn = _recording(tr)
    for k in range(40):
        tr.add(x[50 * k: 50 * (k + 1)], c[50 * k: 50 * (k + 1)])
        tr.train_for(1.0)
    idx = np.concatenate(drawn).astype(int)
    got = np.bincount(idx // 500, minlength=4) / len(idx)
    want = online_draw_weights(2000, first=50).reshape(4, 500).sum(axis=1)
    assert want[0] > 0.55 and want[3] < 0.1
    np.testing.assert_allclose(got, want, atol=0.012)


def test_draw_weights_set_the_share_of_the_batches(rng) -> None:
    """900 samples in one corner weighted 1 each, 100 in the other weighted 9 each: half the
    draws from each corner; None draws uniformly again (a tenth from the second)."""
    tr = OnlineTrainer(ModelConfig(batch_size=256), seed=0)
    tr.add(*_two_corners(rng))
    drawn = _recording(tr)
    tr.set_draw_weights(np.r_[np.ones(900), np.full(100, 9.0)])
    tr.train_steps(20)
    assert float(np.mean(np.concatenate(drawn) > 50.0)) == pytest.approx(0.5, abs=0.03)
    drawn.clear()
    tr.set_draw_weights(None)
    tr.train_steps(20)
    assert float(np.mean(np.concatenate(drawn) > 50.0)) == pytest.approx(0.1, abs=0.03)


@pytest.mark.parametrize("weights, needle", [(np.ones(9), "10 finite"), (np.r_[-1.0, np.ones(9)], "non-negative"),
                                             (np.zeros(10), "not all zero"),
                                             (np.r_[np.nan, np.ones(9)], "finite")])
def test_bad_draw_weights_are_refused(rng, weights: np.ndarray, needle: str) -> None:
    tr = OnlineTrainer(SMALL, seed=0)
    tr.add(*_data(rng, 10))
    with pytest.raises(DataError, match=needle):
        tr.set_draw_weights(weights)


def test_draw_weights_and_replay_by_cell_exclude_each_other(rng) -> None:
    tr = OnlineTrainer(ModelConfig(replay_cell_mm=5.0), seed=0)
    tr.add(*_data(rng, 10))
    with pytest.raises(ConfigError, match="replay_cell_mm"):
        tr.set_draw_weights(np.ones(10))
