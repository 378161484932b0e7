"""Counting the SSM of a quantization: sort flat event keys, segment-sum, entropies (spec §2).

``n(q, x, y, q')`` and ``n(q, x)`` come from one sort of the events (a packed
int32 key where ``|Q|·|X|·|Y|·|Q|`` fits, else ``jax.lax.sort`` over several
key operands), then run-length segment sums; next-state counts from a second
sort of the distinct transitions by (pair, q'), weighted by their counts. Memory is O(n_events);
there is no dense ``|Q|×|X|×|Y|×|Q|`` tensor. Entropies are in nats:
``n·H = Σ_c c·log(n/c)`` over the counts ``c`` of one ``(q, x)`` pair.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from cryssmex_jax._quantizer import (
    Quantizer,
    _compact,
    _cummax,
    _cumsum,
    _dense,
    leaf_states,
    quantize_nodes,
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Analysis:
    """The SSM of one quantization, as flat arrays (``N`` = n_events, ``cap`` = quantizer capacity).

    ==============  =================  =================================================
    node, next_node int32 [N]          leaf node reached by s, s' (the extractor keeps them)
    q, next_q       int32 [N]          Λ(s), Λ(s') per event
    partition       int32 [2N]         (q, next_q) renumbered by first occurrence
    t_q .. t_next   int32 [N]          events sorted by (q, x, y, q')
    t_first         bool [N]           first event of each distinct (q, x, y, q')
    t_count         int32 [N]          n(q, x, y, q') at first positions
    t_noise         bool [N]           first positions whose transition is noise (see below)
    pair_*          [N]                per observed (q, x) pair (index < n_pairs):
                                       q, x, n, n·H_Y, n·H_Q, #outputs, #next states,
                                       #outputs / #next states with >= min_events events
    n_q             int32 [cap]        n(q) = events leaving state q
    scalars         int32              n_states, n_pairs, n_trans, n_nondet, n_noise,
                                       output_phase, n_equiv_cells (cells the equivalence
                                       reads; -1 without ``ranks``)
    ==============  =================  =================================================

    Padding (``n_valid`` < N): rows ``n_valid ..`` of ``node``/``next_node``/``x``/``y`` are
    padding (the extractor pads the event count to a bucket so a new N does not recompile).
    They count nowhere: every count, entropy, pair and transition is that of the first
    ``n_valid`` events, the padded rows sort after them (``t_first`` False), and ``partition``
    is meaningful only on the valid rows of each half.

    Noise rule (``ExtractConfig.min_split_events`` = m, ``min_split_fraction`` = ρ; floor
    f(q, x) = max(m, ρ·n(q, x))): in a pair with several transitions, a transition (y, q') is
    noise when ``n(q, x, y) < f`` or ``n(q, x, ·, q') < f``; a pair is a split candidate only
    with >= 2 outputs (output phase) or >= 2 next states (next-state phase) of >= f events
    each. m = 1, ρ = 0: nothing is noise (the spec's rule).
    """

    node: jax.Array
    next_node: jax.Array
    q: jax.Array
    next_q: jax.Array
    partition: jax.Array
    t_q: jax.Array
    t_x: jax.Array
    t_y: jax.Array
    t_next: jax.Array
    t_first: jax.Array
    t_count: jax.Array
    t_noise: jax.Array
    pair_q: jax.Array
    pair_x: jax.Array
    pair_n: jax.Array
    pair_nHY: jax.Array
    pair_nHQ: jax.Array
    pair_ny: jax.Array
    pair_nq: jax.Array
    pair_ny_sig: jax.Array
    pair_nq_sig: jax.Array
    n_q: jax.Array
    n_states: jax.Array
    n_pairs: jax.Array
    n_trans: jax.Array
    n_nondet: jax.Array
    n_noise: jax.Array
    output_phase: jax.Array
    n_equiv_cells: jax.Array


def _counting_sort(key: jax.Array, valid: jax.Array, n_cells: int) -> jax.Array:
    """``jnp.sort(where(valid, key, big))`` for keys in [0, n_cells), by counting: a histogram,
    its prefix sums, each nonempty cell's key written at its first sorted position and carried
    forward by a running max (keys ascend along the sorted order). Padding rows (big) last."""
    n = key.shape[0]
    big = jnp.iinfo(jnp.int32).max
    hist = jnp.zeros(n_cells, jnp.int32).at[jnp.where(valid, key, n_cells)].add(1, mode="drop")
    end = _cumsum(hist)
    at = jnp.where(hist > 0, end - hist, n)  # first sorted position of each nonempty cell
    cells = jnp.arange(n_cells, dtype=jnp.int32)
    mark = jnp.zeros(n, jnp.int32).at[at].set(cells, mode="drop")
    skey = _cummax(mark)
    return jnp.where(jnp.arange(n, dtype=jnp.int32) < end[-1], skey, big)


def _changed(*keys: jax.Array) -> jax.Array:
    """bool [N]: True where any key differs from the previous element (True at 0)."""
    diff = jnp.zeros(keys[0].shape[0] - 1, bool)
    for k in keys:
        diff = diff | (k[1:] != k[:-1])
    return jnp.concatenate([jnp.ones(1, bool), diff])


def _small(c, pair_n, min_events, min_fraction):
    """bool: a group of ``c`` events in a pair of ``pair_n`` is below the noise floor, i.e.
    c < max(m, ρ·n(q, x)); ρ·n in float32, as the reference computes it, so the two agree."""
    frac = jnp.asarray(min_fraction, jnp.float32)
    return (c < min_events) | (c.astype(jnp.float32) < frac * pair_n.astype(jnp.float32))


def _runs(first_sub, sub_pair, weight, pair_n, min_events, min_fraction):
    """Per pair, from the run starts of a (pair, sub-key) sorted list with weights ``weight``
    (0 on padding rows, which come last): Σ_c c·log(n_pair/c), #sub-keys, #sub-keys above
    the noise floor (:func:`_small`); and c of each element's run."""
    n = first_sub.shape[0]
    sub_id = _cumsum(first_sub.astype(jnp.int32)) - 1
    sub_n = jax.ops.segment_sum(weight, sub_id, num_segments=n)  # [N]
    # Pair of each sub-run, written from its first row only (padding rows write nothing).
    seg_pair = (
        jnp.zeros(n, jnp.int32).at[jnp.where(first_sub, sub_id, n)].set(sub_pair, mode="drop")
    )
    valid = (jnp.arange(n) < sub_id[-1] + 1) & (sub_n > 0)
    c = sub_n.astype(jnp.float32)
    tot = pair_n[seg_pair].astype(jnp.float32)
    term = jnp.where(valid, c * jnp.log(tot / jnp.maximum(c, 1.0)), 0.0)
    seg = jnp.where(valid, seg_pair, n)
    nh = jax.ops.segment_sum(term, seg, num_segments=n)
    count = jax.ops.segment_sum(valid.astype(jnp.int32), seg, num_segments=n)
    big_enough = ~_small(sub_n, pair_n[seg_pair], min_events, min_fraction)
    sig = jax.ops.segment_sum((valid & big_enough).astype(jnp.int32), seg, num_segments=n)
    return nh, count, sig, sub_n[sub_id]


def count(
    quant: Quantizer,
    node: jax.Array,
    next_node: jax.Array,
    x: jax.Array,
    y: jax.Array,
    ranks: tuple | None = None,
    min_events: jax.Array | int = 1,
    n_valid: jax.Array | int | None = None,
    min_fraction: jax.Array | float = 0.0,
) -> Analysis:
    """Count the SSM ``n(q, x, y, q')`` of events whose ends reached leaves ``node``/``next_node``
    (spec §2, eq. for P). ``x``/``y`` int32 [N]. ``ranks`` (optional): ``(x_rank [N], y_rank [N],
    x_values [>= n_x], y_values [>= n_y])`` dense ranks of the symbols (the value tables may be
    padded); with them, and when ``cap·n_x·n_y·cap < 2^31``, sort 1 uses one packed int32 key.
    ``n_valid`` (dynamic, default N): only the first ``n_valid`` events count (class docstring).
    ``min_events`` / ``min_fraction`` (dynamic): the noise floor max(m, ρ·n(q, x)).
    """
    n = x.shape[0]
    cap = quant.capacity
    states = leaf_states(quant)
    q = states[node]
    qn = states[next_node]
    idx = jnp.arange(n, dtype=jnp.int32)
    valid = idx < (n if n_valid is None else n_valid)  # [N] events (not padding), input order
    valid_i = valid.astype(jnp.int32)
    big = jnp.iinfo(jnp.int32).max

    # Canonical partition of the 2N vectors: state ids renumbered by first occurrence.
    allq = jnp.concatenate([q, qn])
    allq_v = jnp.where(jnp.concatenate([valid, valid]), allq, cap)  # padding: dropped
    first = jax.ops.segment_min(jnp.arange(2 * n, dtype=jnp.int32), allq_v, num_segments=cap)
    _, order_states = jax.lax.sort((first, jnp.arange(cap, dtype=jnp.int32)), num_keys=2)
    rank = jnp.zeros(cap, jnp.int32).at[order_states].set(jnp.arange(cap, dtype=jnp.int32))
    partition = rank[allq]

    # Sort 1: (q, x, y, q') -> transitions, pairs, output entropy.
    n_cells = None if ranks is None else cap * ranks[2].shape[0] * ranks[3].shape[0] * cap
    if n_cells is not None and n_cells < 2**31:
        xr, yr, xv, yv = ranks
        n_x, n_y = xv.shape[0], yv.shape[0]
        key = ((q * n_x + xr) * n_y + yr) * cap + qn  # same order as (q, x, y, q')
        if _dense(n_cells, n):
            skey = _counting_sort(key, valid, n_cells)
        else:
            # One operand: several times faster than a sort with payload.
            skey = jnp.sort(jnp.where(valid, key, big))  # padding (big) sorts last
        a_n = skey % cap
        rest = skey // cap
        a_y = yv[rest % n_y]
        rest = rest // n_y
        a_xr = rest % n_x
        a_x = xv[a_xr]
        a_q = rest // n_x
        a_q_c, a_n_c = jnp.clip(a_q, 0, cap - 1), jnp.clip(a_n, 0, cap - 1)  # padding rows
    elif ranks is not None:  # sort the ranks (same order as the symbols), then map back
        xr, yr, xv, yv = ranks
        n_x = xv.shape[0]
        a_q, a_xr, a_yr, a_n = jax.lax.sort((jnp.where(valid, q, big), xr, yr, qn), num_keys=4)
        a_x, a_y = xv[a_xr], yv[a_yr]
    else:
        a_q, a_x, a_y, a_n = jax.lax.sort((jnp.where(valid, q, big), x, y, qn), num_keys=4)
        a_xr = None
    s_valid = valid  # padding sorts last, so the first n_valid sorted rows are the events
    s_valid_i = valid_i
    new_pair = _changed(a_q, a_x) & s_valid
    new_t = _changed(a_q, a_x, a_y, a_n) & s_valid
    pair_id = _cumsum(new_pair.astype(jnp.int32)) - 1
    n_pairs = pair_id[-1] + 1
    t_id = _cumsum(new_t.astype(jnp.int32)) - 1
    pair_n = jax.ops.segment_sum(s_valid_i, pair_id, num_segments=n)
    t_n = jax.ops.segment_sum(s_valid_i, t_id, num_segments=n)
    t_count = jnp.where(new_t, t_n[t_id], 0)
    pair_at = jnp.where(new_pair, pair_id, n)  # each pair written from its first row
    pair_q = jnp.zeros(n, jnp.int32).at[pair_at].set(a_q, mode="drop")
    pair_x = jnp.zeros(n, jnp.int32).at[pair_at].set(a_x, mode="drop")
    pair_nt = jax.ops.segment_sum(new_t.astype(jnp.int32), pair_id, num_segments=n)
    new_qxy = _changed(a_q, a_x, a_y) & s_valid
    pair_nHY, pair_ny, pair_ny_sig, n_y_elem = _runs(
        new_qxy, pair_id, s_valid_i, pair_n, min_events, min_fraction
    )

    # Sort 2: the distinct transitions by (pair, q'), weighted by their counts -> next-state
    # entropy and n(q, x, ·, q') of every transition.
    r_pair = jnp.where(new_t, pair_id, big)
    r_next = jnp.where(new_t, a_n, big)
    if n_cells is not None and n_cells < 2**31 and _dense(cap * n_x * cap, n):
        # n(q, x, ·, q') of every event from a dense (q, x, q') table; its nonzero cells in
        # order are the (pair, q') runs of the sort below, with the same weights, so _runs
        # sums the same terms in the same order (same bits).
        n2 = cap * n_x * cap
        cell2 = jnp.where(valid, (q * n_x + xr) * cap + qn, n2)  # [N] input order
        t2 = jnp.zeros(n2, jnp.int32).at[cell2].add(1, mode="drop")  # [n2] n(q, x, ·, q')
        nz = _compact(t2 > 0, n, n2)  # the runs, in (q, x, q') order
        w2 = jnp.where(nz < n2, t2[jnp.clip(nz, 0, n2 - 1)], 0)
        slot = jnp.where(new_pair, a_q * n_x + a_xr, cap * n_x)  # (q, x) slot of each pair
        slot_pair = jnp.zeros(cap * n_x, jnp.int32).at[slot].set(pair_id, mode="drop")
        b_pair = jnp.where(w2 > 0, slot_pair[jnp.clip(nz // cap, 0, cap * n_x - 1)], big)
        nHQ, pair_nq, pair_nq_sig, _ = _runs(w2 > 0, b_pair, w2, pair_n, min_events, min_fraction)
        n_q_row = t2[(a_q_c * n_x + a_xr) * cap + a_n_c]
    elif n * cap < 2**31:  # static: a packed int32 key + one payload
        key2 = jnp.where(new_t, pair_id * cap + a_n, big)
        s2, w2 = jax.lax.sort((key2, t_count), num_keys=1)
        b_pair = jnp.where(s2 != big, s2 // cap, big)
        nHQ, pair_nq, pair_nq_sig, n_q_run = _runs(
            _changed(s2), b_pair, w2, pair_n, min_events, min_fraction
        )
        n_q_row = n_q_run[jnp.clip(jnp.searchsorted(s2, key2), 0, n - 1)]
    else:
        b_pair, b_n, w2, perm2 = jax.lax.sort((r_pair, r_next, t_count, idx), num_keys=2)
        nHQ, pair_nq, pair_nq_sig, n_q_run = _runs(
            _changed(b_pair, b_n), b_pair, w2, pair_n, min_events, min_fraction
        )
        n_q_row = jnp.zeros(n, jnp.int32).at[perm2].set(n_q_run)
    pair_nHQ = nHQ

    several = pair_nt[pair_id] > 1
    n_pair_row = pair_n[pair_id]
    t_noise = new_t & several & (
        _small(n_y_elem, n_pair_row, min_events, min_fraction)
        | _small(n_q_row, n_pair_row, min_events, min_fraction)
    )

    # Cells the equivalence reads (``_equivalence._cells``): for each of its rows (the kept
    # transitions), the states with a kept row of the same input. Counted here so the
    # extractor can size that kernel's cell list before calling it.
    if a_xr is None:
        n_cells = jnp.asarray(-1, jnp.int32)
    else:
        kept = new_t & ~t_noise
        slot = jnp.where(kept, a_q * n_x + a_xr, cap * n_x)
        has = jnp.zeros(cap * n_x, jnp.int32).at[slot].max(1, mode="drop")
        n_obs = jnp.sum(has.reshape(cap, n_x), axis=0)  # [n_x] states observing each input
        n_cells = jnp.sum(jnp.where(kept, n_obs[jnp.clip(a_xr, 0, n_x - 1)], 0))

    pair_valid = idx < n_pairs
    output_phase = jnp.any(pair_valid & (pair_ny_sig > 1))

    n_q = jax.ops.segment_sum(valid_i, q, num_segments=cap)
    n_states = jnp.sum((quant.kind == 2).astype(jnp.int32))
    return Analysis(
        node=node,
        next_node=next_node,
        q=q,
        next_q=qn,
        partition=partition,
        t_q=a_q,
        t_x=a_x,
        t_y=a_y,
        t_next=a_n,
        t_first=new_t,
        t_count=t_count,
        t_noise=t_noise,
        pair_q=pair_q,
        pair_x=pair_x,
        pair_n=pair_n,
        pair_nHY=pair_nHY,
        pair_nHQ=pair_nHQ,
        pair_ny=pair_ny,
        pair_nq=pair_nq,
        pair_ny_sig=pair_ny_sig,
        pair_nq_sig=pair_nq_sig,
        n_q=n_q,
        n_states=n_states,
        n_pairs=n_pairs,
        n_trans=t_id[-1] + 1,
        n_nondet=jnp.sum((pair_valid & (pair_nt > 1)).astype(jnp.int32)),
        n_noise=jnp.sum(jnp.where(t_noise, t_count, 0)),
        output_phase=output_phase,
        n_equiv_cells=n_cells,
    )


def analyze(
    quant: Quantizer,
    state: jax.Array,
    x: jax.Array,
    y: jax.Array,
    next_state: jax.Array,
    chunk: int,
    ranks: tuple | None = None,
    min_events: jax.Array | int = 1,
    n_valid: jax.Array | int | None = None,
    min_fraction: jax.Array | float = 0.0,
) -> Analysis:
    """Quantize both ends of every event from the root (spec §3) and :func:`count` the SSM.

    ``state``/``next_state`` float32 [N, D]; ``n_valid`` as in :func:`count`.
    """
    node = quantize_nodes(quant, state, chunk)
    next_node = quantize_nodes(quant, next_state, chunk)
    return count(quant, node, next_node, x, y, ranks, min_events, n_valid, min_fraction)
