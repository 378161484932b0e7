"""The quantizer's distance and its two descents: the extraction's one-level ``nearest_child``
and the full walk ``Machine.quantize`` runs must name the same child for every vector."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cryssmex_jax import _quantizer as Qz


def _sequential_sq_dist(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Σ_d (v − m)² in float32, one rounding per operation, d in order (no fused multiply-add)."""
    diff = (v - m).astype(np.float32)
    total = diff[:, 0] * diff[:, 0]
    for k in range(1, v.shape[1]):
        total = total + diff[:, k] * diff[:, k]
    return total


def test_sq_dist_is_the_sequential_float32_sum():
    """The same bits as one rounding per operation, whatever D: no term contracted into a fused
    multiply-add (which XLA does or not depending on how the sum is fused)."""
    rng = np.random.default_rng(0)
    for d in (2, 6, 11):
        v = rng.normal(size=(4096, d)).astype(np.float32)
        m = rng.normal(size=d).astype(np.float32)
        got = jax.jit(lambda vt, mt: Qz.sq_dist(vt, mt))(v.T.copy(), np.repeat(m[:, None], 4096, 1))
        np.testing.assert_array_equal(np.asarray(got), _sequential_sq_dist(v, m))


def test_model_distance_is_the_same_sum_unrolled_and_as_a_loop():
    """Both paths of ``model_distance`` (the unrolled expression over 1-D tables, the loop over
    the features of the array) give the sequential float32 sum, bit for bit, on both sides of
    ``UNROLL_FEATURES``; ``feature_tables`` picks the path by D."""
    rng = np.random.default_rng(2)
    for d in (6, Qz.UNROLL_FEATURES + 5):
        v = rng.normal(size=(2048, d)).astype(np.float32)
        mv = rng.normal(size=(7, d)).astype(np.float32)
        m = rng.integers(0, 7, size=2048).astype(np.int32)
        expect = _sequential_sq_dist(v, mv[m])
        vt, table = jnp.asarray(v.T.copy()), jnp.asarray(mv)
        columns = [table[:, k] for k in range(d)]
        for tables in (columns, table):
            got = jax.jit(lambda vt, t, m: Qz.model_distance(vt, t, m))(vt, tables, m)
            np.testing.assert_array_equal(np.asarray(got), expect)
        assert isinstance(Qz.feature_tables(table), list) == (d <= Qz.UNROLL_FEATURES)


def _one_level_quantizer(rng, counts: list[int], dim: int) -> Qz.Quantizer:
    """Internal nodes 0 .. len(counts) - 1 with ``counts[i]`` model vectors each, every child a
    fresh leaf; the model vectors of node 1 repeat (exact ties)."""
    n_int, n_mv = len(counts), sum(counts)
    cap = n_int + n_mv + 1
    kind = np.zeros(cap, np.int32)
    kind[:n_int] = Qz.INTERNAL
    kind[n_int : n_int + n_mv] = Qz.LEAF
    start = np.zeros(cap, np.int32)
    start[:n_int] = np.concatenate([[0], np.cumsum(counts)[:-1]])
    count = np.zeros(cap, np.int32)
    count[:n_int] = counts
    vectors = np.zeros((cap, dim), np.float32)
    vectors[:n_mv] = rng.normal(size=(n_mv, dim))
    vectors[start[1] : start[1] + counts[1]] = vectors[start[1]]  # all equal: ties
    child = np.zeros(cap, np.int32)
    child[:n_mv] = np.arange(n_int, n_int + n_mv)
    return Qz.Quantizer(
        kind=jnp.asarray(kind),
        mv_start=jnp.asarray(start),
        mv_count=jnp.asarray(count),
        vectors=jnp.asarray(vectors),
        child=jnp.asarray(child),
        n_nodes=jnp.asarray(n_int + n_mv, jnp.int32),
        n_mv=jnp.asarray(n_mv, jnp.int32),
    )


@pytest.mark.parametrize("dim", [5, Qz.UNROLL_FEATURES + 3])
def test_nearest_child_is_the_walk_one_level_down(dim):
    """Nodes with 1, 3 and 8 model vectors (the unrolled pass) and 9 and 20 (the loop beyond it),
    exact ties, rows already at leaves and rows that are not live: ``nearest_child`` names the
    child the full walk reaches and the NumPy argmin (ties to the lowest index) picks; the
    others keep their node. With the features unrolled (D = 5) and in a loop (D above
    ``UNROLL_FEATURES``)."""
    rng = np.random.default_rng(1)
    counts, n = [3, 9, 1, Qz.UNROLL, 20], 3000
    quant = _one_level_quantizer(rng, counts, dim)
    v = rng.normal(size=(n, dim)).astype(np.float32)
    cap = quant.capacity
    node = rng.integers(0, len(counts) + 4, size=n).astype(np.int32)  # some at leaves
    live = rng.random(n) < 0.9
    got = jax.jit(Qz.nearest_child, static_argnames=("max_children", "chunk"))(
        quant, jnp.asarray(v.T.copy()), jnp.asarray(node), jnp.asarray(live), max(counts), 256
    )
    walk = Qz.quantize_nodes(quant, jnp.asarray(v), 512, start=jnp.asarray(node))
    start, count = np.asarray(quant.mv_start), np.asarray(quant.mv_count)
    kind, child, mv = np.asarray(quant.kind), np.asarray(quant.child), np.asarray(quant.vectors)
    expect = node.copy()
    for i in np.flatnonzero(live & (kind[node] == Qz.INTERNAL)):
        p = node[i]
        d = _sequential_sq_dist(
            np.repeat(v[i : i + 1], count[p], 0), mv[start[p] : start[p] + count[p]]
        )
        expect[i] = child[start[p] + int(np.argmin(d))]  # argmin: the first of equal minima
    np.testing.assert_array_equal(np.asarray(got), expect)
    np.testing.assert_array_equal(np.asarray(walk)[live], expect[live])
    assert cap > max(expect)
    # Exact ties at node 1 go to its first model vector's child.
    tied = live & (node == 1)
    assert tied.any() and np.all(expect[tied] == child[start[1]])
