"""The crystalline vector quantizer (CVQ) as an array-encoded DAG (Jacobsson 2006, §3.3; spec §3).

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
    """A single leaf: |Q| = 1 (spec §3, "Start")."""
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


def _descend_chunk(quant: Quantizer, v: jax.Array) -> jax.Array:
    """[C, D] -> int32 [C] leaf nodes: nearest model vector at each node, ties to the lowest index."""
    cap = quant.capacity
    mv = quant.vectors  # [cap, D]
    # ||v - m||^2 = ||v||^2 - 2 v.m + ||m||^2; ||v||^2 is constant per row and dropped.
    sqm = jnp.sum(mv * mv, axis=1)  # [cap]
    dist = sqm[None, :] - 2.0 * (v @ mv.T)  # [C, cap]
    j = jnp.arange(cap, dtype=jnp.int32)[None, :]  # [1, cap]

    def cond(carry):
        node, it = carry
        return (it < cap) & jnp.any(quant.kind[node] == INTERNAL)

    def body(carry):
        node, it = carry
        start = quant.mv_start[node][:, None]  # [C, 1]
        stop = start + quant.mv_count[node][:, None]
        masked = jnp.where((j >= start) & (j < stop), dist, jnp.inf)
        nearest = jnp.argmin(masked, axis=1)  # first minimum = lowest index
        inner = quant.kind[node] == INTERNAL
        return jnp.where(inner, quant.child[nearest], node), it + 1

    node0 = jnp.zeros(v.shape[0], jnp.int32)
    node, _ = jax.lax.while_loop(cond, body, (node0, jnp.asarray(0, jnp.int32)))
    return node


def quantize_nodes(quant: Quantizer, vectors: jax.Array, chunk: int) -> jax.Array:
    """[N, D] -> int32 [N] leaf nodes, descending the DAG in chunks of ``chunk`` vectors.

    Memory is O(chunk * cap) for the distances, never N x nodes x D.
    """
    n, d = vectors.shape
    chunk = max(1, min(chunk, n))
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n
    v = jnp.pad(vectors, ((0, pad), (0, 0))).reshape(n_chunks, chunk, d)
    nodes = jax.lax.map(lambda c: _descend_chunk(quant, c), v)  # [n_chunks, chunk]
    return nodes.reshape(-1)[:n]


def quantize(quant: Quantizer, vectors: jax.Array, chunk: int) -> jax.Array:
    """Λ(v) for a batch (spec §3): [N, D] -> int32 [N] state ids."""
    return leaf_states(quant)[quantize_nodes(quant, vectors, chunk)]


def split(
    quant: Quantizer,
    state: jax.Array,
    q: jax.Array,
    x: jax.Array,
    label: jax.Array,
    selected_input: jax.Array,
    gcap: int,
    n_labels: int = 0,
) -> Quantizer:
    """Split leaves by group means (spec §3 "Split"; Jacobsson 2006 §3.3).

    ``selected_input`` int32 [qcap]: for each state the input whose events give
    the split data (-1: do not split this state) — split data are taken per
    (state, input) pair. Events ``i`` with ``q[i] = p`` and ``x[i] = selected_input[p]``
    are grouped by ``label[i]`` (output or next state); state ``p``'s leaf becomes
    an internal node whose model vectors are the group means (groups in label
    order), each pointing to a fresh leaf. ``gcap`` >= total number of groups.
    ``n_labels`` (static, optional): labels are < n_labels; then one packed key is sorted.
    """
    cap = quant.capacity
    n = q.shape[0]
    qcap = selected_input.shape[0]
    qc = jnp.clip(q, 0, qcap - 1)
    sel = (q >= 0) & (q < qcap) & (selected_input[qc] == x) & (selected_input[qc] >= 0)
    big = jnp.iinfo(jnp.int32).max
    kq = jnp.where(sel, q, big)
    kl = jnp.where(sel, label, big)
    idx = jnp.arange(n, dtype=jnp.int32)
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
    gid_sorted = jnp.where(ssel, jnp.cumsum(new_group.astype(jnp.int32)) - 1, gcap)
    if perm is None:  # group of each event: its key's first position in the sorted keys
        gid = jnp.where(sel, gid_sorted[jnp.searchsorted(sp, packed)], gcap)
    else:
        gid = jnp.zeros(n, jnp.int32).at[perm].set(gid_sorted)
    sums = jax.ops.segment_sum(state, gid, num_segments=gcap)  # [gcap, D]
    counts = jax.ops.segment_sum(jnp.ones(n, jnp.float32), gid, num_segments=gcap)  # [gcap]
    means = sums / jnp.maximum(counts, 1.0)[:, None]
    g_state = jnp.full(gcap, -1, jnp.int32).at[gid_sorted].set(sq, mode="drop")  # [gcap]
    n_groups = jnp.sum(new_group.astype(jnp.int32))
    g = jnp.arange(gcap, dtype=jnp.int32)
    g_valid = g < n_groups

    mv_idx = jnp.where(g_valid, quant.n_mv + g, cap)  # new model-vector slots
    leaf_idx = jnp.where(g_valid, quant.n_nodes + g, cap)  # new leaf nodes
    vectors = quant.vectors.at[mv_idx].set(means, mode="drop")
    child = quant.child.at[mv_idx].set(leaf_idx, mode="drop")
    kind = quant.kind.at[leaf_idx].set(LEAF, mode="drop")
    # The split leaves: first group and group count per state.
    g_state_c = jnp.where(g_valid, g_state, qcap)
    first = jax.ops.segment_min(g, g_state_c, num_segments=qcap)  # [qcap]
    count = jax.ops.segment_sum(g_valid.astype(jnp.int32), g_state_c, num_segments=qcap)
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


def merge(quant: Quantizer, block: jax.Array, survivor: jax.Array) -> Quantizer:
    """Merge blocks of equivalent states (spec §3 "Merge").

    ``block`` int32 [qcap]: block of each state (-1: no state); ``survivor`` int32
    [qcap]: the state whose leaf a block keeps. Every pointer to a leaf of a block
    is redirected to the survivor's leaf; the other leaves die.
    """
    cap = quant.capacity
    qcap = block.shape[0]
    nodes = state_nodes(quant, qcap)  # [qcap]
    states = leaf_states(quant)  # [cap]
    keep_state = jnp.where(block >= 0, survivor[jnp.clip(block, 0, qcap - 1)], -1)  # [qcap]
    keep_node = jnp.where(keep_state >= 0, nodes[jnp.clip(keep_state, 0, qcap - 1)], cap)
    # New target of every node: a live leaf goes to its block survivor's leaf.
    node_ids = jnp.arange(cap, dtype=jnp.int32)
    st = jnp.clip(states, 0, qcap - 1)
    redirect = jnp.where(states >= 0, keep_node[st], node_ids)
    used = jnp.arange(cap, dtype=jnp.int32) < quant.n_mv
    child = jnp.where(used, redirect[quant.child], quant.child)
    dead = (states >= 0) & (redirect != node_ids)
    kind = jnp.where(dead, DEAD, quant.kind)
    return dataclasses.replace(quant, kind=kind, child=child)
