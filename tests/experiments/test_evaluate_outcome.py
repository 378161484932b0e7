"""experiments.evaluate.outcome: the outcome readouts of an open loop, on hand-made tables with
known answers, and the label-set monitor's product with a method's table."""

from __future__ import annotations

import numpy as np
import pytest

import cryssmex_jax as cx
from experiments.evaluate.forward import final_belief, point
from experiments.evaluate.outcome import READOUTS, LabelSets, open_loop_outcome

N_OUT, N_OUTCOMES = 5, 4
TILT, REST = 3, 0  # labels
SLID, TILTED = 1, 2  # outcomes


def _table(rows):
    """Transitions from (q, x, y, q', count) rows, sorted as the class expects."""
    q, x, y, nq, c = (np.asarray(v) for v in zip(*sorted(rows), strict=True))
    return cx.Transitions(q=q, x=x, y=y, next_q=nq, count=c)


# From the start state 0 a push tilts the flap (label TILT) a quarter of the time and falls back;
# either way it ends in the resting state 1, where it stays.
TABLE = _table([(0, 0, TILT, 1, 1), (0, 0, REST, 1, 3), (1, 0, REST, 1, 4)])
TRAIN_OUTPUTS = (np.array([TILT, REST]), np.array([REST, REST]))
TRAIN_OUTCOMES = np.array([TILTED, SLID])


def _outcome(readout, x=((0, 0),)):
    x = np.asarray(x, np.int64)
    return open_loop_outcome(
        readout,
        TABLE,
        point(np.zeros(len(x), np.int64), 2),
        x,
        (x >= 0).sum(axis=1),
        point(np.array([1, 1]), 2),  # both training pushes end in state 1
        TRAIN_OUTPUTS,
        TRAIN_OUTCOMES,
        N_OUT,
        N_OUTCOMES,
    )


def test_final_state_readout_forgets_the_course_the_label_set_keeps_it():
    # The final state alone: both training pushes end in state 1, so p(o | q_T) is a tie.
    np.testing.assert_allclose(_outcome("final_state")[0], [0, 0.5, 0.5, 0])
    # Crossed with the labels shown: p({TILT, REST}) = 1/4 -> tilted, p({REST}) = 3/4 -> slid.
    np.testing.assert_allclose(_outcome("label_set")[0], [0, 0.75, 0.25, 0])
    # A one-step push (then padding): the belief after its last step is read. {TILT} alone ends
    # no training push, so it has no outcome row and its quarter drops out.
    np.testing.assert_allclose(_outcome("label_set", [(0, -1)])[0], [0, 1, 0, 0])
    with pytest.raises(ValueError, match="readout 'labels'"):
        _outcome("labels")
    assert READOUTS == ("final_state", "label_set")


def test_label_sets_are_the_subsets_of_the_training_sets_and_one_other():
    sets = LabelSets.of((np.array([2, 2, 4]), np.array([1])), N_OUT)
    assert sets.masks == (0, 1 << 1, 1 << 2, 1 << 4, (1 << 2) | (1 << 4))
    assert sets.n == 6
    # whole sequences: {2, 4}, {} (no steps), {4} (a subset, whatever the order), and {1, 2},
    # which no training push ends within
    seqs = (np.array([4, 2]), np.array([], np.int64), np.array([4]), np.array([2, 1]))
    np.testing.assert_array_equal(sets.final(seqs), [4, 0, 3, 5])
    # the order labels come in does not matter: 4 then 2 reaches {2, 4} as 2 then 4 does
    table = _table([(0, 0, 4, 0, 1), (0, 1, 2, 0, 1)])
    crossed = sets.crossed(table)
    b0 = sets.start(np.ones((1, 1)))
    for x in ([0, 1], [1, 0]):
        _, st, _ = cx.forward(crossed, b0, np.array([x]), n_outputs=N_OUT)
        np.testing.assert_array_equal(st[0, -1], np.eye(sets.n)[4])
    with pytest.raises(ValueError, match="at most 62 labels"):
        LabelSets.of((np.array([0]),), 63)
    with pytest.raises(ValueError, match="shows 13 labels"):
        LabelSets.of((np.arange(13),), 20)


def test_crossed_table_sums_back_to_the_method():
    # A random 3-state table: the crossed pass, summed over the monitor, is the method's own.
    rng = np.random.default_rng(0)
    rows = {
        (q, x, y, nq): int(rng.integers(1, 5))
        for q in range(3)
        for x in range(2)
        for y, nq in rng.integers(0, 3, size=(3, 2)).tolist()
    }
    table = _table([(*k, c) for k, c in rows.items()])
    outputs = tuple(rng.integers(0, 3, size=n) for n in (2, 4, 3))
    sets = LabelSets.of(outputs, 3)
    crossed = sets.crossed(table)
    assert len(crossed) == len(table) * sets.n
    b0 = rng.dirichlet(np.ones(3), size=4)
    x = rng.integers(0, 2, size=(4, 5))
    x[1, 3:] = -1
    out, st, mass = cx.forward(table, b0, x, n_outputs=3)
    out_c, st_c, mass_c = cx.forward(crossed, sets.start(b0), x, n_outputs=3)
    np.testing.assert_allclose(out_c, out, atol=1e-12)
    np.testing.assert_allclose(mass_c, mass, atol=1e-12)
    np.testing.assert_allclose(st_c.reshape(4, 5, 3, sets.n).sum(axis=3), st, atol=1e-12)
    np.testing.assert_allclose(final_belief(crossed, sets.start(b0), x, 3), st_c[:, -1])
    # the training pushes' own sets: a point on (final state, its whole label set)
    joint = sets.joint(np.eye(3)[[0, 2, 1]], outputs).reshape(3, 3, sets.n)
    np.testing.assert_array_equal(joint.sum(axis=(1, 2)), 1.0)
    np.testing.assert_array_equal(np.argmax(joint.sum(axis=1), axis=1), sets.final(outputs))
