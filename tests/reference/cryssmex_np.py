"""A vectorised NumPy CrySSMEx with the same rules as ``cryssmex_jax``.

Written from ``docs/cryssmex.md`` §2–§4 and the rules stated in ``cryssmex_jax``'s module
docstrings, independent of its code: float64 arithmetic, ``np.unique`` / ``bincount`` /
``lexsort`` / boolean matrix products, no Python loop over events. Two loops remain, both
by definition sequential: the greedy grouping of the equivalence (docs/cryssmex.md §4: each state in
order of decreasing n(q) joins the first block it is compatible with in full — a loop over
states with a vectorised body), and the DAG descent (a loop over the model vectors of the
current nodes, vectorised over all vectors). Every analysis quantizes from the root (no
incremental leaf bookkeeping as in the compiled version), so the two share no shortcut.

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

    def quantize(self, v: np.ndarray) -> np.ndarray:
        """Λ(v) for all rows of v: nearest model vector (Σ(v − m)², ties to the lowest index)."""
        node = np.zeros(len(v), np.int64)
        while True:
            inner = np.flatnonzero(self.kind[node] == INTERNAL)
            if not len(inner):
                return self.state_of_node()[node]
            nd = node[inner]
            best = np.full(len(inner), np.inf)
            best_c = np.zeros(len(inner), np.int64)
            for j in range(int(self.count[nd].max())):
                has = j < self.count[nd]
                m = np.where(has, self.start[nd] + j, 0)
                d = ((v[inner] - self.vectors[m]) ** 2).sum(axis=1)
                better = has & (d < best)
                best = np.where(better, d, best)
                best_c = np.where(better, self.child[m], best_c)
            node[inner] = best_c


def _runs_count(keys: np.ndarray, weights=None):
    """Unique rows of the int64 key matrix (lexicographic), inverse and (weighted) counts."""
    u, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return u, inv, np.bincount(inv, weights=weights, minlength=len(u))


def _small(c: np.ndarray, n: np.ndarray, m: int, rho: float) -> np.ndarray:
    """Below the floor: c < m or c < ρ·n, the product rounded to float32 (the floor's spec)."""
    return (c < m) | (c.astype(np.float32) < np.float32(rho) * n.astype(np.float32))


def analyze(quant: Quant, s, x, y, sn, m: int = 1, rho: float = 0.0) -> dict:
    """The SSM of the quantization (docs/cryssmex.md §2) with the noise rule's per-row flags and candidates."""
    q, qn = quant.quantize(s), quant.quantize(sn)
    allq = np.concatenate([q, qn])
    _, first = np.unique(allq, return_index=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(allq.max() + 1, np.int32)
    rank[np.unique(allq)[order]] = np.arange(len(order), dtype=np.int32)
    partition = rank[allq].astype(np.int32)
    rows, _, t_count = _runs_count(np.stack([q, x, y, qn], 1).astype(np.int64))
    t_count = t_count.astype(np.int64)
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
        "fingerprint": hashlib.sha256(partition.tobytes()).hexdigest(),
        "rows": rows,
        "count": t_count,
        "noise": noise,
        "n_q": np.bincount(q, minlength=len(quant.live())),
        "phases": phases,
        "weak": weak,
        "n_states": len(quant.live()),
        "n_nondet": int((pair_nt > 1).sum()),
        "n_noise": int(t_count[noise].sum()),
        "sum_nHY": float(nHY.sum()),
        "sum_nHQ": float(nHQ.sum()),
    }


def split(quant: Quant, a: dict, s, x, y, output: bool, chosen: np.ndarray) -> Quant:
    """Split the leaves of the states ``chosen[:, 0]`` on their pairs' events grouped by label
    (every group, however small: the noise rule decides which pairs are split, not how)."""
    label = y if output else a["next_q"]
    sel_x = np.full(a["n_states"], -1)
    sel_x[chosen[:, 0]] = chosen[:, 1]
    ev = np.flatnonzero(sel_x[a["q"]] == x)
    keys, inv, n = _runs_count(np.stack([a["q"][ev], label[ev]], 1).astype(np.int64))
    keep = np.ones(len(n), bool)
    per_state = np.bincount(keys[keep, 0], minlength=a["n_states"])
    keep &= per_state[keys[:, 0]] >= 2
    sums = np.zeros((len(keys), s.shape[1]))
    np.add.at(sums, inv, s[ev])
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


def merge(quant: Quant, block: np.ndarray, order: np.ndarray) -> Quant:
    """Redirect every pointer to a leaf of a block to its best-observed member's leaf."""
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
    return dataclasses.replace(quant, kind=kind, child=target[quant.child])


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
    x, y = np.asarray(x, np.int64), np.asarray(y, np.int64)
    m, rho = min_split_events, min_split_fraction
    quant = Quant.leaf(s.shape[1])
    a = analyze(quant, s, x, y, sn, m, rho)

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
            q1 = split(quant, a, s, x, y, output, cand)
            a1 = analyze(q1, s, x, y, sn, m, rho)
            if a1["fingerprint"] == a["fingerprint"]:
                continue
            any_eff |= kind == "strong"
            block, order = equivalence(a1, merge_mode)
            q2 = merge(q1, block, order)
            a2 = analyze(q2, s, x, y, sn, m, rho)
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
