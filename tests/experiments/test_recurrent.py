"""experiments.peers.network: the LSTM peer learns a known task, is deterministic, never reads hidden
observations in forecast mode, refuses bad input by name, and keeps its best validation params.

Every fit here has the same shapes, cell, width and batch size, so the training epoch compiles once
for the module. The GRU cell is fitted (and its parameters counted) by the peers' end-to-end test,
tests/experiments/test_compare_peers.py, whose one compiled fit serves both.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from experiments.peers import network as recurrent
from experiments.peers.network import PushSequences, RecurrentConfig, fit_recurrent

T, Y, D = 12, 3, 2
CFG = RecurrentConfig(hidden=16, learning_rate=1e-2, batch_size=16, max_epochs=150, patience=30)


def _counter(n: int, seed: int, *, random_labels: bool = False) -> PushSequences:
    """A known deterministic task: y_{t+1} = (t + k) mod 3, with k in {0, 1, 2} given by the
    push's one motor feature (k - 1); lengths 8..12 (padding exercised); the states are noise
    the network has to learn to ignore. ``random_labels``: labels drawn at random instead (an
    unlearnable task, on which a network can only overfit)."""
    r = np.random.default_rng(seed)
    k = r.integers(0, 3, n)
    lengths = r.integers(8, T + 1, n)
    t = np.arange(T)
    y = r.integers(0, Y, (n, T)) if random_labels else (t[None, :] + k[:, None]) % Y
    y = np.where(t[None, :] < lengths[:, None], y, -1)
    motor = (k[:, None] - 1.0) if not random_labels else r.normal(size=(n, 1))
    return PushSequences(r.normal(size=(n, T + 1, D)), motor, y, lengths, Y)


def _leaves(model) -> list[np.ndarray]:
    return [np.asarray(a) for a in jax.tree_util.tree_leaves(model.params)]


def _accuracy(probs: np.ndarray, seqs: PushSequences) -> float:
    valid = seqs.outputs >= 0
    return float((probs.argmax(-1) == seqs.outputs)[valid].mean())


@pytest.fixture(scope="module")
def fitted():
    train = _counter(40, seed=0)
    model, report = fit_recurrent(train, CFG)
    return train, model, report


def test_learns_a_deterministic_sequence_task_in_every_mode(fitted):
    train, model, report = fitted
    assert int(train.lengths.sum()) >= 300  # "a few hundred steps"
    held = _counter(24, seed=1)
    cuts = np.random.default_rng(2).integers(0, held.lengths + 1)
    for observed_until in (T, 0, 4, cuts):
        p = model.output_probs(held, observed_until)
        assert p.dtype == np.float64 and p.shape == (24, T, Y)
        assert _accuracy(p, held) == 1.0, observed_until
        rec = np.arange(T)[None, :] < held.lengths[:, None]
        np.testing.assert_allclose(p.sum(-1)[rec], 1.0, atol=1e-12)
        assert np.all(p[~rec] == 0.0)
    assert report.n_train + report.n_validation == len(train)
    assert report.seconds > 0 and 1 <= report.epochs <= CFG.max_epochs


def test_parameter_count_is_the_lstm_formula(fitted):
    _, model, report = fitted
    h, n_in = CFG.hidden, 1 + 1 + Y + D + 1  # motor, t/T, label one-hot, state, observed bit
    assert model.n_parameters == 4 * (n_in * h + h * h + h) + h * Y + Y == report.n_parameters


def test_batched_prediction_equals_one_push_at_a_time(fitted):
    _, model, _ = fitted
    held = _counter(6, seed=3)
    cuts = np.array([0, 1, 3, 5, 8, T])
    batch = model.output_probs(held, cuts)
    for i in range(len(held)):
        one = model.output_probs(held.take([i]), cuts[i : i + 1])
        np.testing.assert_allclose(batch[i], one[0], rtol=1e-6, atol=1e-7)


def test_forecast_never_reads_hidden_states_or_labels(fitted):
    _, model, _ = fitted
    held = _counter(10, seed=4)
    cuts = np.random.default_rng(5).integers(1, held.lengths)  # 1..T_i - 1: something hidden
    p = model.output_probs(held, cuts)
    t = np.arange(T)
    hidden_frame = t[None, :] > cuts[:, None]  # [B, T]: states s_t with t > t0
    hidden_label = (t[None, :] >= cuts[:, None]) & (held.outputs >= 0)  # y_{t+1}, t >= t0
    states = held.states.copy()
    states[:, 1:][hidden_frame] += 7.0  # frames 1..T; frame t is hidden when t > t0
    outputs = np.where(hidden_label, (held.outputs + 1) % Y, held.outputs)
    changed = dataclasses.replace(held, states=states, outputs=outputs)
    assert np.array_equal(model.output_probs(changed, cuts), p)
    # The control: the last observed label y_{t0} does change the forecast (the test can fail).
    observed = np.zeros_like(hidden_label)
    observed[np.arange(len(held)), cuts - 1] = True
    seen = dataclasses.replace(held, outputs=np.where(observed, (held.outputs + 1) % Y, outputs))
    assert not np.array_equal(model.output_probs(seen, cuts), p)


def test_same_seed_bit_identical_other_seed_different_no_recompile():
    train = _counter(40, seed=0)
    short = dataclasses.replace(CFG, max_epochs=3)
    a, _ = fit_recurrent(train, short)
    compiled = recurrent._epoch_jit._cache_size()
    b, _ = fit_recurrent(train, short)
    c, _ = fit_recurrent(train, dataclasses.replace(short, seed=1))
    assert recurrent._epoch_jit._cache_size() == compiled  # same shapes: no second compile
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()
    assert a.output_probs(train, 5).tobytes() == b.output_probs(train, 5).tobytes()
    assert any(not np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(c), strict=True))
    assert not np.array_equal(a.output_probs(train, 5), c.output_probs(train, 5))


def test_early_stopping_keeps_the_best_validation_params():
    # Random labels with a continuous motor feature per push: the network can only memorise the
    # training pushes, so the validation loss bottoms out and rises again.
    train = _counter(40, seed=6, random_labels=True)
    cfg = dataclasses.replace(CFG, learning_rate=3e-2, max_epochs=300, patience=8)
    model, report = fit_recurrent(train, cfg)
    hist = np.asarray(report.validation_loss)
    assert report.stopped_early and report.epochs == report.best_epoch + cfg.patience + 1
    assert report.best_epoch == int(np.argmin(hist)) and hist[-1] > hist[report.best_epoch]
    # The returned params are the best epoch's: recompute its validation loss from predictions.
    val = train.take(report.validation_index)
    p = model.output_probs(val, report.validation_observed_until)
    rec = val.outputs >= 0
    p_true = np.take_along_axis(p, np.maximum(val.outputs, 0)[..., None], -1)[..., 0]
    nll = -np.log(p_true[rec]).mean()
    np.testing.assert_allclose(nll, hist[report.best_epoch], rtol=1e-5)
    assert nll < hist[-1]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("cell", "rnn"),
        ("hidden", 0),
        ("hidden", 8.0),
        ("learning_rate", 0.0),
        ("learning_rate", float("nan")),
        ("max_grad_norm", -1.0),
        ("batch_size", 0),
        ("max_epochs", True),
        ("patience", 0),
        ("validation_fraction", 0.0),
        ("validation_fraction", 0.95),
        ("teacher_forcing", 1.5),
        ("seed", -1),
    ],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=rf"RecurrentConfig\.{field}="):
        RecurrentConfig(**{field: value})


def _good() -> dict:
    s = _counter(4, seed=7)
    return dict(states=s.states, motor=s.motor, outputs=s.outputs, lengths=s.lengths, n_outputs=Y)


@pytest.mark.parametrize(
    ("field", "change"),
    [
        ("states", lambda g: g["states"][:, :-1]),  # T frames instead of T+1
        ("states", lambda g: g["states"].astype(np.int64)),
        ("states", lambda g: np.where(True, np.nan, g["states"])),
        ("motor", lambda g: g["motor"][:-1]),
        ("motor", lambda g: g["motor"][:, 0]),
        ("outputs", lambda g: g["outputs"].astype(np.float64)),
        ("outputs", lambda g: np.where(g["outputs"] >= 0, Y, -1)),  # label out of range
        ("outputs", lambda g: np.where(g["outputs"] >= 0, g["outputs"], 0)),  # padding not -1
        ("lengths", lambda g: g["lengths"] + T),
        ("lengths", lambda g: g["lengths"][:-1]),
        ("n_outputs", lambda g: 0),
    ],
)
def test_bad_sequences_name_the_field(field, change):
    g = _good()
    g[field] = change(g)
    with pytest.raises(ValueError, match=rf"PushSequences\.{field}"):
        PushSequences(**g)


def test_prediction_refuses_data_of_another_shape(fitted):
    _, model, _ = fitted
    g = _good()
    with pytest.raises(ValueError, match=r"PushSequences\.states"):
        model.output_probs(PushSequences(**{**g, "states": g["states"][..., :1]}), T)
    with pytest.raises(ValueError, match="observed_until"):
        model.output_probs(PushSequences(**g), T + 1)
    with pytest.raises(ValueError, match="train"):
        fit_recurrent(g, CFG)  # type: ignore[arg-type]
