"""cx.forward, the one forward kernel, in every mode; cx.Transitions, the one sparse type."""

import numpy as np
import pytest
from support.machines import HandMachine, slow_predict

import cryssmex_jax as cx

# q0 -x0-> (y0, q0) 1/4 | (y1, q1) 3/4 ; q1 -x0-> (y2, q1) 2/2 ; q0 -x1-> (y0, q0) ; q1 has no x1.
ROWS = [(0, 0, 0, 0, 1), (0, 0, 1, 1, 3), (1, 0, 2, 1, 2), (0, 1, 0, 0, 1)]
VECS = {0: [[0.0]], 1: [[4.0]]}


def _random_machine(seed=5, n_states=5, n_inputs=6, n_out=4):
    rng = np.random.default_rng(seed)
    rows = [
        (q, int(x), int(rng.integers(n_out)), int(rng.integers(n_states)), int(rng.integers(1, 5)))
        for q in range(n_states)
        for x in rng.choice(n_inputs, size=4, replace=False)
        for _ in range(int(rng.integers(1, 4)))
    ]
    vecs = {q: rng.normal(size=(1, 2)) for q in range(n_states)}
    return HandMachine(rows, vecs, n_outputs=n_out, n_inputs=n_inputs), rng


def test_transitions_keep_counts_and_give_probabilities():
    t = cx.Transitions.from_rows(
        [1, 0, 0, 0], [0, 0, 0, 0], [2, 1, 0, 1], [1, 1, 0, 1], [2, 1, 1, 2]
    )
    # duplicates (0, 0, 1, 1) summed, rows sorted by (q, x, y, next_q)
    np.testing.assert_array_equal(t.q, [0, 0, 1])
    np.testing.assert_array_equal(t.count, [1, 3, 2])
    assert t.count.dtype == np.int64
    np.testing.assert_allclose(t.prob, [0.25, 0.75, 1.0])
    np.testing.assert_array_equal(t.pair_total, [4, 2])
    with pytest.raises(ValueError, match="sorted"):
        cx.Transitions(q=[1, 0], x=[0, 0], y=[0, 0], next_q=[0, 0], count=[1, 1])
    with pytest.raises(ValueError, match="count"):
        cx.Transitions(q=[0], x=[0], y=[0], next_q=[0], count=[0])
    p = cx.Transitions.from_rows([0, 0], [0, 0], [0, 1], [0, 0], [0.3, 0.7])  # probabilities
    assert p.count.dtype == np.float64
    np.testing.assert_allclose(p.prob, [0.3, 0.7])


def test_one_step_mode_is_counts_over_pair_totals():
    """observed_states at every step: p(y_t | q_t, x_t) = n(q, x, y) / n(q, x) from the counts."""
    m = HandMachine(ROWS, VECS, n_outputs=3)
    qs = np.array([[0, 1, 1, 0]])
    xs = np.array([[0, 0, 1, 1]])
    out_p, st_p, mass = cx.forward(
        m.transitions, np.zeros((1, 2)), xs, n_outputs=3, observed_states=qs
    )
    np.testing.assert_allclose(out_p[0, 0], [0.25, 0.75, 0.0])
    np.testing.assert_allclose(out_p[0, 1], [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(out_p[0, 2], 0.0)  # (q1, x1) never observed: no mass
    np.testing.assert_allclose(out_p[0, 3], [1.0, 0.0, 0.0])  # the reset brings the mass back
    np.testing.assert_allclose(mass[0], [1.0, 1.0, 0.0, 1.0])
    np.testing.assert_allclose(st_p[0, 0], [0.25, 0.75])


def test_forecast_equals_open_loop_from_the_last_observed_state():
    m, rng = _random_machine()
    n, t, k = 30, 10, 4
    xs = rng.integers(0, m.n_inputs, size=(n, t))
    q_obs = rng.integers(0, m.n_states, size=n)
    qs = np.full((n, t), -1)
    qs[:, k] = q_obs  # observed once at step k, open loop from there on
    b0 = np.full((n, m.n_states), 1.0 / m.n_states)
    out_f, st_f, mass_f = cx.forward(
        m.transitions, b0, xs, n_outputs=m.n_outputs, observed_states=qs
    )
    point = np.zeros((n, m.n_states))
    point[np.arange(n), q_obs] = 1.0
    out_o, st_o, mass_o = cx.forward(m.transitions, point, xs[:, k:], n_outputs=m.n_outputs)
    np.testing.assert_array_equal(out_f[:, k:], out_o)
    np.testing.assert_array_equal(st_f[:, k:], st_o)
    np.testing.assert_array_equal(mass_f[:, k:], mass_o)


def test_unobserved_outputs_and_states_are_the_open_loop():
    m, rng = _random_machine(seed=7)
    n, t = 20, 8
    xs = rng.integers(-1, m.n_inputs + 1, size=(n, t))  # padding and an unseen symbol included
    b0 = np.zeros((n, m.n_states))
    b0[:, 0] = 1.0
    plain = cx.forward(m.transitions, b0, xs, n_outputs=m.n_outputs)
    none = np.full((n, t), -1)
    both = cx.forward(
        m.transitions, b0, xs, n_outputs=m.n_outputs, outputs=none, observed_states=none
    )
    for a, b in zip(plain, both, strict=True):
        np.testing.assert_array_equal(a, b)


def test_batch_equals_one_by_one_bit_for_bit_and_matches_the_slow_reference():
    m, rng = _random_machine(seed=11)
    n, t = 25, 9
    xs = rng.integers(0, m.n_inputs, size=(n, t))
    starts = rng.normal(size=(n, 2))
    q0 = m.quantize(starts)
    b0 = np.zeros((n, m.n_states))
    b0[np.arange(n), q0] = 1.0
    ys = rng.integers(-1, m.n_outputs, size=(n, t))
    for kw in ({}, {"outputs": ys}):
        batch = cx.forward(m.transitions, b0, xs, n_outputs=m.n_outputs, **kw)
        for i in range(n):
            one = cx.forward(
                m.transitions,
                b0[i : i + 1],
                xs[i : i + 1],
                n_outputs=m.n_outputs,
                **{k: v[i : i + 1] for k, v in kw.items()},
            )
            for a, b in zip(batch, one, strict=True):
                np.testing.assert_array_equal(a[i], b[0])
    out_p, st_p, mass = cx.forward(m.transitions, b0, xs, n_outputs=m.n_outputs)
    for i in range(n):
        ref_out, ref_st, ref_mass = slow_predict(m, starts[i], xs[i])
        np.testing.assert_allclose(out_p[i], ref_out, atol=1e-12)
        np.testing.assert_allclose(st_p[i], ref_st, atol=1e-12)
        np.testing.assert_allclose(mass[i], ref_mass, atol=1e-12)


def test_bad_arguments_name_the_argument():
    m = HandMachine(ROWS, VECS, n_outputs=3)
    b0 = np.array([[1.0, 0.0]])
    with pytest.raises(ValueError, match="inputs"):
        cx.forward(m.transitions, b0, np.zeros((2, 3), int), n_outputs=3)
    with pytest.raises(ValueError, match="observed_states"):
        cx.forward(
            m.transitions,
            b0,
            np.zeros((1, 3), int),
            n_outputs=3,
            observed_states=np.full((1, 3), 2),
        )
    with pytest.raises(ValueError, match="outputs"):
        cx.forward(
            m.transitions, b0, np.zeros((1, 3), int), n_outputs=3, outputs=np.zeros((1, 2), int)
        )
    with pytest.raises(ValueError, match="n_outputs"):
        cx.forward(m.transitions, b0, np.zeros((1, 3), int), n_outputs=2)
    with pytest.raises(ValueError, match=r"init_belief rows must sum to <= 1.*row 0 sums to 2"):
        cx.forward(m.transitions, np.array([[1.0, 1.0]]), np.zeros((1, 3), int), n_outputs=3)
    with pytest.raises(cx.InputError, match=r"input symbol -5 at \[0, 1\] is below -1"):
        cx.forward(m.transitions, b0, np.array([[0, -5, 0]]), n_outputs=3)


def test_a_uint64_symbol_beyond_int64_is_unseen_not_padding():
    """Cast to int64, 2**63 would read as a negative code; it is a symbol the table lacks: the
    step has no mass (padding would have carried the belief and its mass)."""
    m = HandMachine(ROWS, VECS, n_outputs=3)
    b0 = np.array([[1.0, 0.0]])
    xs = np.array([[0, 2**63, 0]], dtype=np.uint64)
    _, _, mass = cx.forward(m.transitions, b0, xs, n_outputs=3)
    assert mass[0, 0] == 1.0 and mass[0, 1] == 0.0 and mass[0, 2] == 0.0
    _, _, padded = cx.forward(m.transitions, b0, np.array([[0, -1, 0]]), n_outputs=3)
    assert padded[0, 1] == 1.0
