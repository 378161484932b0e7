"""The crystalline vector quantizer (CVQ) as an array-encoded DAG (Jacobsson 2006, §3.3; docs/cryssmex.md §3).

Nodes and model vectors live in fixed-capacity arrays (``cap`` nodes and ``cap``
model vectors: a split that makes ``k`` groups adds ``k`` model vectors and
``k`` fresh leaves, so ``n_mv = n_nodes - 1`` always). Node kinds:

====  ===========================================================
0     unused slot
1     internal node, model vectors ``mv_start .. mv_start+mv_count``
2     live leaf (one per state; state id = rank among live leaves)
3     dead leaf (merged away; nothing points to it any more)
====  ===========================================================

State ids are the ranks of live leaves in node order, so renumbering after a
split or a merge is deterministic and needs no extra table.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

FREE, INTERNAL, LEAF, DEAD = 0, 1, 2, 3

# Dense counting instead of comparison sorts while the table has at most this many cells per
# event (tables of up to 2^16 cells always count): on XLA CPU a table costs well under a tenth
# of a sort per cell per event; 4 keeps a margin.
DENSE_CELLS_PER_EVENT = 4


# Prefix scans of N-sized int32 vectors, blocked: rows of SCAN_BLOCK elements scanned along the
# row (jax.lax.cumsum / cummax: one reduce-window), the rows' totals scanned the same way, then
# added. Integer sums and maxima are exact in any association: the same values as any scan.
# Why blocked: lax.associative_scan emits tens of kernels a scan and compiles for seconds
# (docs/design/capacities.md).
SCAN_BLOCK = 1024


def _blocked_scan(a: jax.Array, scan, combine, fill) -> jax.Array:
    """Inclusive scan of an int vector with ``scan`` (lax.cumsum / lax.cummax) in rows of
    SCAN_BLOCK elements; ``combine`` adds the exclusive scan of the earlier rows (``fill``: the
    identity, also the padding)."""
    n = a.shape[0]
    if n <= SCAN_BLOCK:
        return scan(a)
    m = -(-n // SCAN_BLOCK) * SCAN_BLOCK
    rows = jnp.pad(a, (0, m - n), constant_values=fill).reshape(-1, SCAN_BLOCK)
    inner = scan(rows, axis=1)
    tot = inner[:, -1]
    before = jnp.concatenate([jnp.full((1,), fill, a.dtype), scan(tot)[:-1]])
    return combine(inner, before[:, None]).reshape(-1)[:n]


def prefix_sum(a: jax.Array) -> jax.Array:
    """Inclusive prefix sum of an int vector."""
    return _blocked_scan(a, jax.lax.cumsum, jnp.add, 0)


def compact(mask: jax.Array, size: int, fill: int) -> jax.Array:
    """``jnp.nonzero(mask, size=size, fill_value=fill)[0]`` (int32) with :func:`prefix_sum`."""
    pos = prefix_sum(mask.astype(jnp.int32)) - 1
    idx = jnp.arange(mask.shape[0], dtype=jnp.int32)
    return jnp.full(size, fill, jnp.int32).at[jnp.where(mask, pos, size)].set(idx, mode="drop")


def use_dense_table(n_cells: int, n: int) -> bool:
    """Static: count in a dense table of ``n_cells`` cells rather than sort ``n`` keys."""
    return n_cells <= max(DENSE_CELLS_PER_EVENT * n, 2**16)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Quantizer:
    """CVQ arrays (capacity ``cap`` is the leading size of every array).

    =========  ==================  ==========================================
    kind       int32 [cap]         node kind (see module docstring)
    mv_start   int32 [cap]         first model vector of an internal node
    mv_count   int32 [cap]         number of model vectors (k >= 2) of it
    vectors    float32 [cap, D]    model vectors (never move once created)
    child      int32 [cap]         child node of each model vector
    n_nodes    int32 []            used node slots
    n_mv       int32 []            used model-vector slots
    =========  ==================  ==========================================
    """

    kind: jax.Array
    mv_start: jax.Array
    mv_count: jax.Array
    vectors: jax.Array
    child: jax.Array
    n_nodes: jax.Array
    n_mv: jax.Array

    @property
    def capacity(self) -> int:
        return int(self.kind.shape[0])


def init_quantizer(cap: int, dim: int) -> Quantizer:
    """A single leaf: |Q| = 1 (docs/cryssmex.md §3, "Start")."""
    kind = np.zeros(cap, np.int32)
    kind[0] = LEAF
    return Quantizer(
        kind=jnp.asarray(kind),
        mv_start=jnp.zeros(cap, jnp.int32),
        mv_count=jnp.zeros(cap, jnp.int32),
        vectors=jnp.zeros((cap, dim), jnp.float32),
        child=jnp.zeros(cap, jnp.int32),
        n_nodes=jnp.asarray(1, jnp.int32),
        n_mv=jnp.asarray(0, jnp.int32),
    )


def pad_rows(a, cap: int) -> jax.Array:
    """``a`` with zero rows appended up to leading size ``cap`` (host side; values unchanged)."""
    a = np.asarray(a)
    return jnp.asarray(np.pad(a, [(0, cap - a.shape[0])] + [(0, 0)] * (a.ndim - 1)))


def grow(quant: Quantizer, cap: int) -> Quantizer:
    """Pad every array to capacity ``cap`` (host side; values unchanged)."""
    old = quant.capacity
    if cap < old:
        raise ValueError(f"grow: new capacity {cap} < current {old}")
    return Quantizer(
        kind=pad_rows(quant.kind, cap),
        mv_start=pad_rows(quant.mv_start, cap),
        mv_count=pad_rows(quant.mv_count, cap),
        vectors=pad_rows(quant.vectors, cap),
        child=pad_rows(quant.child, cap),
        n_nodes=quant.n_nodes,
        n_mv=quant.n_mv,
    )


def leaf_states(quant: Quantizer) -> jax.Array:
    """int32 [cap]: state id of each live leaf (rank in node order), -1 elsewhere."""
    live = quant.kind == LEAF
    return jnp.where(live, jnp.cumsum(live.astype(jnp.int32)) - 1, -1)


def n_states(quant: Quantizer) -> jax.Array:
    """int32 []: number of states (live leaves)."""
    return jnp.sum((quant.kind == LEAF).astype(jnp.int32))


def state_nodes(quant: Quantizer, qcap: int) -> jax.Array:
    """int32 [qcap]: the leaf node of each state id (cap where there is no such state)."""
    (nodes,) = jnp.nonzero(quant.kind == LEAF, size=qcap, fill_value=quant.capacity)
    return nodes.astype(jnp.int32)


def sq_dist(vt, mt) -> jax.Array:
    """Σ_d (v − m)² of feature-major vectors (``[D, C]`` arrays, or D rows of [C]) in float32,
    added in order d = 0, 1, …: the one definition of the quantizer's distance, the same bits
    in every program it is compiled into (the extraction's descent and ``Machine.quantize``
    agree). The ``maximum(·, 0)`` (a no-op on squares) keeps XLA from contracting a square and
    the running sum into a fused multiply-add, which it does or not depending on fusion."""
    total = None
    for k in range(len(vt)):
        diff = vt[k] - mt[k]
        sq = jnp.maximum(diff * diff, 0.0)
        total = sq if total is None else total + sq
    return total


# Vectors of up to this many features are compared in one unrolled expression (the model
# vectors' components gathered from 1-D tables, which fuse with the arithmetic); longer ones in
# a loop over the features, the same sum in the same order, whose program does not grow with D
# (unrolled, a program's size and its compile time grow with D: docs/design/capacities.md).
UNROLL_FEATURES = 32


def feature_tables(vectors: jax.Array) -> list[jax.Array] | jax.Array:
    """What :func:`model_distance` reads the model vectors ``vectors`` [cap, D] from: their 1-D
    columns when D <= :data:`UNROLL_FEATURES`, else the array itself."""
    d_dim = vectors.shape[1]
    return [vectors[:, k] for k in range(d_dim)] if d_dim <= UNROLL_FEATURES else vectors


def model_distance(vt: jax.Array, tables, m: jax.Array) -> jax.Array:
    """:func:`sq_dist` between feature-major vectors ``vt`` [D, C] and the model vectors ``m``
    int [C] (``tables`` from :func:`feature_tables`): the same bits on both paths."""
    if isinstance(tables, list):
        return sq_dist(vt, [col[m] for col in tables])

    def term(k):
        diff = jax.lax.dynamic_index_in_dim(vt, k, keepdims=False) - tables[m, k]
        return jnp.maximum(diff * diff, 0.0)

    return jax.lax.fori_loop(1, vt.shape[0], lambda k, total: total + term(k), term(0))


def descend_chunk(quant: Quantizer, vt: jax.Array, node0: jax.Array) -> jax.Array:
    """Feature-major vectors [D, C], start nodes int32 [C] -> int32 [C] leaf nodes: nearest
    model vector at each node, ties to the lowest index.

    One ``while_loop`` step compares every vector with ONE model vector of its current node (the
    ``j``-th); after the node's last one it moves to the nearest's child. Work is
    O(C · D · Σ k along the path), not O(C · cap) per level, and the distance is the exact
    Σ(v − m)² in float32: v − m is exact for nearby v, m (Sterbenz), so poses 1e-5 apart around
    (0.2, 0.2, 0, …) keep their digits, where ‖m‖² − 2v·m loses them (docs/cryssmex.md §1 "Precision").
    """
    c = vt.shape[1]
    kind, start, count = quant.kind, quant.mv_start, quant.mv_count
    tables = feature_tables(quant.vectors)

    def cond(carry):
        node = carry[0]
        return jnp.any(kind[node] == INTERNAL)

    def body(carry):
        node, j, best_d, best_c = carry
        inner = kind[node] == INTERNAL
        m = start[node] + j  # [C] model vector compared at this step
        d = model_distance(vt, tables, m)
        # Strict: ties keep the lower index. The first model vector is always taken, so a
        # distance that is inf or NaN still leads to a child and the loop ends.
        better = inner & ((d < best_d) | (j == 0))
        best_d = jnp.where(better, d, best_d)
        best_c = jnp.where(better, quant.child[m], best_c)
        last = inner & (j + 1 >= count[node])
        node = jnp.where(last, best_c, node)
        j = jnp.where(last | ~inner, 0, j + 1)
        best_d = jnp.where(last, jnp.inf, best_d)
        return node, j, best_d, best_c

    zeros = jnp.zeros(c, jnp.int32)
    init = (node0, zeros, jnp.full(c, jnp.inf, vt.dtype), zeros)
    node, *_ = jax.lax.while_loop(cond, body, init)
    return node


# Model vectors compared in one fused pass over every row by :func:`nearest_child`; a node
# with more continues in a loop over its rows only. A comparison loop compiled as a while loop
# gathers the model vectors element by element each step (several times slower than the
# unrolled, fused pass), and a split cell rarely gets more groups than this.
UNROLL = 8


def nearest_child(
    quant: Quantizer, vt: jax.Array, node: jax.Array, live: jax.Array, max_children: int, chunk: int
) -> jax.Array:
    """One level of :func:`descend_chunk` for every row at once: feature-major vectors [D, C]
    at nodes ``node`` int32 [C] -> the child of each ``live`` row's nearest model vector where
    its node is internal (ties to the lowest index; the same distances, so the same children);
    every other row keeps its node. ``max_children`` (static) bounds any node's model vectors.

    The first :data:`UNROLL` model vectors of every node are compared in one unrolled pass
    (the components gathered from 1-D tables, which fuse with the arithmetic); rows whose node
    has more are listed and compared again, with all of them, in a loop of ``chunk`` rows at a
    time (carrying the pass's distances over would keep XLA from fusing the pass's gathers)."""
    cap = quant.capacity
    d_dim, c = vt.shape
    inner = live & (quant.kind[node] == INTERNAL)
    start = quant.mv_start[node]
    count = jnp.where(inner, quant.mv_count[node], 0)
    tables = feature_tables(quant.vectors)

    def compare(v, start, count, j, best_d, best_j):
        m = jnp.clip(start + j, 0, cap - 1)
        d = model_distance(v, tables, m)
        better = (j < count) & ((d < best_d) | (j == 0))
        return jnp.where(better, d, best_d), jnp.where(better, j, best_j)

    best_d = jnp.full(c, jnp.inf, vt.dtype)
    best_j = jnp.zeros(c, jnp.int32)
    for j in range(min(UNROLL, max_children)):
        best_d, best_j = compare(vt, start, count, j, best_d, best_j)

    if max_children > UNROLL:

        def rest(best_j):
            more = count > UNROLL
            n_chunks = -(-c // chunk)
            rows = compact(more, n_chunks * chunk, c)
            n_more = jnp.sum(more.astype(jnp.int32))

            def body(carry):
                i, best_j = carry
                ids = jax.lax.dynamic_slice(rows, (i * chunk,), (chunk,))
                r = jnp.clip(ids, 0, c - 1)
                v = (
                    jnp.stack([vt[k][r] for k in range(d_dim)])
                    if d_dim <= UNROLL_FEATURES
                    else vt[:, r]
                )
                s, n = start[r], jnp.where(ids < c, count[r], 0)
                init = (jnp.full(chunk, jnp.inf, vt.dtype), jnp.zeros(chunk, jnp.int32))
                _, j = jax.lax.fori_loop(
                    0, jnp.max(n), lambda j, cr: compare(v, s, n, j, *cr), init
                )
                return i + 1, best_j.at[ids].set(j, mode="drop")

            return jax.lax.while_loop(lambda cr: cr[0] * chunk < n_more, body, (0, best_j))[1]

        best_j = jax.lax.cond(jnp.max(count) > UNROLL, rest, lambda b: b, best_j)
    return jnp.where(count > 0, quant.child[jnp.clip(start + best_j, 0, cap - 1)], node)


def quantize_nodes(
    quant: Quantizer, vectors: jax.Array, chunk: int, start: jax.Array | None = None
) -> jax.Array:
    """[N, D] -> int32 [N] leaf nodes, descending the DAG in chunks of ``chunk`` vectors.

    ``start`` int32 [N] (optional): the node each vector descends from (default the root).
    Each chunk is transposed to the feature-major layout :func:`descend_chunk` compares in.
    Memory is O(chunk * D); never N x nodes x D.
    """
    n, d = vectors.shape
    chunk = max(1, min(chunk, n))
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n
    vt = jnp.pad(vectors, ((0, pad), (0, 0))).reshape(n_chunks, chunk, d).transpose(0, 2, 1)
    node0 = jnp.zeros(n, jnp.int32) if start is None else start.astype(jnp.int32)
    node0 = jnp.pad(node0, (0, pad)).reshape(n_chunks, chunk)
    nodes = jax.lax.map(
        lambda c: descend_chunk(quant, c[0], c[1]), (vt, node0)
    )  # [n_chunks, chunk]
    return nodes.reshape(-1)[:n]


def quantize(quant: Quantizer, vectors: jax.Array, chunk: int) -> jax.Array:
    """Λ(v) for a batch (docs/cryssmex.md §3): [N, D] -> int32 [N] state ids."""
    return leaf_states(quant)[quantize_nodes(quant, vectors, chunk)]


def _sorted_groups(q, label, sel, qcap, n_labels, gcap, min_events):
    """Group ids (int32 [N], gcap: none) and each group's state (int32 [gcap], -1: none) of
    the selected events by sorting (q, label) keys: the path of tables too large to count."""
    n = q.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    big = jnp.iinfo(jnp.int32).max
    kq = jnp.where(sel, q, big)
    kl = jnp.where(sel, label, big)
    if n_labels > 0 and qcap * n_labels < 2**31 - 1:
        packed = jnp.where(sel, q * n_labels + label, big)
        sp = jnp.sort(packed)
        sq = jnp.where(sp != big, sp // n_labels, big)
        sl = jnp.where(sp != big, sp % n_labels, big)
        perm = None
    else:
        sq, sl, perm = jax.lax.sort((kq, kl, idx), num_keys=3)
    ssel = sq != big
    prev_q = jnp.concatenate([jnp.full((1,), -1, jnp.int32), sq[:-1]])
    prev_l = jnp.concatenate([jnp.full((1,), -1, jnp.int32), sl[:-1]])
    new_group = ssel & ((sq != prev_q) | (sl != prev_l))
    raw_sorted = jnp.where(ssel, prefix_sum(new_group.astype(jnp.int32)) - 1, n)  # [N]
    raw_count = jax.ops.segment_sum(ssel.astype(jnp.int32), raw_sorted, num_segments=n)  # [N]
    # Noise rule: only groups of >= min_events events become model vectors, renumbered densely.
    keep = raw_count >= min_events
    new_id = jnp.where(keep, prefix_sum(keep.astype(jnp.int32)) - 1, gcap)  # [N] per raw group
    gid_sorted = jnp.where(ssel, new_id[jnp.clip(raw_sorted, 0, n - 1)], gcap)
    if perm is None:  # group of each event: its key's first position in the sorted keys
        gid = jnp.where(sel, gid_sorted[jnp.searchsorted(sp, packed)], gcap)
    else:
        gid = jnp.zeros(n, jnp.int32).at[perm].set(gid_sorted)
    g_state = jnp.full(gcap, -1, jnp.int32).at[gid_sorted].set(sq, mode="drop")  # [gcap]
    return gid, g_state


def split(
    quant: Quantizer,
    state: jax.Array,
    q: jax.Array,
    x: jax.Array,
    label: jax.Array,
    selected_input: jax.Array,
    gcap: int,
    n_labels: int = 0,
    min_events: jax.Array | int = 1,
    n_valid: jax.Array | int | None = None,
) -> Quantizer:
    """Split leaves by group means (docs/cryssmex.md §3 "Split"; Jacobsson 2006 §3.3).

    ``selected_input`` int32 [qcap]: for each state the input whose events give
    the split data (-1: do not split this state) — split data are taken per
    (state, input) pair. Events ``i`` with ``q[i] = p`` and ``x[i] = selected_input[p]``
    are grouped by ``label[i]`` (output or next state); groups of fewer than
    ``min_events`` events are noise and dropped (the project's noise rule, see
    ``ExtractConfig.min_split_events``; 1 keeps every group, the paper's rule). State
    ``p``'s leaf becomes an internal node whose model vectors are the kept group means
    (groups in label order), each pointing to a fresh leaf. ``gcap`` >= total number of
    groups. ``n_labels`` (static, optional): labels are < n_labels; then one packed key is
    sorted. ``n_valid`` (dynamic, default N): events ``n_valid ..`` are padding and take part
    in no group.

    A group's mean is computed as ``a + mean(state - a)`` with ``a`` the group's first event
    vector: float32 sums keep the digits of poses far from the origin, and a group of
    identical vectors gets exactly that vector. The exactness matters: the robot's pushes all
    start from one resting pose, so a pair observed only there has groups of identical vectors
    with different labels; their means must tie exactly (the split is then ineffective, ties
    go to the lowest index), as in the float64 reference. With one global offset instead, the
    means differed in the last bit and that rounding cut the cell at random (the compiled run
    and the reference parted at iteration 2 on the paper's events: 17 iterations / 18 states
    vs 16 / 21).
    """
    cap = quant.capacity
    n = q.shape[0]
    qcap = selected_input.shape[0]
    qc = jnp.clip(q, 0, qcap - 1)
    idx = jnp.arange(n, dtype=jnp.int32)
    sel = (q >= 0) & (q < qcap) & (selected_input[qc] == x) & (selected_input[qc] >= 0)
    if n_valid is not None:
        sel = sel & (idx < n_valid)
    if n_labels > 0 and use_dense_table(qcap * n_labels, n):
        # The groups are the nonempty cells of a dense (state, label) table, numbered in cell
        # order = the (q, label) order of the sorts below: same groups, same ids, no sort.
        n_cells = qcap * n_labels
        cell = jnp.where(sel, q * n_labels + label, n_cells)  # [N]
        raw = jnp.zeros(n_cells, jnp.int32).at[cell].add(1, mode="drop")  # events per group
        keep_c = (raw > 0) & (raw >= min_events)  # the noise rule, as below
        id_c = jnp.where(keep_c, prefix_sum(keep_c.astype(jnp.int32)) - 1, gcap)
        gid = jnp.where(sel, id_c[jnp.clip(cell, 0, n_cells - 1)], gcap)
        cell_q = jnp.arange(n_cells, dtype=jnp.int32) // n_labels
        g_state = jnp.full(gcap, -1, jnp.int32).at[id_c].set(cell_q, mode="drop")  # [gcap]
    else:
        gid, g_state = _sorted_groups(q, label, sel, qcap, n_labels, gcap, min_events)
    first_ev = jax.ops.segment_min(idx, gid, num_segments=gcap)  # [gcap] (padding: dropped)
    anchor = state[jnp.clip(first_ev, 0, n - 1)]  # [gcap, D] a member of each group
    centred = state - anchor[jnp.clip(gid, 0, gcap - 1)]
    sums = jax.ops.segment_sum(centred, gid, num_segments=gcap)  # [gcap, D]
    counts = jax.ops.segment_sum(jnp.ones(n, jnp.float32), gid, num_segments=gcap)  # [gcap]
    means = anchor + sums / jnp.maximum(counts, 1.0)[:, None]
    # A state keeps its leaf unless at least two of its groups survive the noise rule.
    g_valid0 = g_state >= 0
    per_state = jax.ops.segment_sum(
        g_valid0.astype(jnp.int32), jnp.where(g_valid0, g_state, qcap), num_segments=qcap + 1
    )[:qcap]
    splits = per_state >= 2  # [qcap]
    g_valid = g_valid0 & splits[jnp.clip(g_state, 0, qcap - 1)]
    slot = jnp.where(g_valid, jnp.cumsum(g_valid.astype(jnp.int32)) - 1, cap)  # compact
    n_groups = jnp.sum(g_valid.astype(jnp.int32))
    g = jnp.arange(gcap, dtype=jnp.int32)

    mv_idx = jnp.where(g_valid, quant.n_mv + slot, cap)  # new model-vector slots
    leaf_idx = jnp.where(g_valid, quant.n_nodes + slot, cap)  # new leaf nodes
    vectors = quant.vectors.at[mv_idx].set(means, mode="drop")
    child = quant.child.at[mv_idx].set(leaf_idx, mode="drop")
    kind = quant.kind.at[leaf_idx].set(LEAF, mode="drop")
    # The split leaves: first group and group count per state.
    g_state_c = jnp.where(g_valid, g_state, qcap)
    first = jax.ops.segment_min(jnp.where(g_valid, slot, cap), g_state_c, num_segments=qcap)
    count = jax.ops.segment_sum(g_valid.astype(jnp.int32), g_state_c, num_segments=qcap)
    del g
    nodes = state_nodes(quant, qcap)  # leaf node of each state (before the split)
    do = count > 0
    target = jnp.where(do, nodes, cap)
    kind = kind.at[target].set(INTERNAL, mode="drop")
    mv_start = quant.mv_start.at[target].set(quant.n_mv + first, mode="drop")
    mv_count = quant.mv_count.at[target].set(count, mode="drop")
    return Quantizer(
        kind=kind,
        mv_start=mv_start,
        mv_count=mv_count,
        vectors=vectors,
        child=child,
        n_nodes=quant.n_nodes + n_groups,
        n_mv=quant.n_mv + n_groups,
    )


def merge_redirect(quant: Quantizer, block: jax.Array, survivor: jax.Array) -> jax.Array:
    """int32 [cap]: the node every node stands for after :func:`merge` (a live leaf goes to its
    block survivor's leaf, every other node to itself)."""
    cap = quant.capacity
    qcap = block.shape[0]
    nodes = state_nodes(quant, qcap)  # [qcap]
    states = leaf_states(quant)  # [cap]
    keep_state = jnp.where(block >= 0, survivor[jnp.clip(block, 0, qcap - 1)], -1)  # [qcap]
    keep_node = jnp.where(keep_state >= 0, nodes[jnp.clip(keep_state, 0, qcap - 1)], cap)
    node_ids = jnp.arange(cap, dtype=jnp.int32)
    st = jnp.clip(states, 0, qcap - 1)
    return jnp.where(states >= 0, keep_node[st], node_ids)


def merge(quant: Quantizer, block: jax.Array, survivor: jax.Array) -> Quantizer:
    """Merge blocks of equivalent states (docs/cryssmex.md §3 "Merge").

    ``block`` int32 [qcap]: block of each state (-1: no state); ``survivor`` int32
    [qcap]: the state whose leaf a block keeps. Every pointer to a leaf of a block
    is redirected to the survivor's leaf; the other leaves die.
    """
    redirect = merge_redirect(quant, block, survivor)
    node_ids = jnp.arange(quant.capacity, dtype=jnp.int32)
    used = node_ids < quant.n_mv
    child = jnp.where(used, redirect[quant.child], quant.child)
    dead = (quant.kind == LEAF) & (redirect != node_ids)
    kind = jnp.where(dead, DEAD, quant.kind)
    return dataclasses.replace(quant, kind=kind, child=child)
