"""Counting the SSM of a quantization: sort flat event keys, segment-sum, entropies (docs/cryssmex.md §2).

The distinct transitions ``(q, x, y, q')`` and their counts ``n(q, x, y, q')`` come from one
pass over the events (a dense histogram of a packed int32 key where it has at most 4 cells an
event, else one sort of that key, else ``jax.lax.sort`` over four key operands), compacted into
a list of ``tcap`` rows (a few thousand where there are 10^6 events). Everything else (pairs,
``n(q, x)``, run-length segment sums, the second sort by (pair, q') for the next-state counts)
runs on that list, so an analysis costs a handful of passes over the events instead of
dozens. Memory is O(n_events); there is no dense ``|Q|×|X|×|Y|×|Q|`` tensor. Entropies are in nats:
``n·H = Σ_c c·log(n/c)`` over the counts ``c`` of one ``(q, x)`` pair.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from cryssmex_jax._quantizer import (
    Quantizer,
    compact,
    leaf_states,
    prefix_sum,
    use_dense_table,
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Analysis:
    """The SSM of one quantization, as flat arrays (``N`` = n_events, ``cap`` = quantizer capacity,
    ``T`` = ``tcap`` of :func:`count`, the rows of the transition list).

    ==============  =================  =================================================
    q, next_q       int32 [N]          Λ(s), Λ(s') per event
    partition       int32 [2N]         (q, next_q) renumbered by first occurrence
    t_q .. t_next   int32 [T]          distinct transitions in (q, x, y, q') order
    t_first         bool [T]           row < n_trans (a transition, not list padding)
    t_count         int32 [T]          n(q, x, y, q') (0 on padding)
    t_noise         bool [T]           transitions that are noise (see below)
    pair_*          [T]                per observed (q, x) pair (index < n_pairs):
                                       q, x, n, n·H_Y, n·H_Q, #outputs, #next states,
                                       #outputs / #next states with >= min_events events
    n_q             int32 [scap]       n(q) = events leaving state q
    scalars         int32              n_states, n_pairs, n_trans, n_nondet, n_noise,
                                       output_phase, n_equiv_cells (cells the equivalence
                                       reads; -1 without ``ranks``)
    ==============  =================  =================================================

    Padding (``n_valid`` < N): rows ``n_valid ..`` of the leaves, ``x`` and ``y`` are padding
    (the extractor pads the event count to a bucket so a new N does not recompile). They count
    nowhere: every count, entropy, pair and transition is that of the first ``n_valid`` events,
    and ``partition`` is meaningful only on the valid rows of each half.

    Noise rule (``ExtractConfig.min_split_events`` = m, ``min_split_fraction`` = ρ; floor
    f(q, x) = max(m, ρ·n(q, x))): in a pair with several transitions, a transition (y, q') is
    noise when ``n(q, x, y) < f`` or ``n(q, x, ·, q') < f``; a pair is a split candidate only
    with >= 2 outputs (output phase) or >= 2 next states (next-state phase) of >= f events
    each. m = 1, ρ = 0: nothing is noise (the paper's rule).
    """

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


def changed_at(*keys: jax.Array) -> jax.Array:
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
    sub_id = prefix_sum(first_sub.astype(jnp.int32)) - 1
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


def _transitions(q, qn, x, y, valid, n_valid, ranks, scap, tcap):
    """The distinct transitions (q, x, y, q') of the valid events in (q, x, y, q') order, as a
    list of ``tcap`` rows (padding after ``n_trans``, count 0): (t_q, t_xr or None, t_x, t_y,
    t_next, t_count, n_trans). ``n_trans`` is the true number (> tcap: the list overflowed).

    Three ways, chosen statically from the size of the packed key space (same list): a dense
    histogram whose nonzero cells are the transitions (no sort); one sorted packed int32 key;
    a sort of four key operands. The sorted ways keep the first row of each run and take the
    counts from the distances between first rows."""
    n = x.shape[0]
    big = jnp.iinfo(jnp.int32).max
    n_cells = None if ranks is None else scap * ranks[2].shape[0] * ranks[3].shape[0] * scap
    if n_cells is not None and n_cells < 2**31:
        xr, yr, xv, yv = ranks
        n_x, n_y = xv.shape[0], yv.shape[0]
        key = ((q * n_x + xr) * n_y + yr) * scap + qn  # same order as (q, x, y, q')
        if use_dense_table(n_cells, n):
            hist = (
                jnp.zeros(n_cells, jnp.int32).at[jnp.where(valid, key, n_cells)].add(1, mode="drop")
            )
            nonzero = hist > 0
            n_trans = jnp.sum(nonzero.astype(jnp.int32))
            tkey = compact(nonzero, tcap, n_cells)
            t_count = jnp.where(tkey < n_cells, hist[jnp.clip(tkey, 0, n_cells - 1)], 0)
        else:
            # One operand: several times faster than a sort with payload.
            skey = jnp.sort(jnp.where(valid, key, big))  # padding (big) sorts last
            first = changed_at(skey) & valid  # sorted order: the first n_valid rows are events
            n_trans = jnp.sum(first.astype(jnp.int32))
            pos = compact(first, tcap, n)
            tkey = skey[jnp.clip(pos, 0, n - 1)]
            nxt = jnp.concatenate([pos[1:], jnp.full(1, n, jnp.int32)])
            t_count = jnp.where(pos < n, jnp.minimum(nxt, n_valid) - pos, 0)
        t_n = tkey % scap
        rest = tkey // scap
        t_y = yv[jnp.clip(rest % n_y, 0, n_y - 1)]
        rest = rest // n_y
        t_xr = jnp.clip(rest % n_x, 0, n_x - 1)
        t_q = rest // n_x
        return t_q, t_xr, xv[t_xr], t_y, t_n, t_count, n_trans
    if ranks is not None:  # sort the ranks (same order as the symbols), then map back
        xr, yr, xv, yv = ranks
        a_q, a_xr, a_yr, a_n = jax.lax.sort((jnp.where(valid, q, big), xr, yr, qn), num_keys=4)
        a_x, a_y = xv[a_xr], yv[a_yr]
    else:
        a_q, a_x, a_y, a_n = jax.lax.sort((jnp.where(valid, q, big), x, y, qn), num_keys=4)
        a_xr = None
    first = changed_at(a_q, a_x, a_y, a_n) & valid
    n_trans = jnp.sum(first.astype(jnp.int32))
    pos = compact(first, tcap, n)
    r = jnp.clip(pos, 0, n - 1)
    nxt = jnp.concatenate([pos[1:], jnp.full(1, n, jnp.int32)])
    t_count = jnp.where(pos < n, jnp.minimum(nxt, n_valid) - pos, 0)
    t_xr = None if a_xr is None else a_xr[r]
    return a_q[r], t_xr, a_x[r], a_y[r], a_n[r], t_count, n_trans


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
    scap: int | None = None,
    tcap: int | None = None,
) -> Analysis:
    """Count the SSM ``n(q, x, y, q')`` of events whose ends reached leaves ``node``/``next_node``
    (docs/cryssmex.md §2, eq. for P). ``x``/``y`` int32 [N]. ``ranks`` (optional): ``(x_rank [N], y_rank [N],
    x_values [>= n_x], y_values [>= n_y])`` dense ranks of the symbols (the value tables may be
    padded); with them, and when ``scap²·n_x·n_y < 2^31``, the events are ordered by one packed
    int32 key (counted in a dense table where it has at most 4 cells an event, else sorted).
    ``n_valid`` (dynamic, default N): only the first ``n_valid`` events count (class docstring).
    ``min_events`` / ``min_fraction`` (dynamic): the noise floor max(m, ρ·n(q, x)).
    ``scap`` (static, default the quantizer capacity): a bound on the number of states (the
    packed key's state factor; the caller guarantees n_states <= scap). ``tcap`` (static,
    default N): rows of the transition and pair lists; everything after the per-event state
    ids is computed on that list (distinct transitions: a few thousand where N is 10^6). When
    ``n_trans`` > ``tcap`` the lists are truncated and the caller must count again with a
    larger ``tcap`` (``_extract.ExtractContext.count`` does).
    """
    n = x.shape[0]
    cap = quant.capacity
    scap = cap if scap is None else scap
    tcap = n if tcap is None else min(tcap, n)
    states = leaf_states(quant)
    q = states[node]
    qn = states[next_node]
    idx = jnp.arange(n, dtype=jnp.int32)
    n_valid = n if n_valid is None else n_valid
    valid = idx < n_valid  # [N] events (not padding), input order
    big = jnp.iinfo(jnp.int32).max

    # Canonical partition of the 2N vectors: state ids renumbered by first occurrence.
    allq = jnp.concatenate([q, qn])
    allq_v = jnp.where(jnp.concatenate([valid, valid]), allq, cap)  # padding: dropped
    first = jax.ops.segment_min(jnp.arange(2 * n, dtype=jnp.int32), allq_v, num_segments=cap)
    _, order_states = jax.lax.sort((first, jnp.arange(cap, dtype=jnp.int32)), num_keys=2)
    rank = jnp.zeros(cap, jnp.int32).at[order_states].set(jnp.arange(cap, dtype=jnp.int32))
    partition = rank[allq]

    # The distinct transitions, then everything else on that short list (weights: counts).
    t_q, t_xr, t_x, t_y, t_n, t_count, n_trans = _transitions(
        q, qn, x, y, valid, n_valid, ranks, scap, tcap
    )
    t = t_count.shape[0]
    tidx = jnp.arange(t, dtype=jnp.int32)
    new_t = tidx < n_trans
    t_q = jnp.where(new_t, t_q, big)
    t_qc, t_nc = jnp.clip(t_q, 0, scap - 1), jnp.clip(t_n, 0, scap - 1)
    new_pair = changed_at(t_q, t_x) & new_t
    pair_id = prefix_sum(new_pair.astype(jnp.int32)) - 1
    n_pairs = pair_id[-1] + 1
    pair_n = jax.ops.segment_sum(t_count, pair_id, num_segments=t)
    pair_at = jnp.where(new_pair, pair_id, t)  # each pair written from its first row
    pair_q = jnp.zeros(t, jnp.int32).at[pair_at].set(t_q, mode="drop")
    pair_x = jnp.zeros(t, jnp.int32).at[pair_at].set(t_x, mode="drop")
    pair_nt = jax.ops.segment_sum(new_t.astype(jnp.int32), pair_id, num_segments=t)
    new_qxy = changed_at(t_q, t_x, t_y) & new_t
    pair_nHY, pair_ny, pair_ny_sig, n_y_elem = _runs(
        new_qxy, pair_id, t_count, pair_n, min_events, min_fraction
    )

    # The transitions by (pair, q'), weighted by their counts -> next-state entropy and
    # n(q, x, ·, q') of every transition (runs in (q, x, q') order, as the dense table of the
    # per-event version visited them: the same terms in the same order, the same bits).
    if t * scap < 2**31:  # static: a packed int32 key + one payload
        key2 = jnp.where(new_t, pair_id * scap + t_nc, big)
        s2, w2 = jax.lax.sort((key2, t_count), num_keys=1)
        b_pair = jnp.where(s2 != big, s2 // scap, big)
        pair_nHQ, pair_nq, pair_nq_sig, n_q_run = _runs(
            changed_at(s2), b_pair, w2, pair_n, min_events, min_fraction
        )
        n_q_row = n_q_run[jnp.clip(jnp.searchsorted(s2, key2), 0, t - 1)]
    else:
        r_pair = jnp.where(new_t, pair_id, big)
        r_next = jnp.where(new_t, t_nc, big)
        b_pair, b_n, w2, perm2 = jax.lax.sort((r_pair, r_next, t_count, tidx), num_keys=2)
        pair_nHQ, pair_nq, pair_nq_sig, n_q_run = _runs(
            changed_at(b_pair, b_n), b_pair, w2, pair_n, min_events, min_fraction
        )
        n_q_row = jnp.zeros(t, jnp.int32).at[perm2].set(n_q_run)

    several = pair_nt[pair_id] > 1
    n_pair_row = pair_n[pair_id]
    t_noise = (
        new_t
        & several
        & (
            _small(n_y_elem, n_pair_row, min_events, min_fraction)
            | _small(n_q_row, n_pair_row, min_events, min_fraction)
        )
    )

    # Cells the equivalence reads (``_equivalence._cells``): for each of its rows (the kept
    # transitions), the states with a kept row of the same input. Counted here so the
    # extractor can size that kernel's cell list before calling it.
    if t_xr is None:
        n_cells = jnp.asarray(-1, jnp.int32)
    else:
        n_x = ranks[2].shape[0]
        kept = new_t & ~t_noise
        slot = jnp.where(kept, t_qc * n_x + t_xr, scap * n_x)
        has = jnp.zeros(scap * n_x, jnp.int32).at[slot].max(1, mode="drop")
        n_obs = jnp.sum(has.reshape(scap, n_x), axis=0)  # [n_x] states observing each input
        n_cells = jnp.sum(jnp.where(kept, n_obs[t_xr], 0))

    pair_valid = tidx < n_pairs
    output_phase = jnp.any(pair_valid & (pair_ny_sig > 1))

    # n(q) from the transition list (its counts sum to the events of each state): the same
    # integers as a sum over the events, without a scatter of N events into a few bins.
    n_q = jax.ops.segment_sum(jnp.where(new_t, t_count, 0), t_qc, num_segments=scap)
    n_states = jnp.sum((quant.kind == 2).astype(jnp.int32))
    return Analysis(
        q=q,
        next_q=qn,
        partition=partition,
        t_q=t_q,
        t_x=t_x,
        t_y=t_y,
        t_next=t_n,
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
        n_trans=n_trans,
        n_nondet=jnp.sum((pair_valid & (pair_nt > 1)).astype(jnp.int32)),
        n_noise=jnp.sum(jnp.where(t_noise, t_count, 0)),
        output_phase=output_phase,
        n_equiv_cells=n_cells,
    )
