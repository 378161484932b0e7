"""experiments.evaluate: the scorer, the machine's open-loop / one-step predictions and the
output baselines (through the k-fold API) on hand-made cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.machines import TwoStateMachine

import cryssmex_jax as cx
from experiments.config import EvaluationConfig, EventsConfig
from experiments.evaluate import (
    BASE_MAJORITY,
    BASE_PER_SYMBOL,
    METHOD_MACHINE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    PROB_FLOOR,
    FoldData,
    baseline_predictions,
    fold_scores,
    machine_predictions,
    score,
    unseen_input_fraction,
)
from experiments.events import Sequences, fit_normalizer, sequences_from_dataset, split_actions

EPS = PROB_FLOOR
N_OUT = 5


def _padded(probs, outputs):
    """Per-push [T_i, Y] / [T_i] lists -> the scorer's [B, T, Y] / [B, T] (-1 padding)."""
    t = max(len(y) for y in outputs)
    p = np.zeros((len(probs), t, probs[0].shape[1]))
    y = np.full((len(outputs), t), -1)
    for i, (a, b) in enumerate(zip(probs, outputs, strict=True)):
        p[i, : len(a)] = a
        y[i, : len(b)] = b
    return p, y


def _seqs(inputs, outputs, d=2):
    states = tuple(np.zeros((len(x) + 1, d)) for x in inputs)
    return Sequences(
        states,
        tuple(np.asarray(x, np.int64) for x in inputs),
        tuple(np.asarray(y, np.int64) for y in outputs),
        np.arange(len(inputs)),
    )


def test_distribution_metrics_known_answer():
    probs = [np.array([[0.5, 0.5, 0, 0, 0], [0, 0, 0, 0, 0]]), np.array([[0, 0, 0.2, 0, 0.8]])]
    outputs = [np.array([1, 2]), np.array([4])]
    r = score(*_padded(probs, outputs))
    # step 1: tie -> lowest index 0 != 1 (wrong), p = 0.5; step 2: no mass (wrong, eps);
    # step 3: argmax 4 == 4 (right), p = 0.8.
    assert r.accuracy == pytest.approx(1 / 3)
    assert r.log_likelihood_per_step == pytest.approx(
        (math.log(0.5) + math.log(EPS) + math.log(0.8)) / 3
    )
    assert r.no_mass_fraction == pytest.approx(1 / 3)
    assert r.accuracy_with_mass == pytest.approx(1 / 2)  # 1 right of the 2 steps with mass
    assert r.n_steps == 3


def test_zero_probability_with_mass_is_floored():
    r = score(*_padded([np.array([[1.0, 0, 0, 0, 0]])], [np.array([3])]))
    assert r.accuracy == 0.0 and r.no_mass_fraction == 0.0
    assert r.log_likelihood_per_step == pytest.approx(math.log(EPS))


TRAIN = _seqs([[0, 0, 1], [0, 1]], [[2, 2, 4], [2, 4]])
HELD = _seqs([[0, 1, 5]], [[2, 4, 4]])


def _fold(train, test):
    """A FoldData of symbol sequences (outcomes and actions are not read by these tests)."""
    return FoldData(
        train=train,
        test=test,
        outcome_train=np.zeros(len(train), np.int64),
        outcome_test=np.zeros(len(test), np.int64),
        actions_train=np.zeros((len(train), 5)),
        actions_test=np.zeros((len(test), 5)),
        n_outputs=N_OUT,
        n_outcomes=2,
        rest_output=0,
    )


def _baseline_open_loop(name):
    """The open-loop FoldScore of one baseline on (TRAIN, HELD) (fallback applied)."""
    scores = fold_scores(baseline_predictions(_fold(TRAIN, HELD), horizons=()))
    return next(s for s in scores if (s.method, s.mode) == (name, MODE_OPEN_LOOP))


def test_majority_baseline_known_answer():
    r = _baseline_open_loop(BASE_MAJORITY)
    # training outputs: 2 x3, 4 x2 -> always predict 2 with p(2)=0.6, p(4)=0.4
    assert r.accuracy == pytest.approx(1 / 3)
    assert r.log_likelihood == pytest.approx((math.log(0.6) + 2 * math.log(0.4)) / 3)
    assert r.no_mass_fraction == 0.0
    assert unseen_input_fraction(TRAIN, HELD) == pytest.approx(1 / 3)  # symbol 5 never in training
    assert r.n_states == 1


def test_per_input_baseline_known_answer():
    r = _baseline_open_loop(BASE_PER_SYMBOL)
    # x=0 -> always 2, x=1 -> always 4, x=5 unseen -> majority distribution (predict 2, p(4)=0.4)
    assert r.accuracy == pytest.approx(2 / 3)
    assert r.log_likelihood == pytest.approx(math.log(0.4) / 3)
    # the k-fold table measures no mass before the one fallback: the unseen x=5 step has none
    assert r.no_mass_fraction == pytest.approx(1 / 3)


class _TableMachine:
    """A hand-made one-state machine: the output counts per input symbol (no row = no mass)."""

    n_states, n_outputs, n_inputs, dim = 1, N_OUT, 3, 2

    def __init__(self, counts):
        rows = [(0, x, y, 0, c) for x, row in enumerate(counts) for y, c in enumerate(row) if c]
        r = np.asarray(rows, np.int64)
        self.transitions = cx.Transitions.from_rows(r[:, 0], r[:, 1], r[:, 2], r[:, 3], r[:, 4])

    def quantize(self, v):
        return np.zeros(len(v), np.int64)


TABLE = [[0, 0, 2, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 1, 1]]


def _machine_pred(machine, held, mode):
    """The machine's prediction of ``mode`` on ``held`` (before the fallback)."""
    preds = machine_predictions(machine, _fold(TRAIN, held), horizons=(), filter_outputs=True)
    return next(p for p in preds if p.mode == mode and p.horizon is None)


def test_machine_probs_normalise_and_cut_at_unseen_symbol():
    m = _TableMachine(TABLE)
    held = _seqs([[0, 2, 7, 0]], [[2, 3, 0, 2]])
    p = _machine_pred(m, held, MODE_OPEN_LOOP).probs[0]
    np.testing.assert_allclose(p[0], [0, 0, 1, 0, 0])
    np.testing.assert_allclose(p[1], [0, 0, 0, 0.5, 0.5])
    # symbol 7 >= n_inputs: that step and every later one have no mass (the mass never returns).
    np.testing.assert_array_equal(p[2:], 0.0)


def test_machine_evaluation_known_answer():
    m = _TableMachine(TABLE)
    # (the no-mass step x1 comes last in its push: a real machine never regains lost mass)
    held = _seqs([[0, 2, 1], [2, 9]], [[2, 4, 2], [3, 1]])
    pred = _machine_pred(m, held, MODE_OPEN_LOOP)
    r = score(pred.probs, pred.targets)  # the scorer before the fallback: no mass = wrong, floor
    # steps: (x0,y2) right p=1; (x2,y4) tie 3/4 -> predicts 3, wrong, p=.5; (x1) no mass;
    # (x2,y3) right p=.5; (x9) unseen -> no mass.
    assert r.accuracy == pytest.approx(2 / 5)
    assert r.no_mass_fraction == pytest.approx(2 / 5)
    assert r.log_likelihood_per_step == pytest.approx(
        (0 + 2 * math.log(EPS) + 2 * math.log(0.5)) / 5
    )
    assert pred.method == "CrySSMEx" == METHOD_MACHINE and pred.n_states == 1 and r.n_steps == 5


def test_split_is_seeded_disjoint_and_sized():
    cfg = EvaluationConfig(held_out_fraction=0.2, seed=3)
    tr, ho = split_actions(90, cfg)
    assert len(ho) == 18 and len(tr) == 72
    assert not set(tr) & set(ho) and sorted([*tr, *ho]) == list(range(90))
    _, ho2 = split_actions(90, cfg)
    np.testing.assert_array_equal(ho, ho2)
    _, ho3 = split_actions(90, EvaluationConfig(held_out_fraction=0.2, seed=4))
    assert set(ho) != set(ho3)
    assert len(split_actions(5, EvaluationConfig(held_out_fraction=0.0))[1]) == 0
    assert len(split_actions(2, EvaluationConfig(held_out_fraction=0.05))[1]) == 1  # at least one
    assert (
        len(split_actions(1, EvaluationConfig(held_out_fraction=0.5))[0]) == 1
    )  # keep a train push


class _FakeDataset:
    def __init__(self):
        self.length = np.array([2, 3])
        self.poses = np.arange(2 * 4 * 6, dtype=np.float64).reshape(2, 4, 6)
        self.inputs = np.array([[5, 6, -1], [7, 8, 9]])
        self.output_symbols = np.array([[0, 1, -1], [2, 3, 4]])

    def component(self, name):
        return self.poses[..., ("x", "y", "z", "roll", "pitch", "yaw").index(name.split(".")[-1])]


def test_sequences_truncate_at_length_and_pick_scaled_components():
    ds = _FakeDataset()
    # The [events] scale lives in the normaliser; "none" = the scaling alone.
    cfg = EventsConfig(state=("z", "yaw"), normalize="none", scale=(10.0, 1.0))
    s = sequences_from_dataset(ds, cfg, [1, 0], fit_normalizer(ds, cfg, [1, 0]))
    assert s.index.tolist() == [1, 0]
    assert s.states[0].shape == (4, 2) and s.states[1].shape == (3, 2)
    np.testing.assert_allclose(s.states[1][:, 0], ds.poses[0, :3, 2] * 10.0)
    np.testing.assert_allclose(s.states[1][:, 1], ds.poses[0, :3, 5])
    assert s.inputs[1].tolist() == [5, 6] and s.outputs[0].tolist() == [2, 3, 4]
    assert s.n_steps == 5 and s.pairs()[1][0].tolist() == [5, 6]


def test_one_step_from_observed_pose_known_answer():
    m = TwoStateMachine()
    states = (np.array([[-1.0, 0], [1.0, 0], [1.0, 0], [-1.0, 0]]),)
    held = Sequences(states, (np.array([0, 0, 1]),), (np.array([2, 1, 4]),), np.arange(1))
    pred = _machine_pred(m, held, MODE_ONE_STEP)
    p = pred.probs[0]
    np.testing.assert_allclose(p[0], [0, 0, 0.75, 0, 0.25])  # q0, x0: 3 x y2, 1 x y4
    np.testing.assert_allclose(p[1], [0, 1, 0, 0, 0])  # q1, x0: always y1
    np.testing.assert_array_equal(p[2], 0.0)  # (q1, x1) never observed: no mass
    r = score(pred.probs, pred.targets)
    assert r.accuracy == pytest.approx(2 / 3) and r.no_mass_fraction == pytest.approx(1 / 3)
    assert r.log_likelihood_per_step == pytest.approx((math.log(0.75) + math.log(EPS)) / 3)
