"""Acquisition: which candidate pushes to record next (information gain, uncertainty, controls).

**Information gain** (``information_gain_batch``), in nats. Each (state q, symbol x) pair of a
machine has a Dirichlet posterior over its joint outcome k = (output y, next state q')::

    α_{q,x}(k) = n(q, x, k) + α0 · π_q(k)

with ``n`` the transition counts of the training pushes on the machine's quantizer and ``π_q``
the back-off distribution of the pair (``experiments.evaluate.state_backoff``: the state's own
rows over every input; the rows of all states for a state without any), so an unseen pair is
as uncertain as its state's outputs are, never "maximal". One more draw of the pair tells
``I(α) = H(ᾱ) − ψ(A + 1) + Σ_k ᾱ_k ψ(α_k + 1)`` (ᾱ = α / A, A = Σ α) about its parameters (the
mutual information of a Dirichlet–categorical draw). A candidate starts from its own recorded
first frame (start pose, finger, motor command: ``Λ(s_0)``), and the machine's open-loop belief
``b_t`` along its input symbols says how likely it visits each pair, so its gain is
``Σ_t Σ_q b_t(q) I(α_{q,x_t})`` plus the same for its final state's outcome class (a Dirichlet
over ``mp.OUTCOMES`` per final state, prior shape the training outcome distribution). The gain
is averaged over a committee of count tables (the training pushes, then bootstrap resamples of
them, all on the round's quantizer).

The batch is greedy (BatchBALD-style): after each pick the posteriors take the pick's expected
draws (``A += b``, ᾱ kept), so a second copy of one action gains less than the first. Ties (to
1e-9 nats) go to the least represented (start position, speed) cell, then the seeded priority.

**Uncertainty** (``action_uncertainty``; for comparison): ``U = U_y / T + U_o``, the expected
entropy of one predicted output step (``cx.action_uncertainty`` over the push's T steps,
unobserved transitions at ``log|Y|``) plus that of the predicted outcome class through
``experiments.evaluate.outcome_table`` (over the final state crossed with the labels shown under
the ``"label_set"`` readout), unknown final states at ``log|O|``.

**Controls** (``select_batch``): ``random`` a seeded uniform draw; ``stratified`` one pick at a
time among the candidates whose (start position, speed) cell, then start position, then speed
has the fewest training pushes so far, ties by a seeded priority; ``farthest`` the candidate
farthest (Euclidean, z-scored motor features) from every training push and earlier pick. With
``[active] balance_speeds`` every rule picks an equal share of each speed.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import sparse
from scipy.special import digamma

import cryssmex_jax as cx
from experiments.evaluate import state_backoff
from experiments.evaluate.forward import point
from experiments.evaluate.outcome import LabelSets

__all__ = [
    "STRATEGIES",
    "TIE_DECIMALS",
    "Committee",
    "action_uncertainty",
    "committee_of",
    "dirichlet_information",
    "information_gain_batch",
    "select_batch",
]

TIE_DECIMALS = 9  # scores equal to 1e-9 nats count as ties
STRATEGIES = ("information_gain", "uncertainty", "random", "stratified", "farthest")


def _entropy(p: np.ndarray) -> np.ndarray:
    """Entropy (nats) over the last axis of rows that sum to 1 (or to 0: entropy 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(p > 0, p * np.log(p), 0.0).sum(axis=-1)


def action_uncertainty(
    machine: cx.Machine,
    starts: np.ndarray,
    inputs: np.ndarray,
    p_o: np.ndarray,
    sets: LabelSets | None = None,
    prediction: cx.PredictResult | None = None,
) -> np.ndarray:
    """``U`` (module docstring) of N candidates: starts float[N, D], inputs int[N, T] (-1 padding),
    p_o float[Q, O] the ``outcome_table`` of the training pushes -> float64[N] nats. With
    ``sets`` (the ``"label_set"`` outcome readout, ``evaluate.outcome``) ``p_o`` is the table
    [Q · n, O] over (final state, label set) and the open loop runs over the machine crossed
    with that monitor (its outputs and masses are the machine's own). ``prediction``: the
    caller's ``cx.predict(machine, starts, inputs, pose=False, unseen="no_mass")``, if it has
    one (else it is made here)."""
    xs = np.asarray(inputs, np.int64)
    length = (xs >= 0).sum(axis=1)
    if np.any(length == 0):
        raise ValueError("action_uncertainty: a candidate has no input step")
    p = prediction
    if p is None:
        p = cx.predict(machine, starts, xs, pose=False, unseen="no_mass")
    u_y = p.uncertainty(xs) / length
    rows = np.arange(len(xs))
    if sets is None:
        state_probs, mass = p.state_probs, p.mass
    else:
        q0 = np.asarray(machine.quantize(np.ascontiguousarray(starts)), np.int64)
        b0 = sets.start(point(q0, machine.n_states))
        crossed = sets.crossed(machine.transitions)
        _, state_probs, mass = cx.forward(crossed, b0, xs, n_outputs=machine.n_outputs)
    b_t = state_probs[rows, length - 1]  # [N, Q] normalised belief after the last step
    m_t = mass[rows, length - 1]  # [N]
    known = p_o.sum(axis=1) > 0
    b_known = b_t * known[None, :]
    k = b_known.sum(axis=1)
    po = np.divide(
        b_known @ p_o, k[:, None], out=np.zeros((len(xs), p_o.shape[1])), where=k[:, None] > 0
    )
    m = m_t * k
    u_o = m * _entropy(po) + (1.0 - m) * math.log(p_o.shape[1])
    return u_y + np.where(np.abs(u_o) < 1e-12, 0.0, u_o)


# --------------------------------------------------------------------------- information gain


def dirichlet_information(mean: np.ndarray, segment: np.ndarray, total: np.ndarray) -> np.ndarray:
    """``I(α)`` (module docstring) of P Dirichlets given as their means ``mean`` float[K]
    (category entries, each Dirichlet's entries contiguous, summing to 1), ``segment`` int[K]
    (the Dirichlet of each entry, 0..P-1 ascending) and ``total`` float[P] (A = Σ α)
    -> float64[P] nats, >= 0."""
    a = mean * total[segment]
    with np.errstate(divide="ignore", invalid="ignore"):
        term = np.where(mean > 0, mean * (digamma(a + 1.0) - np.log(mean)), 0.0)
    per = np.bincount(segment, weights=term, minlength=len(total))
    return np.maximum(per - digamma(total + 1.0), 0.0)


@dataclasses.dataclass
class Committee:
    """The Dirichlet posteriors of ``M`` count tables on one quantizer, with each candidate's
    expected visits (sparse ``[C, P]`` per member: pairs ``q * A + a`` of the alphabet's a-th
    symbol; outcomes ``[C, Q]`` the final-state belief). ``total`` / ``out_total`` change as the
    greedy batch adds its picks' expected draws."""

    mean: list[np.ndarray]
    segment: list[np.ndarray]
    total: list[np.ndarray]
    visits: list[sparse.csr_matrix]
    out_mean: list[np.ndarray]  # [Q, O] per member
    out_total: list[np.ndarray]  # [Q]
    finals: list[np.ndarray]  # [C, Q]

    def gains(self) -> np.ndarray:
        """float64[C]: every candidate's information gain, averaged over the members."""
        out = 0.0
        for m in range(len(self.mean)):
            i_pair = dirichlet_information(self.mean[m], self.segment[m], self.total[m])
            om = self.out_mean[m]
            q, o = np.nonzero(np.ones_like(om, bool))
            i_out = dirichlet_information(om[q, o], q, self.out_total[m])
            out = out + self.visits[m] @ i_pair + self.finals[m] @ i_out
        return np.asarray(out, np.float64) / len(self.mean)

    def take(self, c: int) -> None:
        """Add candidate ``c``'s expected draws to every member's posteriors."""
        for m in range(len(self.mean)):
            row = self.visits[m].getrow(c)
            self.total[m][row.indices] += row.data
            self.out_total[m] += self.finals[m][c]


def _step_rows(q_seqs: list[np.ndarray], seqs) -> tuple[np.ndarray, ...]:
    """(push, q, x, y, q') int arrays of every recorded step."""
    push, q, x, y, nq = [], [], [], [], []
    for i, (qs, xs, ys) in enumerate(zip(q_seqs, seqs.inputs, seqs.outputs, strict=True)):
        n = len(xs)
        push.append(np.full(n, i))
        q.append(qs[:n])
        x.append(np.asarray(xs, np.int64))
        y.append(np.asarray(ys, np.int64))
        nq.append(qs[1 : n + 1])
    return tuple(np.concatenate(v).astype(np.int64) for v in (push, q, x, y, nq))


def _dirichlets(
    counts: cx.Transitions, alphabet: np.ndarray, n_states: int, alpha0: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, cx.Transitions]:
    """Per pair p = q * |alphabet| + a of every state and symbol: the posterior's (mean, segment,
    total) entries (module docstring) and the back-off table the candidates' paths run through."""
    table = state_backoff(counts, alphabet)
    n_a = len(alphabet)
    # prior shape: the state's rows over all inputs (every state's for a state without rows)
    marg = cx.Transitions.from_rows(
        counts.q, np.zeros(len(counts), np.int64), counts.y, counts.next_q, counts.count
    )
    all_rows = cx.Transitions.from_rows(
        np.zeros(len(counts), np.int64), np.zeros(len(counts), np.int64), counts.y,
        counts.next_q, counts.count,
    )  # fmt: skip
    n_y = int(counts.y.max(initial=0)) + 1
    n_k = n_y * n_states
    prior = np.zeros((n_states, n_k))
    np.add.at(prior, (marg.q, marg.y * n_states + marg.next_q), marg.prob)
    glob = np.zeros(n_k)
    np.add.at(glob, all_rows.y * n_states + all_rows.next_q, all_rows.prob)
    prior[prior.sum(axis=1) == 0] = glob
    # observed counts of every pair
    pair = counts.q * n_a + np.searchsorted(alphabet, counts.x)
    cat = counts.y * n_states + counts.next_q
    # entries: the prior's support of the pair's state plus the observed categories
    pq, pk = np.nonzero(prior > 0)  # per state
    n_pairs = n_states * n_a
    seg_prior = (pq[:, None] * n_a + np.arange(n_a)[None, :]).reshape(-1)
    k_prior = np.repeat(pk, n_a)
    a_prior = alpha0 * np.repeat(prior[pq, pk], n_a)
    seg = np.concatenate([seg_prior, pair])
    kk = np.concatenate([k_prior, cat])
    val = np.concatenate([a_prior, counts.count.astype(np.float64)])
    key = seg * n_k + kk
    uniq, inv = np.unique(key, return_inverse=True)
    alpha = np.bincount(inv.reshape(-1), weights=val, minlength=len(uniq))
    segment = uniq // n_k
    total = np.bincount(segment, weights=alpha, minlength=n_pairs)
    mean = alpha / total[segment]
    return mean, segment, total, table


def committee_of(
    machine: cx.Machine,
    train,
    starts: np.ndarray,
    inputs: np.ndarray,
    outcomes: np.ndarray,
    n_outcomes: int,
    n_outputs: int,
    *,
    members: int,
    alpha0: float,
    gen: np.random.Generator,
) -> Committee:
    """The :class:`Committee` of ``members`` count tables for candidates ``starts`` float[C, D] /
    ``inputs`` int[C, T] (-1 padding), all in the units ``machine.quantize`` takes, as
    ``train`` (Sequences of the training pushes, with ``outcomes`` int[B] their outcome class).
    Member 0 counts the training pushes, the others bootstrap resamples of them (``gen``)."""
    n_q = machine.n_states
    q_seqs = [np.asarray(machine.quantize(np.asarray(s)), np.int64) for s in train.states]
    push, q, x, y, nq = _step_rows(q_seqs, train)
    x_c = np.asarray(inputs, np.int64)
    alphabet = np.unique(np.concatenate([x, x_c[x_c >= 0]]))
    n_a = len(alphabet)
    q0 = np.asarray(machine.quantize(np.asarray(starts)), np.int64)
    final_q = np.asarray([qs[len(s) - 1] for qs, s in zip(q_seqs, train.states, strict=True)])
    length = (x_c >= 0).sum(axis=1)
    b0 = np.zeros((len(x_c), n_q))
    b0[np.arange(len(x_c)), q0] = 1.0
    out_prior = np.bincount(np.asarray(outcomes, np.int64), minlength=n_outcomes).astype(float)
    out_prior /= max(out_prior.sum(), 1.0)
    com = Committee([], [], [], [], [], [], [])
    n_train = len(train)
    for m in range(members):
        w = (
            np.ones(n_train, np.int64)
            if m == 0
            else np.bincount(gen.integers(0, n_train, n_train), minlength=n_train)
        )
        counts = cx.Transitions.from_rows(q, x, y, nq, w[push])
        mean, segment, total, table = _dirichlets(counts, alphabet, n_q, alpha0)
        _, st_p, mass = cx.forward(table, b0, x_c, n_outputs=n_outputs)
        # belief before step t: the start for t = 0, then the belief after step t - 1
        before = np.concatenate([b0[:, None, :], st_p[:, :-1]], axis=1)
        run = np.concatenate([np.ones((len(x_c), 1)), mass[:, :-1]], axis=1)
        weight = before * run[:, :, None] * (x_c >= 0)[:, :, None]  # [C, T, Q]
        c_i, t_i, q_i = np.nonzero(weight > 1e-12)
        a_i = np.searchsorted(alphabet, x_c[c_i, t_i])
        visits = sparse.csr_matrix(
            (weight[c_i, t_i, q_i], (c_i, q_i * n_a + a_i)), shape=(len(x_c), n_q * n_a)
        )
        last = np.maximum(length - 1, 0)
        finals = st_p[np.arange(len(x_c)), last] * mass[np.arange(len(x_c)), last][:, None]
        n_o = np.zeros((n_q, n_outcomes))
        np.add.at(n_o, (final_q, np.asarray(outcomes, np.int64)), w.astype(float))
        a_o = n_o + alpha0 * out_prior[None, :]
        com.mean.append(mean)
        com.segment.append(segment)
        com.total.append(total.copy())
        com.visits.append(visits)
        com.out_mean.append(a_o / a_o.sum(axis=1, keepdims=True))
        com.out_total.append(a_o.sum(axis=1))
        com.finals.append(finals)
    return com


def information_gain_batch(
    committee: Committee,
    candidates: np.ndarray,
    batch_size: int,
    gen: np.random.Generator,
    *,
    strata: np.ndarray,
    taken: np.ndarray,
    balance: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy batch of ``batch_size`` candidates (int[C] pool indices, the committee's rows in
    that order) by information gain (module docstring): (picks int64[batch_size], their gain at
    the time of the pick float64[batch_size]). ``strata`` int[C, 2] / ``taken`` int[K, 2]:
    (start position, speed) of the candidates / training pushes; ``balance``: equal shares of
    every speed."""
    candidates = np.asarray(candidates, np.int64)
    strata = np.asarray(strata, np.int64).reshape(len(candidates), 2)
    quota = _quota(strata[:, 1], batch_size, balance, len(candidates))
    priority = gen.permutation(len(candidates))
    cells, pos, spd = _coverage(np.asarray(taken, np.int64).reshape(-1, 2))
    free = np.ones(len(candidates), bool)
    picks, gains = [], []
    for _ in range(batch_size):
        g = np.round(committee.gains(), TIE_DECIMALS)
        ok = free & np.asarray([quota.get(int(s), 0) > 0 for s in strata[:, 1]])
        cover = np.asarray(
            [
                (cells.get((int(p), int(s)), 0), pos.get(int(p), 0), spd.get(int(s), 0))
                for p, s in strata
            ]
        )
        order = np.lexsort((priority, cover[:, 2], cover[:, 1], cover[:, 0], -g))
        j = int(next(k for k in order if ok[k]))
        free[j] = False
        p, s = int(strata[j, 0]), int(strata[j, 1])
        quota[s] -= 1
        cells[(p, s)] = cells.get((p, s), 0) + 1
        pos[p] = pos.get(p, 0) + 1
        spd[s] = spd.get(s, 0) + 1
        picks.append(int(candidates[j]))
        gains.append(float(g[j]))
        committee.take(j)
    return np.asarray(picks, np.int64), np.asarray(gains, np.float64)


def _quota(speeds: np.ndarray, batch_size: int, balance: bool, n_cand: int) -> dict[int, int]:
    """Picks allowed per speed: equal shares with ``balance``, else the whole batch for any."""
    if batch_size > n_cand:
        raise ValueError(f"active.batch_size={batch_size}: only {n_cand} candidates left")
    groups = np.unique(speeds)
    if not balance:
        return {int(g): batch_size for g in groups}
    if batch_size % len(groups):
        raise ValueError(
            f"active.batch_size={batch_size}: with active.balance_speeds = true it must be a "
            f"multiple of the {len(groups)} speeds"
        )
    return {int(g): batch_size // len(groups) for g in groups}


def _coverage(taken: np.ndarray) -> tuple[dict, dict, dict]:
    cells: dict[tuple[int, int], int] = {}
    pos: dict[int, int] = {}
    spd: dict[int, int] = {}
    for p, s in taken:
        cells[(int(p), int(s))] = cells.get((int(p), int(s)), 0) + 1
        pos[int(p)] = pos.get(int(p), 0) + 1
        spd[int(s)] = spd.get(int(s), 0) + 1
    return cells, pos, spd


# --------------------------------------------------------------------------- the other rules


def select_batch(
    strategy: str,
    uncertainty: np.ndarray | None,
    candidates: np.ndarray,
    batch_size: int,
    gen: np.random.Generator,
    *,
    strata: np.ndarray | None = None,
    taken: np.ndarray | None = None,
    balance: bool = False,
    features: np.ndarray | None = None,
    taken_features: np.ndarray | None = None,
) -> np.ndarray:
    """Pick ``batch_size`` of ``candidates`` (int[C] pool indices) by ``strategy`` (module
    docstring; "information_gain" has :func:`information_gain_batch`). ``uncertainty`` float[C]
    for "uncertainty"; ``strata`` int[C, 2] the candidates' (start position, speed) and ``taken``
    int[K, 2] those of the training pushes for "stratified"; ``features`` float[C, F] /
    ``taken_features`` float[K, F] the action features for "farthest". ``balance``: equal shares
    of every speed in ``strata``, each chosen by the strategy among the candidates of that speed
    (speeds in increasing order, one generator). Returns int64[batch_size] in pick order.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    if strategy not in STRATEGIES or strategy == "information_gain":
        allowed = tuple(s for s in STRATEGIES if s != "information_gain")
        raise ValueError(f"select_batch: unknown strategy {strategy!r}; allowed: {allowed}")
    if balance:
        return _balanced(
            strategy,
            uncertainty,
            candidates,
            batch_size,
            gen,
            strata,
            taken,
            features,
            taken_features,
        )
    if batch_size > len(candidates):
        raise ValueError(f"active.batch_size={batch_size}: only {len(candidates)} candidates left")
    if strategy == "random":
        return gen.choice(candidates, batch_size, replace=False).astype(np.int64)
    if strategy == "stratified":
        return _stratified(candidates, batch_size, gen, strata, taken)
    if strategy == "farthest":
        return _farthest(candidates, batch_size, gen, features, taken_features)
    u = np.round(np.asarray(uncertainty, dtype=np.float64), TIE_DECIMALS)
    if u.shape != candidates.shape:
        raise ValueError(f"uncertainty: expected shape {candidates.shape}, got {u.shape}")
    priority = gen.permutation(len(candidates))
    order = np.lexsort((priority, -u))  # by -u, then the seeded priority
    return candidates[order[:batch_size]]


def _balanced(
    strategy, uncertainty, candidates, batch_size, gen, strata, taken, features, taken_features
) -> np.ndarray:
    if strata is None:
        raise ValueError("select_batch: balance=True needs strata (the candidates' speeds)")
    strata = np.asarray(strata, np.int64).reshape(len(candidates), 2)
    quota = _quota(strata[:, 1], batch_size, True, len(candidates))
    taken = np.zeros((0, 2), np.int64) if taken is None else np.asarray(taken, np.int64)
    tf = None if taken_features is None else np.asarray(taken_features, np.float64)
    picks = []
    pos = {int(c): k for k, c in enumerate(candidates)}
    for g, share in quota.items():
        of_g = strata[:, 1] == g
        sel = select_batch(
            strategy,
            None if uncertainty is None else np.asarray(uncertainty)[of_g],
            candidates[of_g],
            share,
            gen,
            strata=strata[of_g],
            taken=taken,
            features=None if features is None else np.asarray(features)[of_g],
            taken_features=tf,
        )
        at = [pos[int(c)] for c in sel]
        taken = np.concatenate([taken, strata[at]])
        if tf is not None:
            tf = np.concatenate([tf, np.asarray(features)[at]])
        picks.append(sel)
    return np.concatenate(picks).astype(np.int64)


def _stratified(candidates, batch_size, gen, strata, taken) -> np.ndarray:
    if strata is None or taken is None:
        raise ValueError("select_batch: 'stratified' needs strata and taken")
    strata = np.asarray(strata, np.int64).reshape(len(candidates), 2)
    cells, pos, speed = _coverage(np.asarray(taken, np.int64).reshape(-1, 2))
    priority = gen.permutation(len(candidates))
    free = np.ones(len(candidates), bool)
    picks = []
    for _ in range(batch_size):
        key = [
            (cells.get((int(p), int(s)), 0), pos.get(int(p), 0), speed.get(int(s), 0), int(r))
            if ok
            else (math.inf,)
            for (p, s), r, ok in zip(strata, priority, free, strict=True)
        ]
        j = min(range(len(candidates)), key=key.__getitem__)
        free[j] = False
        picks.append(int(candidates[j]))
        p, s = int(strata[j, 0]), int(strata[j, 1])
        cells[(p, s)] = cells.get((p, s), 0) + 1
        pos[p] = pos.get(p, 0) + 1
        speed[s] = speed.get(s, 0) + 1
    return np.asarray(picks, np.int64)


def _farthest(candidates, batch_size, gen, features, taken_features) -> np.ndarray:
    """Greedy max-min distance in the action features; ties by a seeded priority."""
    if features is None or taken_features is None:
        raise ValueError("select_batch: 'farthest' needs features and taken_features")
    f = np.asarray(features, np.float64).reshape(len(candidates), -1)
    t = np.asarray(taken_features, np.float64).reshape(-1, f.shape[1])
    d = (
        np.min(np.linalg.norm(f[:, None, :] - t[None, :, :], axis=2), axis=1)
        if len(t)
        else np.full(len(f), np.inf)
    )
    priority = gen.permutation(len(candidates))
    free = np.ones(len(candidates), bool)
    picks = []
    for _ in range(batch_size):
        key = np.where(free, np.round(d, TIE_DECIMALS), -np.inf)
        j = int(np.lexsort((priority, -key))[0])
        free[j] = False
        picks.append(int(candidates[j]))
        d = np.minimum(d, np.linalg.norm(f - f[j], axis=1))
    return np.asarray(picks, np.int64)
