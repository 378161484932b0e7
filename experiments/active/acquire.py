"""Acquisition: the machine's uncertainty about a candidate push, and the three selection rules.

**Uncertainty** of a candidate action (issue 12 item 1), in nats, from its start state vector
``s_0`` (the first recorded frame: with the paper's state it holds the finger position and the
motor command (speed, angle), so it differs between actions) and its input symbols::

    U = U_y / T + U_o

* ``U_y`` is the seed paper's action uncertainty, ``cx.action_uncertainty``: the summed
  entropy of the predicted outputs along the push, the mass lost at unobserved transitions counted
  as ``log|Y|`` per step (the documented rule, ``cryssmex_jax._predict``). Divided by the push's
  ``T`` steps it is the expected entropy of one step's output, so a long (slow) push does not win
  by length alone -- with the sum, the rule of configs/active.toml before issue 12 reduced to
  "slow speed first" (issue 12).
* ``U_o`` is the expected entropy of the push's outcome class (``mp.OUTCOMES``), predicted as in
  the evaluation's outcome mode: the open-loop belief over the final state ``b_T`` (``mass_T`` the
  probability that every transition was observed) through ``p(o | q)`` counted on the final
  states of the training pushes. The mass that reaches no state the table knows is unobserved and
  counts as maximal: ``U_o = m·H(p_o) + (1 - m)·log|O|`` with ``m = mass_T · Σ_{q known} b_T(q)``.

Both terms lie in ``[0, log|Y|]`` and ``[0, log|O|]``: one step's output and the push's outcome
weigh alike. Not done: an information-gain variant (expected reduction of the machine's n·H).

**Selection** (``select_batch``; with ``[active] balance_speeds`` every rule picks an equal share of
each speed, choosing within the speed): ``uncertainty`` takes the highest ``U`` first (ties to 1e-9 nats
by a seeded priority); ``random`` a seeded uniform draw; ``stratified`` picks one at a time among
the candidates whose (start position, speed) cell, then start position, then speed has the fewest
training pushes so far (the batch's earlier picks counted), ties by a seeded priority: every cell
once before any repeats.
"""

from __future__ import annotations

import math

import numpy as np

import cryssmex_jax as cx

__all__ = [
    "STRATEGIES",
    "TIE_DECIMALS",
    "action_uncertainty",
    "outcome_table",
    "select_batch",
]

TIE_DECIMALS = 9  # uncertainties equal to 1e-9 nats count as ties (broken by the seed)
STRATEGIES = ("uncertainty", "random", "stratified")


def _entropy(p: np.ndarray) -> np.ndarray:
    """Entropy (nats) over the last axis of rows that sum to 1 (or to 0: entropy 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return -np.where(p > 0, p * np.log(p), 0.0).sum(axis=-1)


def outcome_table(
    machine: cx.Machine, final_states: np.ndarray, outcomes: np.ndarray, n_outcomes: int
):
    """Counts ``n(q, o)`` float[n_states, n_outcomes] of the training pushes' outcome ``o`` over
    the state ``q = Λ(s_T)`` of their final frame (``final_states`` float[B, D] in the units the
    machine's ``quantize`` takes)."""
    q = np.asarray(machine.quantize(np.ascontiguousarray(final_states)), np.int64).reshape(-1)
    table = np.zeros((machine.n_states, n_outcomes))
    np.add.at(table, (q, np.asarray(outcomes, np.int64)), 1.0)
    return table


def action_uncertainty(
    machine: cx.Machine, starts: np.ndarray, inputs: np.ndarray, table_o: np.ndarray
) -> np.ndarray:
    """``U`` (module docstring) of N candidates: starts float[N, D], inputs int[N, T] (-1 padding),
    table_o the :func:`outcome_table` counts -> float64[N] nats."""
    xs = np.asarray(inputs, np.int64)
    length = (xs >= 0).sum(axis=1)
    if np.any(length == 0):
        raise ValueError("action_uncertainty: a candidate has no input step")
    u_y = cx.action_uncertainty(machine, starts, xs, unseen="no_mass") / length
    p = cx.predict(machine, starts, xs, pose=False, unseen="no_mass")
    rows = np.arange(len(xs))
    b_t = p.state_probs[rows, length - 1]  # [N, Q] normalised belief after the last step
    m_t = p.mass[rows, length - 1]  # [N]
    n_q = table_o.sum(axis=1)
    known = n_q > 0
    p_oq = np.divide(table_o, n_q[:, None], out=np.zeros_like(table_o), where=known[:, None])
    b_known = b_t * known[None, :]
    k = b_known.sum(axis=1)
    p_o = np.divide(
        b_known @ p_oq, k[:, None], out=np.zeros((len(xs), table_o.shape[1])), where=k[:, None] > 0
    )
    m = m_t * k
    u_o = m * _entropy(p_o) + (1.0 - m) * math.log(table_o.shape[1])
    return u_y + np.where(np.abs(u_o) < 1e-12, 0.0, u_o)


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
) -> np.ndarray:
    """Pick ``batch_size`` of ``candidates`` (int[C] pool indices) by ``strategy`` (module
    docstring). ``uncertainty`` float[C] for "uncertainty"; ``strata`` int[C, 2] the candidates'
    (start position, speed) and ``taken`` int[K, 2] those of the training pushes for "stratified".
    ``balance``: equal shares of every speed in ``strata``, each chosen by the strategy among the
    candidates of that speed (speeds in increasing order, one generator). Returns
    int64[batch_size] in pick order.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    if balance:
        return _balanced(strategy, uncertainty, candidates, batch_size, gen, strata, taken)
    if batch_size > len(candidates):
        raise ValueError(f"active.batch_size={batch_size}: only {len(candidates)} candidates left")
    if strategy not in STRATEGIES:
        raise ValueError(f"active.strategies: unknown {strategy!r}; allowed: {STRATEGIES}")
    if strategy == "random":
        return gen.choice(candidates, batch_size, replace=False).astype(np.int64)
    if strategy == "stratified":
        return _stratified(candidates, batch_size, gen, strata, taken)
    u = np.round(np.asarray(uncertainty, dtype=np.float64), TIE_DECIMALS)
    if u.shape != candidates.shape:
        raise ValueError(f"uncertainty: expected shape {candidates.shape}, got {u.shape}")
    priority = gen.permutation(len(candidates))
    order = np.lexsort((priority, -u))  # by -u, then the seeded priority
    return candidates[order[:batch_size]]


def _balanced(strategy, uncertainty, candidates, batch_size, gen, strata, taken) -> np.ndarray:
    if strata is None:
        raise ValueError("select_batch: balance=True needs strata (the candidates' speeds)")
    strata = np.asarray(strata, np.int64).reshape(len(candidates), 2)
    groups = np.unique(strata[:, 1])
    if batch_size % len(groups):
        raise ValueError(
            f"active.batch_size={batch_size}: with active.balance_speeds = true it must be a "
            f"multiple of the {len(groups)} speeds"
        )
    taken = np.zeros((0, 2), np.int64) if taken is None else np.asarray(taken, np.int64)
    picks = []
    for g in groups:
        of_g = strata[:, 1] == g
        u = None if uncertainty is None else np.asarray(uncertainty)[of_g]
        sel = select_batch(
            strategy,
            u,
            candidates[of_g],
            batch_size // len(groups),
            gen,
            strata=strata[of_g],
            taken=taken,
        )
        pos = {int(c): k for k, c in enumerate(candidates)}
        taken = np.concatenate([taken, strata[[pos[int(c)] for c in sel]]])
        picks.append(sel)
    return np.concatenate(picks).astype(np.int64)


def _stratified(candidates, batch_size, gen, strata, taken) -> np.ndarray:
    if strata is None or taken is None:
        raise ValueError("select_batch: 'stratified' needs strata and taken")
    strata = np.asarray(strata, np.int64).reshape(len(candidates), 2)
    taken = np.asarray(taken, np.int64).reshape(-1, 2)
    cells: dict[tuple[int, int], int] = {}
    pos: dict[int, int] = {}
    speed: dict[int, int] = {}

    def add(p: int, s: int) -> None:
        cells[(p, s)] = cells.get((p, s), 0) + 1
        pos[p] = pos.get(p, 0) + 1
        speed[s] = speed.get(s, 0) + 1

    for p, s in taken:
        add(int(p), int(s))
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
        add(int(strata[j, 0]), int(strata[j, 1]))
    return np.asarray(picks, np.int64)
