"""Equivalent states: support-based greatest-fixpoint compatibility, one greedy grouping, refinement.

docs/cryssmex.md §4 ("Equivalence"), after Jacobsson 2006 §3.4:

1. **Compatibility** ``C`` (greatest fixpoint): start with all pairs compatible;
   remove ``(a, b)`` when, for some input ``x`` observed at both, a transition
   ``(a, x, y, q1)`` has no transition ``(b, x, y, q2)`` with ``C[q1, q2]``, or
   the other way round. This compares output *supports* (a missing ``y`` is a
   conflict) and is recursive on successor sets; inputs observed at only one
   state are don't-cares. Repeat until stable.
2. **Group once**: states in order of decreasing ``n(q)`` (best observed first,
   ties by lower id) join the first block all of whose members they are
   compatible with, else open a new block.
3. **Refine** on (output, next block): with ``C`` replaced by "same block",
   the same test says whether two members agree; each block is regrouped
   greedily (same order) on agreement; repeat until the number of blocks stops
   changing (blocks only split, so this terminates).

Everything is an array program over the sparse list of distinct transitions
(capacity ``mcap``) and ``[qcap, qcap]`` tables. A (row, state b) cell carries a
constraint where b observes the row's input. With the symbol bounds (the extractor's
path) most cells conflict whatever ``C`` is (b lacks the row's output, or a hard
conflict): those pairs come from matmuls of [qcap, input] and [qcap, (input,
output)] tables, and only the cells of the remaining pairs are listed in each fixpoint
round (``_table_conflicts``). Why: on large machines the remaining pairs are ~1 % of the
pairs (docs/design/capacities.md). Without the bounds every (row, state) cell is visited (``_cell_conflicts``, the
reference); the conflicts, hence ``C`` in every round and the blocks, are the same.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cryssmex_jax._histogram import changed_at
from cryssmex_jax._quantizer import compact, prefix_sum

# Cells per step of the capped path's conflict loop (a call costs ceil(cells / chunk) steps).
LIVE_CHUNK = 2**14


def _dense_rank(valid, *keys):
    """int32 [M]: rank of each row's key tuple among the valid rows (lexicographic)."""
    m = keys[0].shape[0]
    big = jnp.iinfo(jnp.int32).max
    ks = tuple(jnp.where(valid, k, big) for k in keys)
    idx = jnp.arange(m, dtype=jnp.int32)
    *sk, perm = jax.lax.sort((*ks, idx), num_keys=len(ks) + 1)
    r_sorted = prefix_sum(changed_at(*sk).astype(jnp.int32)) - 1
    return jnp.zeros(m, jnp.int32).at[perm].set(r_sorted), r_sorted[-1] + 1


def _greedy(compat, order, n_states):
    """Greedy blocks: each state (in ``order``) joins the first block it is compatible with in full."""
    qcap = compat.shape[0]
    ar = jnp.arange(qcap, dtype=jnp.int32)

    def body(i, carry):
        blk, nb = carry
        s = order[i]
        member = blk >= 0
        conflict = (member & ~compat[s]).astype(jnp.int32)
        bad = jax.ops.segment_max(conflict, jnp.where(member, blk, qcap), num_segments=qcap) > 0
        ok = (ar < nb) & ~bad
        has = jnp.any(ok)
        b = jnp.where(has, jnp.argmax(ok).astype(jnp.int32), nb)
        live = i < n_states
        blk = jnp.where(live & (ar == s), b, blk)
        nb = jnp.where(live & ~has, nb + 1, nb)
        return blk, nb

    blk0 = jnp.full(qcap, -1, jnp.int32)
    return jax.lax.fori_loop(0, qcap, body, (blk0, jnp.asarray(0, jnp.int32)))


def _row_ranges(t_valid, t_q, rank, stride: int, qcap: int):
    """Row ranges of every (state b, key rank r) as two [qcap * stride] tables (first row, end).

    Rows are sorted by (q, key), so the rows of one (q, r) are contiguous: a scatter-min of the
    row index and a count give the range; a missing (b, r) gets the empty range [0, 0).
    """
    mcap = t_q.shape[0]
    size = qcap * stride
    slot = jnp.where(t_valid, t_q * stride + rank, size)  # padding rows: dropped
    idx = jnp.arange(mcap, dtype=jnp.int32)
    first = jnp.full(size, mcap, jnp.int32).at[slot].min(idx, mode="drop")
    n = jnp.zeros(size, jnp.int32).at[slot].add(1, mode="drop")
    lo = jnp.where(n > 0, first, 0)
    return lo, lo + n


def _meets(u, w):
    """bool [qcap, qcap]: rows a of ``u`` and b of ``w`` (bool [qcap, k]) share a true column.
    A float32 matmul (sums of 0/1 below 2^24: exact)."""
    prod = jnp.dot(
        u.astype(jnp.float32), w.astype(jnp.float32).T, precision=jax.lax.Precision.HIGHEST
    )
    return prod > 0


def _table_conflicts(
    t_valid, t_q, t_y, xr, xyr, succ, n_states, qcap: int, xc: int, xyc: int, mode
):
    """``conflicts(c)`` (bool [qcap, qcap], both ways round) of the capped path, from tables,
    and the number of observed (row, state) cells int32 [].

    A cell (row of a, state b observing the row's input) is violated either for every ``c``
    (fixed: b has no row with the row's (x, y), or a hard conflict) or by ``c`` (no successor of
    b's (x, y) rows compatible with the row's). The fixed pairs are matmuls of
    [qcap, inputs] and [qcap, (input, output)] tables; only the cells of the other pairs
    (``ok``) are listed, afresh in each call (``LIVE_CHUNK`` at a time: a's rows x a's ok
    partners, row-major). Why: on large machines the ok pairs are ~0.1-1 % of the pairs
    (docs/design/capacities.md); the conflicts are the same.
    """
    mcap = t_q.shape[0]
    ar = jnp.arange(qcap, dtype=jnp.int32)
    lo_qx_t, hi_qx_t = _row_ranges(t_valid, t_q, xr, xc, qcap)
    lo_t, hi_t = _row_ranges(t_valid, t_q, xyr, xyc, qcap)
    obs = (hi_qx_t > lo_qx_t).reshape(qcap, xc)  # state has a row with input x
    n_cells = jnp.sum(jnp.where(t_valid, jnp.sum(obs.astype(jnp.int32), axis=0)[xr], 0))
    has = (hi_t > lo_t).reshape(qcap, xyc)  # state has a row with (x, y)
    obs_b = obs & (ar < n_states)[:, None]  # as the cell's state b (b < n_states)
    x_of = jnp.zeros(xyc, jnp.int32).at[jnp.where(t_valid, xyr, xyc)].set(xr, mode="drop")
    fixed = _meets(has, obs_b[:, x_of] & ~has)  # a has (x, y), b observes x but lacks (x, y)
    if mode != "support":
        if mode == "deterministic":
            nd = (hi_qx_t - lo_qx_t) > 1  # (q, x) has several rows
        else:
            first = t_y[jnp.clip(lo_qx_t, 0, mcap - 1)]
            nd = first != t_y[jnp.clip(hi_qx_t - 1, 0, mcap - 1)]  # rows sorted by y in (q, x)
        nd = nd.reshape(qcap, xc) & obs
        # x observed by both, nondeterministic at either (the second term is the first's
        # transpose except for a state >= n_states with rows: kept, the cells' rule exactly).
        hard = _meets(nd, obs_b) | _meets(obs, nd & obs_b)
        fixed = fixed | (hard & (ar[:, None] != ar[None, :]))
    fixed = fixed | fixed.T
    ok = ~fixed & (ar < n_states)[None, :]  # pairs whose cells depend on c
    r_lo, r_hi = _row_ranges(t_valid, t_q, jnp.zeros_like(t_q), 1, qcap)  # each state's rows
    deg = jnp.sum(ok.astype(jnp.int32), axis=1)
    p_start = prefix_sum(deg) - deg
    partner = compact(ok.reshape(-1), qcap * qcap, 0) % qcap  # a-major
    n_c = (r_hi - r_lo) * deg  # a's cells: its rows x its ok partners
    c_end = prefix_sum(n_c)
    c_start, total = c_end - n_c, c_end[-1]
    chunk = LIVE_CHUNK

    def conflicts(c):
        def body(carry):
            k0, v = carry
            k = k0 + jnp.arange(chunk, dtype=jnp.int32)
            a = jnp.clip(jnp.searchsorted(c_end, k, side="right"), 0, qcap - 1).astype(jnp.int32)
            local = k - c_start[a]
            d = jnp.maximum(deg[a], 1)
            t = jnp.clip(r_lo[a] + local // d, 0, mcap - 1)
            b = partner[jnp.clip(p_start[a] + local % d, 0, qcap * qcap - 1)]
            cell = (k < total) & obs[b, xr[t]]  # b observes the row's input
            at = b * xyc + xyr[t]
            lo, hi, q1 = lo_t[at], hi_t[at], succ[t]

            # e: some row of b with the row's (x, y) has a successor q2 with c[q1, q2]. Most
            # (b, x, y) have one row: the test loops over the chunk's widest range only.
            def any_succ(i, e):
                j = lo + i
                return e | ((j < hi) & c[q1, succ[jnp.clip(j, 0, mcap - 1)]])

            fan = jnp.max(jnp.where(cell, hi - lo, 0))
            e = jax.lax.fori_loop(0, fan, any_succ, jnp.zeros(chunk, bool))
            at = jnp.where(cell & ~e, a * qcap + b, qcap * qcap)
            return k0 + chunk, v.at[at].set(True, mode="drop")

        _, v = jax.lax.while_loop(lambda carry: carry[0] < total, body, (0, fixed.reshape(-1)))
        v = v.reshape(qcap, qcap)
        return v | v.T

    return conflicts, n_cells


def _cell_conflicts(t_q, t_y, t_valid, xr, xyr, n_x, n_xy, succ, n_states, qcap: int, mode):
    """``conflicts(c)`` of the uncapped path: every (row, state) cell, row-major, b's rows
    found by binary searches (the test reference of ``_table_conflicts``)."""
    mcap = t_q.shape[0]
    ar = jnp.arange(qcap, dtype=jnp.int32)
    big = jnp.iinfo(jnp.int32).max
    key_qx = jnp.where(t_valid, t_q * n_x + xr, big)  # nondecreasing in (q, x, y, q') order
    c_row = jnp.repeat(jnp.arange(mcap, dtype=jnp.int32), qcap)  # [mcap * qcap]
    c_b = jnp.tile(ar, mcap)
    key_qxy = jnp.where(t_valid, t_q * n_xy + xyr, big)
    probe_qx = c_b * n_x + xr[c_row]  # (b, x of row)
    pos = jnp.searchsorted(key_qx, probe_qx)
    obs = key_qx[jnp.clip(pos, 0, mcap - 1)] == probe_qx  # b observes the row's input
    probe_qxy = c_b * n_xy + xyr[c_row]
    lo = jnp.searchsorted(key_qxy, probe_qxy, side="left")  # b's rows with the same (x, y)
    hi = jnp.searchsorted(key_qxy, probe_qxy, side="right")
    lo_qx = jnp.searchsorted(key_qx, probe_qx, side="left")
    hi_qx = jnp.searchsorted(key_qx, probe_qx, side="right")
    c_a = t_q[c_row]  # the row's own state
    active = t_valid[c_row] & obs & (c_b < n_states)
    if mode != "support":
        # A (q, x) that is nondeterministic at either state (in its output for mode "output",
        # in (y, q') for mode "deterministic") is a conflict: the split that made it is kept
        # until the pair is resolved (see ExtractConfig.merge). Where b does not observe the
        # row's input the ranges differ between the two lookups, but ``active`` masks them.
        row_lo = jnp.searchsorted(key_qx, key_qx, side="left")
        row_hi = jnp.searchsorted(key_qx, key_qx, side="right")
        if mode == "deterministic":
            nd_b = (hi_qx - lo_qx) > 1  # per cell: (b, x of row) has several rows
            nd_row = (row_hi - row_lo) > 1  # [mcap]
        else:
            last = jnp.clip(hi_qx - 1, 0, mcap - 1)
            nd_b = t_y[jnp.clip(lo_qx, 0, mcap - 1)] != t_y[last]  # rows sorted by y in (q, x)
            nd_row = t_y[jnp.clip(row_lo, 0, mcap - 1)] != t_y[jnp.clip(row_hi - 1, 0, mcap - 1)]
        hard = active & (nd_b | nd_row[c_row]) & (c_b != c_a)
    else:
        hard = jnp.zeros_like(active)
    q1 = succ[c_row]
    # Most (b, x, y) have one row: the successor test loops over the widest range only.
    fan = jnp.max(jnp.where(active, hi - lo, 0))
    pair_cell = jnp.where(active, c_a * qcap + c_b, qcap * qcap)  # violations land on (a, b)

    def conflicts(c):
        # e: some row of b with the row's (x, y) has a successor q2 with c[q1, q2].
        def any_succ(k, e):
            j = lo + k
            return e | ((j < hi) & c[q1, succ[jnp.clip(j, 0, mcap - 1)]])

        e = jax.lax.fori_loop(0, fan, any_succ, jnp.zeros_like(active))
        viol = (active & ~e) | hard
        at = jnp.where(viol, pair_cell, qcap * qcap)
        v = jnp.zeros(qcap * qcap, bool).at[at].set(True, mode="drop").reshape(qcap, qcap)
        return v | v.T

    return conflicts


def equivalence_blocks(
    t_q,
    t_x,
    t_y,
    t_next,
    t_valid,
    n_q,
    n_states,
    qcap: int,
    mode: str = "output",
    x_cap: int | None = None,
    xy_cap: int | None = None,
    cell_cap: int | None = None,
):
    """Blocks of equivalent states (module docstring).

    ``t_*`` int32 [mcap]: distinct transitions sorted by (q, x, y, q'), valid rows
    first (``t_valid``); ``n_q`` int32 [>= qcap] events leaving each state.
    ``x_cap`` / ``xy_cap`` (static, optional): bounds on the distinct inputs / (input, output)
    pairs among the rows; given, the rows of every (state, input) and (state, input, output)
    are looked up in [qcap * cap] tables instead of binary searches, and the conflicts come
    from ``_table_conflicts`` (module docstring); ``cell_cap`` (static, default
    ``qcap * mcap``) bounds the observed (row, state b) cells, b < n_states observing the
    row's input (the extractor sizes it from ``Analysis.n_equiv_cells``): with more,
    ``n_blocks`` is -1. Without the bounds every (row, state) cell is visited, rows found by
    binary searches (the test reference of the lookups). Same blocks either way.
    Returns ``block`` int32 [qcap] (-1 for no state), ``survivor`` int32 [qcap]
    (the best-observed member of each block), ``n_blocks`` int32 [] (-1: cell list too short).
    """
    mcap = t_q.shape[0]
    ar = jnp.arange(qcap, dtype=jnp.int32)
    xr, n_x = _dense_rank(t_valid, t_x)
    xyr, n_xy = _dense_rank(t_valid, t_x, t_y)
    succ = jnp.where(t_valid, t_next, 0)
    if x_cap is not None and xy_cap is not None:
        xc, xyc = min(x_cap, mcap), min(xy_cap, mcap)  # dense ranks are < both bounds
        conflicts, n_cells = _table_conflicts(
            t_valid, t_q, t_y, xr, xyr, succ, n_states, qcap, xc, xyc, mode
        )
        overflow = n_cells > (qcap * mcap if cell_cap is None else min(cell_cap, qcap * mcap))
    else:
        conflicts = _cell_conflicts(
            t_q, t_y, t_valid, xr, xyr, n_x, n_xy, succ, n_states, qcap, mode
        )
        overflow = jnp.asarray(False)

    def fix_cond(carry):
        return carry[1]

    def fix_body(carry):
        c, _ = carry
        c2 = c & ~conflicts(c)
        return c2, jnp.any(c2 != c)

    compat, _ = jax.lax.while_loop(
        fix_cond, fix_body, (jnp.ones((qcap, qcap), bool), jnp.asarray(True))
    )

    k = min(qcap, n_q.shape[0])
    nq = jnp.zeros(qcap, jnp.int32).at[:k].set(n_q[:k])
    nq = jnp.where(ar < n_states, nq, -1)
    _, order = jax.lax.sort((-nq, ar), num_keys=2)
    blk, nb = _greedy(compat, order, n_states)

    def ref_cond(carry):
        return carry[2]

    def ref_body(carry):
        blk, nb, _ = carry
        same = (blk[:, None] == blk[None, :]) & (blk >= 0)[:, None]
        agree = same & ~conflicts(same)
        blk2, nb2 = _greedy(agree, order, n_states)
        return blk2, nb2, nb2 != nb

    blk, nb, _ = jax.lax.while_loop(ref_cond, ref_body, (blk, nb, jnp.asarray(True)))
    pos_in_order = jnp.zeros(qcap, jnp.int32).at[order].set(ar)
    first = jax.ops.segment_min(pos_in_order, jnp.where(blk >= 0, blk, qcap), num_segments=qcap)
    survivor = jnp.where(ar < nb, order[jnp.clip(first, 0, qcap - 1)], -1)
    return blk, survivor, jnp.where(overflow, -1, nb)
