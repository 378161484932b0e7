"""A slow, plain-NumPy/Python CrySSMEx with the same rules as ``cryssmex_jax`` (for the tests).

Written from ``docs/cryssmex.md`` §2–§4 and the module docstrings of
``cryssmex_jax._extract`` / ``_equivalence`` / ``_quantizer``: dictionaries,
sets and Python loops, float64 arithmetic, no JAX. The compiled version must
give the same states, counts and history on every test case.
"""

from __future__ import annotations

import hashlib
import math
from collections import Counter, defaultdict

import numpy as np

FREE, INTERNAL, LEAF, DEAD = 0, 1, 2, 3


class RefQuantizer:
    def __init__(self, dim: int):
        self.kind = [LEAF]
        self.mv_start = [0]
        self.mv_count = [0]
        self.vectors: list[np.ndarray] = []
        self.child: list[int] = []
        self.dim = dim

    def copy(self) -> RefQuantizer:
        c = RefQuantizer(self.dim)
        c.kind, c.mv_start, c.mv_count = list(self.kind), list(self.mv_start), list(self.mv_count)
        c.vectors, c.child = list(self.vectors), list(self.child)
        return c

    def live_leaves(self) -> list[int]:
        return [i for i, k in enumerate(self.kind) if k == LEAF]

    def quantize(self, vectors: np.ndarray) -> np.ndarray:
        state_of = {node: s for s, node in enumerate(self.live_leaves())}
        mv = np.asarray(self.vectors, np.float64).reshape(-1, self.dim)
        out = np.empty(len(vectors), np.int64)
        for i, v in enumerate(np.asarray(vectors, np.float64)):
            node = 0
            while self.kind[node] == INTERNAL:
                a, k = self.mv_start[node], self.mv_count[node]
                d = ((mv[a : a + k] - v) ** 2).sum(axis=1)
                node = self.child[a + int(np.argmin(d))]
            out[i] = state_of[node]
        return out


def analyze(quant: RefQuantizer, s, x, y, sn) -> dict:
    q = quant.quantize(s)
    qn = quant.quantize(sn)
    allq = np.concatenate([q, qn])
    relabel: dict[int, int] = {}
    for v in allq.tolist():
        relabel.setdefault(v, len(relabel))
    partition = np.asarray([relabel[v] for v in allq.tolist()], np.int32)
    trans = Counter(zip(q.tolist(), x.tolist(), y.tolist(), qn.tolist(), strict=True))
    pairs: dict[tuple[int, int], Counter] = defaultdict(Counter)
    for (a, b, c, d), n in trans.items():
        pairs[(a, b)][(c, d)] += n
    stats = {}
    for (a, b), cnt in pairs.items():
        n = sum(cnt.values())
        ys, qs = Counter(), Counter()
        for (c, d), k in cnt.items():
            ys[c] += k
            qs[d] += k
        stats[(a, b)] = {
            "n": n,
            "nHY": sum(k * math.log(n / k) for k in ys.values()),
            "nHQ": sum(k * math.log(n / k) for k in qs.values()),
            "ny": len(ys),
            "nq": len(qs),
            "nt": len(cnt),
        }
    phases = []
    for output, count, score in ((True, "ny", "nHY"), (False, "nq", "nHQ")):
        cands = [p for p, v in stats.items() if v[count] > 1]
        cands.sort(key=lambda p, sc=score: (-stats[p][sc], -stats[p]["n"], p[0], p[1]))
        if cands:
            phases.append((output, cands))
    n_q = Counter(q.tolist())
    return {
        "q": q,
        "next_q": qn,
        "fingerprint": hashlib.sha256(partition.tobytes()).hexdigest(),
        "trans": dict(sorted(trans.items())),
        "stats": stats,
        "phases": phases,
        "n_q": n_q,
        "n_states": len(quant.live_leaves()),
        "n_nondet": sum(v["nt"] > 1 for v in stats.values()),
        "sum_nHY": sum(v["nHY"] for v in stats.values()),
        "sum_nHQ": sum(v["nHQ"] for v in stats.values()),
    }


def split(quant: RefQuantizer, a: dict, s, x, y, output: bool, pairs) -> RefQuantizer:
    quant = quant.copy()
    leaves = quant.live_leaves()
    groups: dict[tuple[int, int], list[int]] = defaultdict(list)
    chosen = dict(pairs)
    label = y if output else a["next_q"]
    for i, (qi, xi) in enumerate(zip(a["q"].tolist(), x.tolist(), strict=True)):
        if chosen.get(qi) == xi:
            groups[(qi, int(label[i]))].append(i)
    for qs in sorted(chosen):
        mine = sorted(k for k in groups if k[0] == qs)
        node = leaves[qs]
        quant.kind[node] = INTERNAL
        quant.mv_start[node] = len(quant.vectors)
        quant.mv_count[node] = len(mine)
        for key in mine:
            quant.vectors.append(np.asarray(s[groups[key]], np.float64).mean(axis=0))
            quant.child.append(len(quant.kind))
            quant.kind.append(LEAF)
            quant.mv_start.append(0)
            quant.mv_count.append(0)
    return quant


def _conflicts(states, rows, c, hard):
    """(a, b) pairs that conflict under relation c (dict-of-sets rows[(q, x)] = {(y, q')})."""
    bad = set()
    for a in states:
        for b in states:
            if a == b:
                continue
            for xa, ra in rows[a].items():
                if xa not in rows[b]:
                    continue
                rb = rows[b][xa]
                if hard(a, xa) or hard(b, xa):
                    bad.add((a, b))
                    break
                ok = all(any(yb == ya and c(q1, q2) for yb, q2 in rb) for ya, q1 in ra) and all(
                    any(ya == yb and c(q1, q2) for ya, q1 in ra) for yb, q2 in rb
                )
                if not ok:
                    bad.add((a, b))
                    break
    return bad


def _greedy(order, compat):
    blocks: list[list[int]] = []
    blk = {}
    for s in order:
        for b, members in enumerate(blocks):
            if all(compat(s, m) for m in members):
                members.append(s)
                blk[s] = b
                break
        else:
            blk[s] = len(blocks)
            blocks.append([s])
    return blk, blocks


def equivalence(a: dict, mode: str):
    n = a["n_states"]
    states = list(range(n))
    rows: dict[int, dict[int, set]] = {q: {} for q in states}
    for q, x, y, qn in a["trans"]:
        rows[q].setdefault(x, set()).add((y, qn))

    def nd(q, x):
        r = rows[q][x]
        if mode == "support":
            return False
        if mode == "deterministic":
            return len(r) > 1
        return len({y for y, _ in r}) > 1

    compat = {(p, r) for p in states for r in states}
    while True:
        bad = _conflicts(states, rows, lambda p, r, c=compat: (p, r) in c, nd)
        new = compat - bad
        if new == compat:
            break
        compat = new
    order = sorted(states, key=lambda q: (-a["n_q"].get(q, 0), q))
    blk, blocks = _greedy(order, lambda p, r: (p, r) in compat)
    while True:
        same = lambda p, r, blk=blk: blk[p] == blk[r]  # noqa: E731
        bad = _conflicts(states, rows, same, nd)
        blk2, blocks2 = _greedy(order, lambda p, r, b=bad, s=same: s(p, r) and (p, r) not in b)
        changed = len(blocks2) != len(blocks)
        blk, blocks = blk2, blocks2
        if not changed:
            break
    return blk, blocks


def merge(quant: RefQuantizer, blocks: list[list[int]]) -> RefQuantizer:
    quant = quant.copy()
    leaves = quant.live_leaves()
    target = {}
    for members in blocks:
        keep = leaves[members[0]]
        for m in members:
            target[leaves[m]] = keep
    for j, c in enumerate(quant.child):
        quant.child[j] = target.get(c, c)
    for node, keep in target.items():
        if node != keep:
            quant.kind[node] = DEAD
    return quant


def candidates(a: dict, mode: str, limit: int):
    out = []
    for output, cands in a["phases"]:
        singles = [[p] for p in cands]
        if mode == "weakest":
            out += [(output, c) for c in singles[:limit]]
            continue
        seen, first = set(), []
        for p in cands:
            if p[0] not in seen:
                seen.add(p[0])
                first.append(p)
        both = [first] + [c for c in singles if c != first]
        out += [(output, c) for c in both[:limit]]
    return out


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
):
    """Returns (quantizer, analysis, stop_reason, history[(iteration, n_states, nHY, nHQ, n_nondet)])."""
    s, sn = np.asarray(s, np.float64), np.asarray(sn, np.float64)
    x, y = np.asarray(x), np.asarray(y)
    quant = RefQuantizer(s.shape[1])
    a = analyze(quant, s, x, y, sn)
    history = [(0, a["n_states"], a["sum_nHY"], a["sum_nHQ"], a["n_nondet"])]
    seen = [a["fingerprint"]]
    iteration, best, since = 0, a["n_states"], 0
    while True:
        if a["n_nondet"] == 0:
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
        for output, cand in candidates(a, split_mode, max_split_tries):
            q1 = split(quant, a, s, x, y, output, cand)
            a1 = analyze(q1, s, x, y, sn)
            if a1["fingerprint"] == a["fingerprint"]:
                continue
            any_eff = True
            _, blocks = equivalence(a1, merge_mode)
            q2 = merge(q1, blocks)
            a2 = analyze(q2, s, x, y, sn)
            if a2["fingerprint"] in seen:
                continue
            accepted = (q2, a2)
            break
        if accepted is None:
            reason = "split undone by merge" if any_eff else "no split possible"
            break
        quant, a = accepted
        iteration += 1
        seen.append(a["fingerprint"])
        if a["n_states"] > best:
            best, since = a["n_states"], 0
        else:
            since += 1
        history.append((iteration, a["n_states"], a["sum_nHY"], a["sum_nHQ"], a["n_nondet"]))
    return quant, a, reason, history
