"""AALpy comparison: an IOAlergia model as cx.Transitions, scored by the one forward pass and scorer."""

import math

import numpy as np
import pytest

import cryssmex_jax as cx

pytest.importorskip("aalpy")

from aalpy.automata import StochasticMealyMachine

from experiments.config import CompareConfig
from experiments.evaluate import (
    MODE_OPEN_LOOP,
    PROB_FLOOR,
    fold_scores,
    score,
    unseen_input_fraction,
)
from experiments.events import Sequences
from experiments.peers.aalpy import learn_ioalergia, smm_table, to_aalpy_traces
from experiments.peers.ioalergia import _smm_predictions, ioalergia_predictions


def _seqs(traces):
    xs, ys = zip(*traces, strict=True)
    states = tuple(np.zeros((len(x) + 1, 1)) for x in xs)
    return Sequences(
        states, tuple(map(np.asarray, xs)), tuple(map(np.asarray, ys)), np.arange(len(xs))
    )


def _known_smm():
    """A (initial): x=0 -> (A, y=0, .5) | (B, y=1, .5); x=1 -> (A, y=2, 1). B: x=0 -> (B, y=1, 1)."""
    return StochasticMealyMachine.from_state_setup(
        {
            "A": {0: [("A", 0, 0.5), ("B", 1, 0.5)], 1: [("A", 2, 1.0)]},
            "B": {0: [("B", 1, 1.0)]},
        }
    )


def test_forward_matches_hand_computed():
    model = _known_smm()
    table, n_states, q0 = smm_table(model)
    xs = np.array([[0, 0, 1], [1, 5, -1]])
    test = [(np.array([0, 0, 1]), np.array([1, 1, 2])), (np.array([1, 5]), np.array([2, 0]))]
    fd = _fold_of(test, test, outcome_train=[0, 0], outcome_test=[0, 0])
    preds = _smm_predictions(
        "io",
        table,
        n_states,
        q0,
        fd,
        (fd.train.inputs, fd.test.inputs),
        horizons=(),
        filter_outputs=False,
    )
    out_p = next(p for p in preds if p.mode == MODE_OPEN_LOOP).probs  # the peers' open loop
    b0 = np.zeros((2, n_states))
    b0[:, q0] = 1.0
    _, _, mass = cx.forward(table, b0, xs, n_outputs=3)
    # trace 1: b1 = (.5, .5); b2 = (.25, .75); x=1 is unseen at B: .75 of the mass is lost.
    np.testing.assert_allclose(out_p[0], [[0.5, 0.5, 0.0], [0.25, 0.75, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(mass[0], [1.0, 1.0, 0.25])
    # trace 2: x=1 -> y=2 surely; x=5 never seen: no mass, all-zero row; padding row is zero too.
    np.testing.assert_allclose(out_p[1], [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(mass[1, :2], [1.0, 0.0])

    s = score(out_p, np.array([[1, 1, 2], [2, 0, -1]]))
    # argmax ties go to the lowest index: step 1 of trace 1 predicts y=0 (wrong).
    assert s.n_steps == 5
    assert s.accuracy == pytest.approx(3 / 5)
    expected_ll = (math.log(0.5) + math.log(0.75) + 0.0 + 0.0 + math.log(PROB_FLOOR)) / 5
    assert s.log_likelihood_per_step == pytest.approx(expected_ll)
    assert s.no_mass_fraction == pytest.approx(1 / 5)


def _sample(rng, n, t):
    """Traces of the known SMM (ground truth for learning)."""
    traces = []
    for _ in range(n):
        state = "A"
        xs, ys = [], []
        for _ in range(t):
            x = int(rng.integers(0, 2)) if state == "A" else 0
            if state == "A" and x == 0:
                if rng.random() < 0.5:
                    y = 0
                else:
                    y, state = 1, "B"
            elif state == "A":
                y = 2
            else:
                y = 1
            xs.append(x)
            ys.append(y)
        traces.append((np.array(xs), np.array(ys)))
    return traces


def test_ioalergia_recovers_known_model_and_compare_dict():
    rng = np.random.default_rng(0)
    train, held = _sample(rng, 300, 6), _sample(rng, 50, 6)
    model = learn_ioalergia(train, eps=0.05)
    assert len(model.states) == 2
    # The learned probabilities are the empirical frequencies at the true state A.
    counts = {0: 0, 1: 0}
    for xs, ys in train:
        in_a = True
        for x, y in zip(xs, ys, strict=True):
            if in_a and x == 0:
                counts[int(y)] += 1
            in_a = in_a and y != 1
    probs = {y: p for _, y, p in model.initial_state.transitions[0]}
    assert probs[0] == pytest.approx(counts[0] / (counts[0] + counts[1]))
    assert probs[1] == pytest.approx(counts[1] / (counts[0] + counts[1]))

    # The k-fold peers' IOAlergia row (experiments.peers) learned on train, open loop on held.
    fd = _fold_of(train, held, outcome_train=[0] * len(train), outcome_test=[0] * len(held))
    preds = ioalergia_predictions(
        fd,
        CompareConfig(eps=0.05, encodings=("run",)),
        horizons=(),
        filter_outputs=True,
        seed=0,
    )
    r = next(s for s in fold_scores(preds) if s.mode == MODE_OPEN_LOOP)
    assert r.method == "ioalergia"
    assert set(r.to_dict()) >= {"accuracy", "log_likelihood", "no_mass_fraction", "n_states"}
    assert r.details["eps"] == 0.05 and r.details["learn_seconds"] >= 0.0
    assert r.n_states == 2 and r.no_mass_fraction == 0.0
    assert unseen_input_fraction(fd.train, fd.test) == 0.0
    # Under the true model the per-step log-likelihood is bounded by the entropy of the coin flips.
    assert -math.log(2) - 0.1 < r.log_likelihood <= 0.0
    assert 0.5 < r.accuracy <= 1.0


def test_bad_input_is_a_value_error():
    with pytest.raises(ValueError, match="eps"):
        learn_ioalergia([(np.array([0]), np.array([1]))], eps=0.0)
    with pytest.raises(ValueError, match="differ in length"):
        to_aalpy_traces([(np.array([0, 1]), np.array([1]))])
    with pytest.raises(ValueError, match="padding"):
        to_aalpy_traces([(np.array([0, -1]), np.array([1, -1]))])


def _fold_of(train_traces, test_traces, outcome_train, outcome_test):
    """A FoldData of symbol traces (one-dimensional zero states; actions unused here)."""
    from experiments.evaluate import FoldData

    tr, te = _seqs(train_traces), _seqs(test_traces)
    return FoldData(
        train=tr,
        test=te,
        outcome_train=np.asarray(outcome_train, np.int64),
        outcome_test=np.asarray(outcome_test, np.int64),
        actions_train=np.zeros((len(tr), 5)),
        actions_test=np.zeros((len(te), 5)),
        n_outputs=3,
        n_outcomes=2,
        rest_output=0,
    )


def test_filtered_forward_matches_hand_computed():
    """IOAlergia's filtered mode (experiments.peers): the belief is conditioned on every observed
    output (cx.forward(..., outputs=)); forecasts start from that belief; hand-computed below."""
    from experiments.evaluate import MODE_FILTERED, MODE_FORECAST, MODE_ONE_STEP, MODE_OUTCOME

    table, n_states, q0 = smm_table(_known_smm())
    test = [(np.array([0, 0, 1]), np.array([0, 1, 2])), (np.array([0, 0]), np.array([1, 1]))]
    train = [(np.array([0, 0]), np.array([1, 1])), (np.array([1, 0]), np.array([2, 0]))]
    fd = _fold_of(train, test, outcome_train=[1, 0], outcome_test=[0, 1])
    preds = _smm_predictions(
        "io",
        table,
        n_states,
        q0,
        fd,
        (fd.train.inputs, fd.test.inputs),
        horizons=(1, 2),
        filter_outputs=True,
    )
    by = {(p.mode, p.horizon): p for p in preds}
    half = [0.5, 0.5, 0.0]
    # push 1: from A, x=0 -> (.5, .5, 0); y=0 observed -> A; again (.5, .5, 0); y=1 -> B;
    # x=1 at B was never seen: no mass (open loop would keep A's .25 and predict y=2).
    # push 2: (.5, .5, 0); y=1 -> B; at B, x=0 -> y=1 surely; padding row zero.
    want = np.array([[half, half, [0, 0, 0]], [half, [0, 1, 0], [0, 0, 0]]], float)
    for mode in (MODE_FILTERED, MODE_ONE_STEP):
        np.testing.assert_allclose(by[(mode, None)].probs, want, atol=1e-15)
    # forecast h=2 from the filtered belief after step k: rows (push 1, k=0), (push 1, k=1),
    # (push 2, k=0) (k + 2 <= T_i): from A, x=0,0 -> p(y_2) = (.25, .75, 0); after y_1=0 (A),
    # x=0 then x=1 -> y_3: from A .5 stays in A (y=2 surely) and .5 goes to B (x=1 unseen):
    # mass .5 normalised to (0, 0, 1); push 2 from A: (.25, .75, 0).
    h2 = by[(MODE_FORECAST, 2)]
    rows = h2.targets[:, 0] >= 0
    np.testing.assert_allclose(
        h2.probs[rows, 0], [[0.25, 0.75, 0.0], [0.0, 0.0, 1.0], [0.25, 0.75, 0.0]], atol=1e-15
    )
    # outcome: training final beliefs (filtered): push 1 ends in B (outcome 1), push 2 in A
    # (outcome 0) -> p(o | A) = (1, 0), p(o | B) = (0, 1). Test open-loop final beliefs: push 1
    # (A .25 after x=0,0; x=1 keeps A's .25, B's .75 is lost) -> A -> (1, 0); push 2: (.25, .75)
    # -> (.25, .75).
    out = by[(MODE_OUTCOME, None)]
    np.testing.assert_allclose(out.probs[:, 0], [[1.0, 0.0], [0.25, 0.75]], atol=1e-15)
