"""Prediction and action uncertainty (cx.predict, cx.action_uncertainty) on hand-made machines."""

import dataclasses
import math

import numpy as np
import pytest
from support.machines import HandMachine, slow_predict

import cryssmex_jax as cx

# A deterministic 3-state machine in R^2: state k has its model vector at (k, 0).
# q0 -x0/y0-> q1 -x1/y1-> q2 -x0/y2-> q0 ; q0 -x1/y0-> q0.
DET_ROWS = [(0, 0, 0, 1, 4), (1, 1, 1, 2, 3), (2, 0, 2, 0, 2), (0, 1, 0, 0, 5)]
VECS = {0: [[0.0, 0.0]], 1: [[1.0, 0.0]], 2: [[2.0, 0.0], [2.0, 2.0]]}


def test_uncertainty_zero_for_covered_action_of_deterministic_machine():
    m = HandMachine(DET_ROWS, VECS, n_outputs=3)
    start = np.array([0.1, -0.1])
    inputs = np.array([0, 1, 0, 1, 0])  # q0 q1 q2 q0 q0 q1: every transition observed
    assert cx.action_uncertainty(m, start, inputs)[0] == 0.0
    p = cx.predict(m, start, inputs)
    np.testing.assert_array_equal(p.predicted_outputs[0], [0, 1, 2, 0, 0])
    np.testing.assert_array_equal(p.likely_state[0], [1, 2, 0, 0, 1])
    np.testing.assert_array_equal(p.mass[0], np.ones(5))
    # predicted pose = centroid of the model vectors of the state reached (q2: mean of two).
    np.testing.assert_allclose(p.predicted_pose[0, 1], [2.0, 1.0])
    np.testing.assert_allclose(p.predicted_pose[0, 0], [1.0, 0.0])


def test_uncertainty_grows_with_unseen_transitions():
    m = HandMachine(DET_ROWS, VECS, n_outputs=3)
    start = np.array([0.0, 0.0])
    log_y = math.log(3)
    # q1 never saw x0: lost at step 2 of 4 -> steps 2..4 cost log|Y| each.
    u1 = cx.action_uncertainty(m, start, np.array([0, 0, 1, 1]))[0]
    assert u1 == pytest.approx(3 * log_y)
    # lost already at step 1 (x=7 never seen, allowed on request) -> all 4 steps.
    u2 = cx.action_uncertainty(m, start, np.array([7, 0, 1, 1]), unseen="no_mass")[0]
    assert u2 == pytest.approx(4 * log_y)
    u0 = cx.action_uncertainty(m, start, np.array([0, 1, 0, 1]))[0]
    assert u0 == 0.0 < u1 < u2
    p = cx.predict(m, start, np.array([0, 0, 1, 1]))
    np.testing.assert_array_equal(p.mass[0], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(p.output_probs[0, 1:], 0.0)
    assert np.all(np.isnan(p.predicted_pose[0, 1:]))
    np.testing.assert_array_equal(p.predicted_outputs[0], [0, -1, -1, -1])


# A stochastic machine: q0 -x0-> (y0, q0) 1/4 | (y1, q1) 3/4 ; q1 -x0-> (y2, q1) 1 ; q1 has no x1.
STO_ROWS = [(0, 0, 0, 0, 1), (0, 0, 1, 1, 3), (1, 0, 2, 1, 2), (0, 1, 0, 0, 1)]
STO_VECS = {0: [[0.0]], 1: [[4.0]]}


def test_predict_matches_hand_computed_distributions():
    m = HandMachine(STO_ROWS, STO_VECS, n_outputs=3)
    p = cx.predict(m, np.array([0.2]), np.array([0, 0, 1]))
    # step 1: b = (1/4, 3/4); y = (1/4, 3/4, 0)
    # step 2: y = (1/16, 3/16, 3/4); b = (1/16, 15/16)
    # step 3: x1 only observed at q0: mass 1/16, all of it y0 -> q0.
    np.testing.assert_allclose(
        p.output_probs[0], [[0.25, 0.75, 0.0], [1 / 16, 3 / 16, 0.75], [1.0, 0.0, 0.0]]
    )
    np.testing.assert_allclose(p.state_probs[0], [[0.25, 0.75], [1 / 16, 15 / 16], [1.0, 0.0]])
    np.testing.assert_allclose(p.mass[0], [1.0, 1.0, 1 / 16])
    np.testing.assert_allclose(p.predicted_pose[0, :, 0], [3.0, 3.75, 0.0])

    def h(ps):
        return -sum(x * math.log(x) for x in ps if x > 0)

    expected = h([0.25, 0.75]) + h([1 / 16, 3 / 16, 0.75]) + (15 / 16) * math.log(3)
    assert cx.action_uncertainty(m, np.array([0.2]), np.array([0, 0, 1]))[0] == pytest.approx(
        expected
    )


def test_batched_matches_slow_reference_on_random_machine():
    rng = np.random.default_rng(3)
    n_states, n_inputs, n_out = 6, 9, 5
    rows = []
    for q in range(n_states):
        for x in rng.choice(n_inputs, size=5, replace=False):
            for _ in range(int(rng.integers(1, 4))):
                rows.append(
                    (
                        q,
                        int(x),
                        int(rng.integers(n_out)),
                        int(rng.integers(n_states)),
                        int(rng.integers(1, 6)),
                    )
                )
    vecs = {q: rng.normal(size=(int(rng.integers(1, 3)), 3)) for q in range(n_states)}
    m = HandMachine(rows, vecs, n_outputs=n_out, n_inputs=n_inputs)
    n, t = 40, 12
    starts = rng.normal(size=(n, 3))
    lengths = rng.integers(1, t + 1, size=n)
    inputs = np.full((n, t), -1)
    for i in range(n):
        inputs[i, : lengths[i]] = rng.integers(0, n_inputs + 1, size=lengths[i])  # n_inputs: unseen
    p = cx.predict(m, starts, inputs, unseen="no_mass")
    u = cx.action_uncertainty(m, starts, inputs, unseen="no_mass")
    np.testing.assert_array_equal(p.uncertainty(inputs), u)  # the same rule, one pass
    for i in range(n):
        ti = lengths[i]
        out_ref, st_ref, mass_ref = slow_predict(m, starts[i], inputs[i, :ti])
        np.testing.assert_allclose(p.output_probs[i, :ti], out_ref, atol=1e-12)
        np.testing.assert_allclose(p.state_probs[i, :ti], st_ref, atol=1e-12)
        np.testing.assert_allclose(p.mass[i, :ti], mass_ref, atol=1e-12)
        np.testing.assert_array_equal(p.output_probs[i, ti:], 0.0)
        single = cx.action_uncertainty(m, starts[i], inputs[i, :ti], unseen="no_mass")[0]
        assert u[i] == pytest.approx(single, abs=1e-12)
        h = -np.sum(
            np.where(out_ref > 0, out_ref * np.log(np.where(out_ref > 0, out_ref, 1)), 0), 1
        )
        assert single == pytest.approx(np.sum(mass_ref * h + (1 - mass_ref) * math.log(n_out)))
    # determinism: bit-identical on a second call
    np.testing.assert_array_equal(cx.action_uncertainty(m, starts, inputs, unseen="no_mass"), u)


def test_bad_shapes_are_value_errors():
    m = HandMachine(DET_ROWS, VECS, n_outputs=3)
    with pytest.raises(ValueError, match="start_vectors"):
        cx.predict(m, np.zeros((2, 2)), np.array([0]))
    with pytest.raises(ValueError, match="inputs"):
        cx.predict(m, np.zeros(2), np.zeros((1, 2, 1), dtype=int))
    with pytest.raises(ValueError, match="start_vectors"):
        cx.predict(m, np.zeros((3, 2)), np.zeros((2, 4), dtype=int))
    # one vector of the wrong size names start_vectors and the inputs as given
    with pytest.raises(
        ValueError,
        match=r"start_vectors: expected \[1, 2\] or \[2\] for "
        r"inputs of shape \(4,\), got \(3,\)",
    ):
        cx.predict(m, np.zeros(3), np.zeros(4, dtype=int))
    with pytest.raises(ValueError, match="start_vectors / inputs: not arrays of numbers"):
        cx.predict(m, np.zeros((2, 2)), [[0, 1], [1]])


def test_one_action_is_the_batch_of_one():
    m = HandMachine(DET_ROWS, VECS, n_outputs=3)
    start, inputs = np.array([0.1, -0.1]), np.array([0, 1, 7])
    one = cx.predict(m, start, inputs, unseen="no_mass")
    batch = cx.predict(m, start[None], inputs[None], unseen="no_mass")
    assert one.output_probs.shape == (1, 3, 3) and one.start_state.shape == (1,)
    for a, b in zip(dataclasses.astuple(one), dataclasses.astuple(batch), strict=True):
        np.testing.assert_array_equal(a, b)
    u = cx.action_uncertainty(m, start, inputs, unseen="no_mass")
    assert u.shape == (1,) and u[0] == pytest.approx(math.log(3))
    assert cx.predict(m, start, inputs, pose=False, unseen="no_mass").predicted_pose.shape == (
        1,
        3,
        0,
    )


@pytest.fixture(scope="module")
def extracted():
    """A real cx.extract on a known 3-state deterministic Mealy machine embedded in R^2."""
    rng = np.random.default_rng(0)
    centers = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])
    states, inputs, outputs = [], [], []
    for _ in range(30):
        q, s, xs, ys = 0, [centers[0] + 0.05 * rng.normal(size=2)], [], []
        for _ in range(8):
            x = int(rng.integers(2))
            ys.append((q * x) % 2 if q else x)
            q = (q + x + 1) % 3
            xs.append(x)
            s.append(centers[q] + 0.05 * rng.normal(size=2))
        states.append(np.array(s))
        inputs.append(np.array(xs))
        outputs.append(np.array(ys))
    result = cx.extract(cx.Events.from_sequences(states, inputs, outputs), cx.ExtractConfig())
    return result, states, inputs, centers


def test_real_machine_agrees_with_the_reference_and_covers_training(extracted):
    result, states, inputs, _ = extracted
    m = result.machine
    assert result.converged and m.is_deterministic
    rng = np.random.default_rng(1)
    for i in range(10):
        xs = rng.integers(0, 3, size=9)  # symbol 2 never occurs in training
        p = cx.predict(m, states[i][0], xs, unseen="no_mass")
        out_ref, _, mass_ref = slow_predict(m, states[i][0], xs)
        np.testing.assert_allclose(p.output_probs[0], out_ref, atol=1e-12)
        np.testing.assert_allclose(p.mass[0], mass_ref, atol=1e-12)
    for s, xs in zip(states, inputs, strict=True):
        # every training push is covered exactly by a deterministic machine: uncertainty 0
        assert cx.action_uncertainty(m, s[0], xs)[0] == 0.0
        p = cx.predict(m, s[0], xs)
        # the predicted pose is the reached state's model vectors: within the cluster noise
        assert np.max(np.abs(p.predicted_pose[0] - s[1:])) < 0.5
    # one unseen transition at step 4 of 8 costs log|Y| for each of the 5 remaining steps
    xs = inputs[0].copy()
    xs[3] = 2
    u = cx.action_uncertainty(m, states[0][0], xs, unseen="no_mass")[0]
    assert u == pytest.approx(5 * math.log(m.n_outputs))
    batch = cx.action_uncertainty(
        m, np.stack([s[0] for s in states[:2]]), np.stack([inputs[0], xs]), unseen="no_mass"
    )
    np.testing.assert_array_equal(batch, [0.0, u])


def test_forward_conditioned_on_true_outputs():
    """forward(..., outputs=y): one-step predictions p(y_t | x_1..t, y_1..t-1) and sequence probability."""
    m = HandMachine(STO_ROWS, STO_VECS, n_outputs=3)
    b0 = np.array([[1.0, 0.0], [1.0, 0.0]])
    xs = np.array([[0, 0], [0, 0]])
    ys = np.array([[1, 2], [0, 2]])
    out_p, st_p, mass = cx.forward(m.transitions, b0, xs, n_outputs=3, outputs=ys)
    # push 0: y1 = 1 (p 3/4) moves to q1, which surely gives y2 = 2
    np.testing.assert_allclose(out_p[0], [[0.25, 0.75, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(mass[0], [0.75, 0.75])
    np.testing.assert_allclose(st_p[0], [[0.0, 1.0], [0.0, 1.0]])
    # push 1: y1 = 0 (p 1/4) stays in q0, where y = 2 is impossible: the sequence has probability 0
    np.testing.assert_allclose(out_p[1], [[0.25, 0.75, 0.0], [0.25, 0.75, 0.0]])
    np.testing.assert_allclose(mass[1], [0.25, 0.0])
