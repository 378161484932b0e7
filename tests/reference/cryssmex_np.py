"""A vectorised NumPy CrySSMEx with the same rules as ``cryssmex_jax``.

Written from ``docs/cryssmex.md`` §2–§4 and the rules stated in ``cryssmex_jax``'s module
docstrings, independent of its code: float64 arithmetic, ``bincount`` over one integer key
per event (the transitions, a split's groups), ``np.unique`` / ``lexsort`` on the small
per-transition tables, boolean matrix products, no Python loop over events. Two loops remain,
both by definition sequential: the greedy grouping of the equivalence (docs/cryssmex.md §4:
each state in order of decreasing n(q) joins the first block it is compatible with in full — a
loop over states with a vectorised body), and the DAG descent (a loop over the internal nodes
that events are at, vectorised over their events). An analysis continues each event's walk down
the DAG from the leaf the one before it reached: a split only turns leaves into internal nodes
(their events walk on from there) and a merge only redirects pointers to leaves (a merged leaf's
events move to its survivor), so the leaf is the one a walk from the root reaches
(``Quant.quantize``, which the tests compare it with).

Noise rule (``min_split_events`` = m, ``min_split_fraction`` = ρ): the floor of a (state,
input) pair is f = max(m, ρ·n(q, x)) (ρ·n(q, x) as a float32 product). In a pair with several
transitions, a transition (y, q') is noise when n(q, x, y) < f or n(q, x, ·, q') < f, and the
equivalence ignores it. A pair is a strong candidate with two outputs (output phase) or two
next states (next-state phase) of at least f events each, a weak one with two groups otherwise. The run
is deterministic (converged) when no strong candidate is left. Each iteration tries the weak
candidates first (one per phase), accepting one only if it adds no state after the merge (noise-level
evidence may move vectors between states, never create one), then the strong ones. A split
makes a model vector of every group of its pair. m = 1, ρ = 0: no noise, no weak pair (the paper's rule).
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

INTERNAL, LEAF, DEAD = 1, 2, 3


@dataclasses.dataclass
class Quant:
    """Arrays of the CVQ (docs/cryssmex.md §3): node kind/start/count, model vectors and their children."""

    kind: np.ndarray  # int [n_nodes]
    start: np.ndarray  # int [n_nodes]
    count: np.ndarray  # int [n_nodes]
    vectors: np.ndarray  # float64 [n_mv, D]
    child: np.ndarray  # int [n_mv]

    @classmethod
    def leaf(cls, dim: int) -> Quant:
        z = np.zeros(1, np.int64)
        return cls(np.array([LEAF]), z, z.copy(), np.zeros((0, dim)), np.zeros(0, np.int64))

    def live(self) -> np.ndarray:
        return np.flatnonzero(self.kind == LEAF)

    def state_of_node(self) -> np.ndarray:
        s = np.full(len(self.kind), -1)
        s[self.live()] = np.arange(len(self.live()))
        return s

    def descend(self, vt: np.ndarray, node: np.ndarray) -> np.ndarray:
        """Λ's walk down the DAG, continued from each vector's ``node`` to a leaf: at an
        internal node the nearest of its model vectors (Σ(v − m)², ties to the lowest index)
        names the child. ``vt``: the vectors as columns (float64 [D, n]). The leaf of each."""
        node = node.copy()
        at = np.flatnonzero(self.kind[node] == INTERNAL)
        if not len(at):
            return node
        k = node[at]
        if len(self.kind) <= 1 << 16:
            k = k.astype(np.uint16)  # a stable sort of 16-bit keys is a radix sort
        order = np.argsort(k, kind="stable")
        at, k = at[order], k[order]
        begin = np.flatnonzero(k[1:] != k[:-1]) + 1
        todo = list(zip(k[np.r_[0, begin]].tolist(), np.split(at, begin), strict=True))
        while todo:  # one (internal node, its vectors) at a time: a walk over the DAG's nodes
            k, idx = todo.pop()
            first = self.start[k]
            mv = self.vectors[first : first + self.count[k]]
            choice = np.empty(len(idx), np.int64)
            for b in range(0, len(idx), _BLOCK):  # blocks small enough to stay in cache
                cols = vt[:, idx[b : b + _BLOCK]]
                best, arg = None, np.zeros(cols.shape[1], np.int64)
                for j, m in enumerate(mv):
                    d = [c - mj for c, mj in zip(cols, m, strict=True)]
                    for c in d:
                        c *= c
                    d = _row_sum(d)
                    if best is None:
                        best = d
                    else:  # strictly nearer: a tie keeps the lower index
                        arg[d < best] = j
                        np.minimum(best, d, out=best)
                choice[b : b + _BLOCK] = arg
            node[idx] = self.child[first + choice]
            for j in range(len(mv)):
                if self.kind[self.child[first + j]] == INTERNAL:
                    todo.append((self.child[first + j], idx[choice == j]))
        return node

    def quantize(self, v: np.ndarray) -> np.ndarray:
        """Λ(v) for all rows of v: the state of the leaf the walk from the root reaches."""
        vt = np.ascontiguousarray(np.asarray(v, np.float64).T)
        return self.state_of_node()[self.descend(vt, np.zeros(len(v), np.int64))]


_BLOCK = 16384  # vectors per block of the quantization


def _row_sum(cols: list) -> np.ndarray:
    """Σ of the arrays ``cols`` (overwritten) in the order NumPy sums the D entries of a row
    (pairwise, eight accumulators per 8..128 entries), so a distance is bit for bit the
    ``((v - m) ** 2).sum(axis=1)`` of the row layout, whatever D."""
    n = len(cols)
    if n < 8:
        for c in cols[1:]:
            cols[0] += c
        return cols[0]
    if n > 128:
        half = n // 2 - (n // 2) % 8
        total = _row_sum(cols[:half])
        total += _row_sum(cols[half:])
        return total
    acc, rest = cols[:8], n - n % 8
    for i in range(8, rest):
        acc[i % 8] += cols[i]
    for i, j in ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (4, 6), (0, 4)):
        acc[i] += acc[j]
    for c in cols[rest:]:
        acc[0] += c
    return acc[0]


def _distinct(key: np.ndarray, size: int, inverse: bool = True):
    """Sorted distinct values of the int64 ``key`` (all in [0, size)), their counts and (if
    ``inverse``) the position of each key's value among them: a ``bincount`` over the key's
    range when that range is not much larger than the key, a sort otherwise."""
    if size <= 4 * len(key) + (1 << 16):
        n = np.bincount(key, minlength=size)
        u = np.flatnonzero(n)
        if not inverse:
            return u, n[u], None
        pos = np.zeros(size, np.int64)
        pos[u] = np.arange(len(u))
        return u, n[u], pos[key]
    u, inv, n = np.unique(key, return_inverse=True, return_counts=True)
    return u, n, inv.reshape(-1)


def _runs_count(keys: np.ndarray, weights=None):
    """Unique rows of the int64 key matrix (lexicographic), inverse and (weighted) counts."""
    u, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return u, inv, np.bincount(inv, weights=weights, minlength=len(u))


def _small(c: np.ndarray, n: np.ndarray, m: int, rho: float) -> np.ndarray:
    """Below the floor: c < m or c < ρ·n, the product rounded to float32 (the floor's spec)."""
    return (c < m) | (c.astype(np.float32) < np.float32(rho) * n.astype(np.float32))


@dataclasses.dataclass
class Events:
    """The event set: vectors s, s' as columns (float64 [D, n] of float32 values), and each
    event's (x, y) as the rank ``xy`` of the pair among the distinct pairs ``pair_x``,
    ``pair_y`` (lexicographic order)."""

    st: np.ndarray
    x: np.ndarray
    y: np.ndarray
    snt: np.ndarray
    xy: np.ndarray
    pair_x: np.ndarray
    pair_y: np.ndarray

    @classmethod
    def of(cls, s, x, y, sn) -> Events:
        x0, y0 = x.min(initial=0), y.min(initial=0)
        n_y = int(y.max(initial=0) - y0) + 1
        code = (x - x0) * n_y + (y - y0)
        u, _, xy = _distinct(code, int(code.max(initial=0)) + 1)
        st, snt = (np.ascontiguousarray(v.T) for v in (s, sn))
        return cls(st, x, y, snt, xy, u // n_y + x0, u % n_y + y0)


def _first_seen(q: np.ndarray, qn: np.ndarray, present: np.ndarray) -> np.ndarray:
    """The states of ``present`` in order of their first occurrence in (q, qn): blocks of
    doubling size from the start, until every present state has been seen."""
    first = np.full(len(present), -1)
    todo, n, b, size = int(present.sum()), len(q), 0, 1024
    while todo:
        part = q[b : b + size] if b < n else qn[b - n : b - n + size]
        u, i = np.unique(part, return_index=True)
        new = first[u] < 0
        first[u[new]] = b + i[new]
        todo -= int(new.sum())
        b += len(part)
        size *= 2
    seen = np.flatnonzero(first >= 0)
    return seen[np.argsort(first[seen])]


def analyze(quant: Quant, ev: Events, m: int = 1, rho: float = 0.0, start=None) -> dict:
    """The SSM of the quantization (docs/cryssmex.md §2) with the noise rule's per-row flags and
    candidates. ``start``: the nodes (of s, of s') that each event's walk down the DAG
    continues from (module docstring); the root when None."""
    if start is None:
        start = (np.zeros(len(ev.x), np.int64),) * 2
    node, next_node = quant.descend(ev.st, start[0]), quant.descend(ev.snt, start[1])
    q, qn = quant.state_of_node()[node], quant.state_of_node()[next_node]
    n_states, n_xy = len(quant.live()), len(ev.pair_x)
    key = (q * n_xy + ev.xy) * n_states + qn  # (q, x, y, q') in lexicographic order
    u, t_count, _ = _distinct(key, n_states * n_xy * n_states, inverse=False)
    qn_r, rest = u % n_states, u // n_states
    rows = np.stack([rest // n_xy, ev.pair_x[rest % n_xy], ev.pair_y[rest % n_xy], qn_r], 1)
    t_count = t_count.astype(np.int64)
    present = np.zeros(n_states, bool)
    present[rows[:, 0]] = present[rows[:, 3]] = True
    # The partition of all vectors (s then s'), its blocks numbered in order of first occurrence.
    rank = np.empty(n_states, np.int32)
    rank[_first_seen(q, qn, present)] = np.arange(int(present.sum()), dtype=np.int32)
    fingerprint = hashlib.sha256(rank[q].tobytes())
    fingerprint.update(rank[qn].tobytes())
    pairs, pair_of_row, pair_n = _runs_count(rows[:, :2], t_count)
    pair_n = pair_n.astype(np.int64)
    pair_nt = np.bincount(pair_of_row, minlength=len(pairs))

    def groups(col):
        u, g_of_row, g_n = _runs_count(np.stack([pair_of_row, rows[:, col]], 1), t_count)
        g_pair = u[:, 0]
        nh = np.bincount(g_pair, g_n * np.log(pair_n[g_pair] / g_n), minlength=len(pairs))
        n_groups = np.bincount(g_pair, minlength=len(pairs))
        sig = ~_small(g_n, pair_n[g_pair], m, rho)
        n_sig = np.bincount(g_pair, sig, minlength=len(pairs)).astype(np.int64)
        return nh, n_groups, n_sig, g_n[g_of_row]

    nHY, ny, ny_sig, n_y_row = groups(2)
    nHQ, nq, nq_sig, n_q_row = groups(3)
    n_row = pair_n[pair_of_row]
    small = _small(n_y_row, n_row, m, rho) | _small(n_q_row, n_row, m, rho)
    noise = (pair_nt[pair_of_row] > 1) & small
    phases, weak = [], []
    for output, sig, groups_, score in ((True, ny_sig, ny, nHY), (False, nq_sig, nq, nHQ)):
        for lst, g in ((phases, sig), (weak, groups_)):
            c = np.flatnonzero(g > 1) if lst is phases else np.flatnonzero((g > 1) & (sig < 2))
            o = c[np.lexsort((pairs[c, 1], pairs[c, 0], -pair_n[c], -score[c]))]
            if len(o):
                lst.append((output, pairs[o], g[o]))
    return {
        "q": q,
        "next_q": qn,
        "node": node,
        "next_node": next_node,
        "fingerprint": fingerprint.hexdigest(),
        "rows": rows,
        "count": t_count,
        "noise": noise,
        "n_q": np.bincount(rows[:, 0], t_count, minlength=n_states).astype(np.int64),
        "phases": phases,
        "weak": weak,
        "n_states": n_states,
        "n_nondet": int((pair_nt > 1).sum()),
        "n_noise": int(t_count[noise].sum()),
        "sum_nHY": float(nHY.sum()),
        "sum_nHQ": float(nHQ.sum()),
    }


def split(quant: Quant, a: dict, ev: Events, output: bool, chosen: np.ndarray) -> Quant:
    """Split the leaves of the states ``chosen[:, 0]`` on their pairs' events grouped by label
    (every group, however small: the noise rule decides which pairs are split, not how)."""
    label = ev.y if output else a["next_q"]
    sel_x = np.full(a["n_states"], -1)
    sel_x[chosen[:, 0]] = chosen[:, 1]
    idx = np.flatnonzero(sel_x[a["q"]] == ev.x)
    l0 = label[idx].min(initial=0)
    n_label = int(label[idx].max(initial=0) - l0) + 1
    u, n, inv = _distinct(a["q"][idx] * n_label + (label[idx] - l0), a["n_states"] * n_label)
    keys = np.stack([u // n_label, u % n_label + l0], 1)
    keep = np.ones(len(n), bool)
    per_state = np.bincount(keys[keep, 0], minlength=a["n_states"])
    keep &= per_state[keys[:, 0]] >= 2
    # Sums in event order, as np.add.at adds them.
    sums = np.stack([np.bincount(inv, c[idx], minlength=len(u)) for c in ev.st], 1)
    means = (sums / n[:, None])[keep]
    g_state = keys[keep, 0]
    leaves = quant.live()
    n_nodes, n_mv, k = len(quant.kind), len(quant.child), len(g_state)
    kind = np.concatenate([quant.kind, np.full(k, LEAF)])
    start = np.concatenate([quant.start, np.zeros(k, np.int64)])
    count = np.concatenate([quant.count, np.zeros(k, np.int64)])
    split_states, first = np.unique(g_state, return_index=True)
    kind[leaves[split_states]] = INTERNAL
    start[leaves[split_states]] = n_mv + first
    count[leaves[split_states]] = np.bincount(g_state)[split_states]
    return Quant(
        kind,
        start,
        count,
        np.concatenate([quant.vectors, means]),
        np.concatenate([quant.child, n_nodes + np.arange(k)]),
    )


def _conflicts(a: dict, c: np.ndarray, hard: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """bool [Q, Q]: pairs (a, b) that conflict under relation ``c`` (module docstring)."""
    n_q = a["n_states"]
    rows = a["rows"][valid]
    key, key_inv = np.unique(rows[:, 1:3], axis=0, return_inverse=True)
    key_inv = key_inv.reshape(-1)
    xs, x_inv = np.unique(rows[:, 1], return_inverse=True)
    x_inv = x_inv.reshape(-1)
    obs = np.zeros((n_q, len(xs)), bool)
    obs[rows[:, 0], x_inv] = True
    succ = np.zeros((n_q, len(key), n_q), bool)  # b, (x, y), q2
    succ[rows[:, 0], key_inv, rows[:, 3]] = True
    # e[t, b]: b has a row with t's (x, y) whose successor q2 has c[q1(t), q2].
    e = np.einsum("tq,btq->tb", c[rows[:, 3]].astype(np.int64), succ[:, key_inv, :]) > 0
    active = obs[:, x_inv].T  # [t, b]
    viol = (active & ~e) | hard
    one_hot = np.zeros((len(rows), n_q), np.int64)
    one_hot[np.arange(len(rows)), rows[:, 0]] = 1
    v = (one_hot.T @ viol.astype(np.int64)) > 0
    return v | v.T


def _greedy(order: np.ndarray, compat: np.ndarray) -> np.ndarray:
    """Block of each state: in ``order`` each joins the first block it is compatible with in full."""
    block = np.full(len(order), -1)
    n_blocks = 0
    for (
        s
    ) in order:  # sequential by definition (docs/cryssmex.md §4: one deterministic greedy choice)
        member = block >= 0
        bad = np.bincount(block[member], ~compat[s, member], minlength=n_blocks) > 0
        ok = np.flatnonzero(~bad)
        block[s] = ok[0] if len(ok) else n_blocks
        n_blocks += not len(ok)
    return block


def equivalence(a: dict, mode: str) -> np.ndarray:
    """Blocks of equivalent states (greatest fixpoint, one greedy grouping, refinement)."""
    n_q = a["n_states"]
    valid = ~a["noise"]
    rows = a["rows"][valid]
    pair_keys, pair_inv, _ = _runs_count(rows[:, :2])
    n_rows_pair = np.bincount(pair_inv)
    n_out_pair = np.bincount(np.unique(np.stack([pair_inv, rows[:, 2]], 1), axis=0)[:, 0])
    nd = np.zeros((n_q, rows[:, 1].max() + 1 if len(rows) else 1), bool)
    if mode == "deterministic":
        nd[pair_keys[:, 0], pair_keys[:, 1]] = n_rows_pair > 1
    elif mode == "output":
        nd[pair_keys[:, 0], pair_keys[:, 1]] = n_out_pair > 1
    obs_x = np.zeros_like(nd)
    obs_x[rows[:, 0], rows[:, 1]] = True
    t_x, t_q = rows[:, 1], rows[:, 0]
    hard = (
        obs_x[:, t_x].T
        & (nd[:, t_x].T | nd[t_q, t_x][:, None])
        & (np.arange(n_q)[None, :] != t_q[:, None])
    )
    compat = np.ones((n_q, n_q), bool)
    while True:
        new = compat & ~_conflicts(a, compat, hard, valid)
        if (new == compat).all():
            break
        compat = new
    order = np.lexsort((np.arange(n_q), -a["n_q"]))
    block = _greedy(order, compat)
    while True:
        same = block[:, None] == block[None, :]
        agree = same & ~_conflicts(a, same, hard, valid)
        new = _greedy(order, agree)
        if new.max() == block.max():
            return new, order
        block = new


def merge(quant: Quant, block: np.ndarray, order: np.ndarray):
    """Redirect every pointer to a leaf of a block to its best-observed member's leaf: the
    quantizer, and the node each node's events reach in it (a merged leaf's: its survivor)."""
    leaves = quant.live()
    pos = np.empty(len(order), np.int64)
    pos[order] = np.arange(len(order))
    first = np.full(block.max() + 1, len(order))
    np.minimum.at(first, block, pos)
    keep = leaves[order[first[block]]]  # survivor leaf of each state
    target = np.arange(len(quant.kind))
    target[leaves] = keep
    kind = quant.kind.copy()
    kind[leaves[keep != leaves]] = DEAD
    return dataclasses.replace(quant, kind=kind, child=target[quant.child]), target


def candidates(phases: list, mode: str, limit: int, fallback: bool):
    out = []
    for output, pairs, _sig in phases if fallback else phases[:1]:
        singles = [pairs[i : i + 1] for i in range(len(pairs))]
        if mode == "weakest":
            out += [(output, c) for c in singles[:limit]]
            continue
        _, first = np.unique(pairs[:, 0], return_index=True)
        first = np.sort(first)
        both = [pairs[first]] + [c for i, c in enumerate(singles) if [i] != first.tolist()]
        out += [(output, c) for c in both[:limit]]
    return out


# The settings of ``cx.ExtractConfig`` that the reference implements (same names, same meaning).
CONFIG_FIELDS = {
    "split": "split_mode",
    "merge": "merge_mode",
    "patience": "patience",
    "max_iterations": "max_iterations",
    "max_states": "max_states",
    "max_split_tries": "max_split_tries",
    "min_split_events": "min_split_events",
    "min_split_fraction": "min_split_fraction",
    "next_state_fallback": "next_state_fallback",
}


def extract_with(cfg, s, x, y, sn):
    """:func:`extract` with the settings of ``cfg`` (any object with ``cx.ExtractConfig``'s
    attribute names), so a comparison always runs both extractors on the same settings."""
    return extract(s, x, y, sn, **{arg: getattr(cfg, f) for f, arg in CONFIG_FIELDS.items()})


def extract(
    s,
    x,
    y,
    sn,
    *,
    split_mode="all",
    merge_mode="output",
    patience=20,
    max_iterations=200,
    max_states=500,
    max_split_tries=64,
    min_split_events=1,
    min_split_fraction=0.0,
    next_state_fallback=True,
):
    """(quantizer, analysis, stop reason, history [(iteration, |Q|, ΣnH_Y, ΣnH_Q, #nondet, noise)])."""
    # The event set's vectors are float32 (as ``cx.Events`` stores them), computed on in float64.
    # Rounding float64 input here keeps a caller from racing the two on different data: the
    # benchmark once gave the reference the simulator's float64 poses, whose group means (k
    # copies of one resting pose) are inexact, and the two parted on the paper's events.
    s = np.asarray(s, np.float32).astype(np.float64)
    sn = np.asarray(sn, np.float32).astype(np.float64)
    ev = Events.of(s, np.asarray(x, np.int64), np.asarray(y, np.int64), sn)
    m, rho = min_split_events, min_split_fraction
    quant = Quant.leaf(s.shape[1])
    a = analyze(quant, ev, m, rho)

    def rec(i, a):
        return (i, a["n_states"], a["sum_nHY"], a["sum_nHQ"], a["n_nondet"], a["n_noise"])

    history, seen = [rec(0, a)], [a["fingerprint"]]
    iteration, best, since = 0, a["n_states"], 0
    while True:
        if not a["phases"]:
            reason = "deterministic"
            break
        if a["n_states"] > max_states:
            reason = "exploded"
            break
        if since >= patience:
            reason = "patience"
            break
        if iteration >= max_iterations:
            reason = "max_iterations"
            break
        accepted, any_eff = None, False
        strong = candidates(a["phases"], split_mode, max_split_tries, next_state_fallback)
        weak = candidates(a["weak"], split_mode, 1, next_state_fallback)  # one try per phase
        for kind, (output, cand) in [("weak", c) for c in weak] + [("strong", c) for c in strong]:
            q1 = split(quant, a, ev, output, cand)
            a1 = analyze(q1, ev, m, rho, (a["node"], a["next_node"]))
            if a1["fingerprint"] == a["fingerprint"]:
                continue
            any_eff |= kind == "strong"
            block, order = equivalence(a1, merge_mode)
            q2, moved = merge(q1, block, order)
            a2 = analyze(q2, ev, m, rho, (moved[a1["node"]], moved[a1["next_node"]]))
            if a2["fingerprint"] in seen:
                continue
            if kind == "weak" and a2["n_states"] > a["n_states"]:
                continue  # a split on noise-level evidence may move vectors, never add a state
            accepted = (q2, a2)
            break
        if accepted is None:
            reason = "split undone by merge" if any_eff else "no split possible"
            break
        quant, a = accepted
        iteration += 1
        seen.append(a["fingerprint"])
        best, since = (a["n_states"], 0) if a["n_states"] > best else (best, since + 1)
        history.append(rec(iteration, a))
    return quant, a, reason, history
