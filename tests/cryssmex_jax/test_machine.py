"""The extracted Machine: transition/predict/quantize semantics, JSON round trip, dot output,
stochastic data, and the JAX contract (compile counting)."""

import json

import numpy as np
import pytest
from _cx_util import assert_matches_reference, make_case, stochastic_sequences

import cryssmex_jax as cx


@pytest.fixture(scope="module")
def case():
    gt, events, _rng = make_case(6, 2)
    return gt, events, cx.extract(events)


def test_json_round_trip_is_lossless(case):
    _, events, result = case
    m = result.machine
    text = m.to_json()
    m2 = cx.Machine.from_json(text)
    assert m2.to_json() == text
    assert (m2.n_states, m2.n_inputs, m2.n_outputs) == (m.n_states, m.n_inputs, m.n_outputs)
    np.testing.assert_array_equal(m2.quantize(events.state), m.quantize(events.state))
    for q in range(m.n_states):
        np.testing.assert_array_equal(m2.model_vectors(q), m.model_vectors(q))
    for f in ("q", "x", "y", "next_q", "count"):
        np.testing.assert_array_equal(getattr(m2.transitions, f), getattr(m.transitions, f))
    with pytest.raises(ValueError, match="format"):
        cx.Machine.from_json(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="not JSON"):
        cx.Machine.from_json("{")


def test_transition_probabilities_are_counts_over_n(case):
    _, events, result = case
    m = result.machine
    q = m.quantize(events.state)
    qn = m.quantize(events.next_state)
    for qq, x in {(int(a), int(b)) for a, b in zip(q[:50], events.input[:50], strict=True)}:
        sel = (q == qq) & (events.input == x)
        want = np.zeros((m.n_outputs, m.n_states))
        np.add.at(want, (events.output[sel], qn[sel]), 1.0 / sel.sum())
        np.testing.assert_allclose(m.transition(qq, x), want)
    # An unobserved pair carries no mass (substochastic, docs/cryssmex.md §2).
    assert m.transition(0, m.n_inputs + 7).sum() == 0.0
    with pytest.raises(ValueError, match="out of range"):
        m.transition(m.n_states, 0)


def test_predicted_outputs_report_missing_mass(case):
    _gt, events, result = case
    m = result.machine
    s0 = events.state[0]
    xs = np.array([0, m.n_inputs + 3, 0])
    pred = cx.predict(m, s0, xs, unseen="no_mass").output_probs[0]
    assert pred.shape == (3, m.n_outputs)
    assert pred[0].sum() == pytest.approx(1.0)
    assert np.all(pred[1:] == 0.0)  # unobserved input: no invented prediction


def test_model_vectors_lie_in_their_state(case):
    _, _, result = case
    m = result.machine
    for q in range(m.n_states):
        mv = m.model_vectors(q)
        assert mv.shape[0] >= 1 and mv.shape[1] == 2
        np.testing.assert_array_equal(m.quantize(mv), np.full(len(mv), q))


def test_dot_output(case):
    _, _, result = case
    m = result.machine
    mealy = m.to_dot("mealy")
    assert mealy.startswith("digraph mealy {") and mealy.rstrip().endswith("}")
    for q in range(m.n_states):
        assert f'q{q} [label="q{q}"]' in mealy
    t = m.transitions
    assert f'q{t.q[0]} -> q{t.next_q[0]} [label="x{t.x[0]} / y{t.y[0]} (1)"]' in mealy
    assert mealy.count("->") == len(t)
    moore = m.to_dot("moore")
    assert moore.startswith("digraph moore {") and "\\ny" in moore
    with pytest.raises(ValueError, match="kind='graph'"):
        m.to_dot("graph")


@pytest.mark.slow
def test_stochastic_data_stops_with_reason_and_probabilities():
    """4-state automaton, state 0 branches with p = 0.3 (identical vectors: cannot be split)."""
    p = 0.3
    rng = np.random.default_rng(7)
    states, inputs, outputs = stochastic_sequences(rng, 60, 20, p=p)
    events = cx.Events.from_sequences(states, inputs, outputs)
    cfg = cx.ExtractConfig()
    result = cx.extract(events, cfg)
    assert not result.converged
    assert result.stop_reason == "no split possible"
    assert_matches_reference(events, cfg, result)
    m = result.machine
    assert m.n_states == 4 and not m.is_deterministic
    q0 = int(m.quantize(np.zeros((1, 2), np.float32))[0])
    q1, q2 = (int(v) for v in m.quantize(np.array([[1, 0], [0, 1]], np.float32)))
    probs = m.transition(q0, 0)
    n0 = int(np.sum(m.quantize(events.state) == q0))
    sd = np.sqrt(p * (1 - p) / n0)
    assert abs(probs[1, q1] - p) < 4 * sd
    assert abs(probs[0, q2] - (1 - p)) < 4 * sd
    assert probs.sum() == pytest.approx(1.0)


def test_compiles_are_shared_and_logarithmic():
    """A second extraction with another event count in the same bucket (a fold,
    seed or active-learning round of the same experiment) compiles nothing; the first compiles
    each unit at most once per capacity doubling."""
    from cryssmex_jax._extract import bucket, compiled_functions

    fns = compiled_functions()
    _, events, _ = make_case(9, 7, n_sequences=31)  # D = 7: shapes no other test uses
    before = {k: f._cache_size() for k, f in fns.items()}
    result = cx.extract(events)
    mid = {k: f._cache_size() for k, f in fns.items()}
    doublings = int(np.log2(result.machine.capacity // cx.ExtractConfig().initial_capacity)) + 1
    new = {k: mid[k] - before[k] for k in fns}
    assert new["count"] >= 1  # new bucket: count compiles
    for k in fns:
        assert new[k] <= 2 * doublings, (k, new, doublings)
    n = 740  # 775 events -> 740: both padded to 1024
    assert bucket(n) == bucket(events.n_events) and n != events.n_events
    fewer = cx.Events(events.state[:n], events.input[:n], events.output[:n], events.next_state[:n])
    r2 = cx.extract(fewer)
    assert r2.machine.capacity == result.machine.capacity  # same capacities reached ...
    assert {k: f._cache_size() for k, f in fns.items()} == mid  # ... and no new compile


def test_sparse_input_codes_give_the_same_machine(case):
    """Input codes up to 10^5 (few used): same states and counts as dense codes."""
    _, events, result = case
    codes = np.array([17, 99_991, 5, 40_000, 123, 77_777], np.int32)
    sparse = cx.Events(events.state, codes[events.input], events.output, events.next_state)
    r2 = cx.extract(sparse)
    m, m2 = result.machine, r2.machine
    assert m2.n_inputs == 99_992 and m2.n_states == m.n_states
    assert [h.n_states for h in r2.history] == [h.n_states for h in result.history]
    np.testing.assert_array_equal(m2.quantize(events.state), m.quantize(events.state))
    t, t2 = m.transitions, m2.transitions
    rows = sorted(zip(t.q, codes[t.x], t.y, t.next_q, t.count, strict=True))
    rows2 = list(zip(t2.q, t2.x, t2.y, t2.next_q, t2.count, strict=True))
    assert rows == rows2
    q, x = int(t.q[0]), int(t.x[0])
    np.testing.assert_array_equal(m2.transition(q, int(codes[x])), m.transition(q, x))


def test_equivalence_row_tables_equal_the_binary_search():
    """The extractor's table lookup of each (state, input[, output])'s rows (``x_cap`` /
    ``xy_cap`` given) gives the blocks of the binary-search path, on a machine with twin states
    (which must merge), sparse input codes, partial observation and a few extra
    nondeterministic rows (which must keep some states apart); and so does the list of only the
    observed (row, state) cells (``cell_cap`` = their number), which the extractor uses. Mode "output" only: it reads
    every looked-up range (observed?, (x, y) rows, (x) rows' first and last output); the three
    modes agreed on the full grid's analysis (|Q| = 185) and here."""
    mode = "output"
    import jax
    import jax.numpy as jnp

    from cryssmex_jax._equivalence import equivalence_blocks

    rng = np.random.default_rng(7)
    n_true, n_states, qcap, mcap = 6, 12, 16, 128
    codes = np.array([3, 7, 11, 20, 40])  # sparse input codes (ranks are not the values)
    delta = rng.integers(0, n_true, (n_true, len(codes)))
    lam = rng.integers(0, 3, (n_true, len(codes)))
    rows = set()
    for q in range(n_states):  # states q and q + 6 are twins of true state q % 6
        for j in rng.choice(len(codes), 4, replace=False):  # each state observes 4 inputs
            t = q % n_true
            rows.add((q, codes[j], lam[t, j], delta[t, j] + n_true * rng.integers(0, 2)))
    for _ in range(2):  # nondeterministic extras
        q, j = rng.integers(0, n_states), rng.integers(0, len(codes))
        rows.add((q, codes[j], rng.integers(0, 3), rng.integers(0, n_states)))
    t = np.array(sorted(rows), np.int32)
    pad = mcap - len(t)
    cols = [jnp.asarray(np.concatenate([t[:, i], np.full(pad, 0, np.int32)])) for i in range(4)]
    valid = jnp.asarray(np.arange(mcap) < len(t))
    n_q = jnp.asarray(rng.integers(1, 100, qcap).astype(np.int32))
    args = (*cols, valid, n_q, jnp.asarray(n_states, jnp.int32), qcap, mode)
    # Jitted: one compile per path is cheaper than op-by-op dispatch of the loops.
    static = ("qcap", "mode", "x_cap", "xy_cap")
    static = (*static, "cell_cap")
    search = jax.jit(equivalence_blocks, static_argnames=static)(*args)
    table = jax.jit(equivalence_blocks, static_argnames=static)(*args, x_cap=8, xy_cap=8 * 4)
    # The cell list cut to the observed (row, state) cells, counted here independently.
    obs = {(q, x) for q, x, _, _ in rows}
    n_cells = sum(sum((b, x) in obs for b in range(n_states)) for _, x, _, _ in rows)
    assert n_cells < len(rows) * n_states  # partial observation: the list is shorter
    tight = jax.jit(equivalence_blocks, static_argnames=static)(
        *args, x_cap=8, xy_cap=8 * 4, cell_cap=n_cells
    )
    for a, b, c in zip(search, table, tight, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    assert 1 < int(table[2]) < n_states  # twins merged, not everything merged
    short = jax.jit(equivalence_blocks, static_argnames=static)(
        *args, x_cap=8, xy_cap=8 * 4, cell_cap=n_cells - 1
    )
    assert int(short[2]) == -1  # a cell list too short is reported, never used silently


@pytest.mark.parametrize("mode", ["support", "output", "deterministic"])
def test_equivalence_tables_equal_the_cell_reference(mode, monkeypatch):
    """The capped path's conflicts (fixed pairs from matmuls over the state x input tables,
    the other pairs' cells listed ``LIVE_CHUNK`` at a time) equal the every-cell binary-search
    path's for random compatibilities (dense ones: single cells decide), and so do the blocks,
    in every merge mode, with a chunk much shorter than the cell list (so chunk edges cut
    through states' cells), on copies of states whose successors are again copies, partial
    observation, and nondeterministic pairs shared by copies (the same support: only the
    hard-conflict rule of modes "output" / "deterministic" keeps those copies apart)."""
    import jax
    import jax.numpy as jnp

    from cryssmex_jax import _equivalence as eq

    monkeypatch.setattr(eq, "LIVE_CHUNK", 7)
    rng = np.random.default_rng(11)
    n_true, n_states, qcap, mcap = 5, 15, 16, 256
    codes = np.array([2, 5, 9, 14])
    delta = rng.integers(0, n_true, (n_true, len(codes)))
    lam = rng.integers(0, 2, (n_true, len(codes)))
    rows = set()
    for q in range(n_states):  # q, q + 5, q + 10: copies of true state q % 5
        for j in rng.choice(len(codes), 3, replace=False):
            t = q % n_true
            rows.add((q, codes[j], lam[t, j], delta[t, j] + n_true * rng.integers(0, 3)))
    for pair, other_y in (((1, 6), True), ((3, 8), False)):  # the same extra in both copies
        x = min(
            {x for q, x, _, _ in rows if q == pair[0]} & {x for q, x, _, _ in rows if q == pair[1]}
        )
        j, t = int(np.searchsorted(codes, x)), pair[0] % n_true
        y, nxt = (1 - lam[t, j], delta[t, j]) if other_y else (lam[t, j], delta[t, j] + n_true)
        rows.update((q, x, y, nxt) for q in pair)  # output / next state nondeterministic
    t = np.array(sorted(rows), np.int32)
    pad = mcap - len(t)
    cols = [jnp.asarray(np.concatenate([t[:, i], np.zeros(pad, np.int32)])) for i in range(4)]
    valid = jnp.asarray(np.arange(mcap) < len(t))
    n_q = jnp.asarray(rng.integers(1, 100, qcap).astype(np.int32))
    n = jnp.asarray(n_states, jnp.int32)

    def both(c, t_q, t_x, t_y, t_next, t_valid):
        xr, n_x = eq._dense_rank(t_valid, t_x)
        xyr, n_xy = eq._dense_rank(t_valid, t_x, t_y)
        succ = jnp.where(t_valid, t_next, 0)
        table, _ = eq._table_conflicts(t_valid, t_q, t_y, xr, xyr, succ, n, qcap, 4, 8, mode)
        cell = eq._cell_conflicts(t_q, t_y, t_valid, xr, xyr, n_x, n_xy, succ, n, qcap, mode)
        return table(c), cell(c)

    both = jax.jit(both)
    for density in (*np.linspace(0.3, 0.99, 24), 1.0):
        c = rng.random((qcap, qcap)) < density
        c = jnp.asarray(c & c.T | np.eye(qcap, dtype=bool))
        table, cell = both(c, *cols, valid)
        np.testing.assert_array_equal(np.asarray(table), np.asarray(cell))
    args = (*cols, valid, n_q, n, qcap, mode)
    static = ("qcap", "mode", "x_cap", "xy_cap", "cell_cap")
    search = jax.jit(eq.equivalence_blocks, static_argnames=static)(*args)
    table = jax.jit(eq.equivalence_blocks, static_argnames=static)(*args, x_cap=4, xy_cap=8)
    for a, b in zip(search, table, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert 1 < int(table[2]) < n_states  # copies merged, not everything merged
    if mode == "support":  # the nondeterministic copies 1 and 6 merge only here
        assert int(table[0][1]) == int(table[0][6])
    else:
        assert int(table[0][1]) != int(table[0][6])


def test_count_paths_agree():
    """count's three ways to list the transitions (a dense histogram, one packed-key sort, a
    four-operand sort; chosen by the size of the symbol tables) and a short transition list
    give the same analysis on the real rows, noise rule on and padding rows present."""
    import jax
    import jax.numpy as jnp

    from cryssmex_jax._histogram import count
    from cryssmex_jax._quantizer import LEAF, Quantizer

    rng = np.random.default_rng(3)
    n, n_valid, cap, k = 1024, 1000, 16, 8
    kind = np.zeros(cap, np.int32)
    kind[:k] = LEAF  # eight states; count reads only the leaves
    z = jnp.zeros(cap, jnp.int32)
    quant = Quantizer(jnp.asarray(kind), z, z, jnp.zeros((cap, 2), jnp.float32), z, 8, 0)
    node, next_node = (jnp.asarray(rng.integers(0, k, n).astype(np.int32)) for _ in range(2))
    codes = np.array([4, 9, 30])
    xr, yr = rng.integers(0, 3, n), rng.integers(0, 2, n)
    x, y = jnp.asarray(codes[xr].astype(np.int32)), jnp.asarray(yr.astype(np.int32))

    def ranks(nx, ny):  # value tables padded to nx / ny entries (as Context.build pads)
        xv = np.concatenate([codes, np.full(nx - 3, codes[-1])]).astype(np.int32)
        yv = np.concatenate([[0, 1], np.ones(ny - 2)]).astype(np.int32)
        return tuple(jnp.asarray(a.astype(np.int32)) for a in (xr, yr, xv, yv))

    f = jax.jit(count, static_argnames=("scap", "tcap"))
    # cells cap^2 * nx * ny: 2^15 (dense), 2^21 (> 4N: one sorted key), 2^34 (four operands)
    runs = [
        f(quant, node, next_node, x, y, ranks(*t), 2, n_valid)
        for t in ((8, 4), (1024, 8), (2**16, 2**10))
    ]
    # The transition list of a short capacity (tcap) is the long list's head.
    runs.append(f(quant, node, next_node, x, y, ranks(8, 4), 2, n_valid, tcap=512))
    a = runs[0]
    m, p = int(a.n_trans), int(a.n_pairs)
    assert 1 < p < m < 512 and int(a.n_noise) > 0
    assert int(np.sum(np.asarray(a.t_count))) == n_valid  # every valid event, no padding row
    for b in runs[1:]:
        for name in ("t_q", "t_x", "t_y", "t_next", "t_first", "t_count", "t_noise"):
            np.testing.assert_array_equal(getattr(a, name)[:m], getattr(b, name)[:m], name)
        for name in ("pair_q", "pair_x", "pair_n", "pair_nHY", "pair_nHQ", "pair_ny", "pair_nq"):
            np.testing.assert_array_equal(getattr(a, name)[:p], getattr(b, name)[:p], name)
        for name in ("partition", "n_q", "n_pairs", "n_trans", "n_noise", "n_equiv_cells"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), name)
