"""What a state-based method predicts at a (state, symbol) pair it never saw."""

from __future__ import annotations

import math

import numpy as np

import cryssmex_jax as cx
from experiments.evaluate.scoring import output_distribution

__all__ = ["BACKOFFS", "Lookup", "backed_off", "no_mass_causes", "state_backoff"]


class Lookup:
    """The per-symbol distribution of a label, the training majority as its fallback."""

    def __init__(self, x: np.ndarray, y: np.ndarray, n_labels: int):
        self.n = n_labels
        self.majority = output_distribution(y, n_labels)
        self.seen = np.unique(x)
        counts = np.zeros((len(self.seen) + 1, n_labels))
        np.add.at(counts, (np.searchsorted(self.seen, x), y), 1.0)
        counts[-1] = self.majority
        self.table = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1e-300)

    def known(self, x: np.ndarray) -> np.ndarray:
        pos = np.minimum(np.searchsorted(self.seen, x), max(len(self.seen) - 1, 0))
        return (self.seen[pos] == x) if len(self.seen) else np.zeros(x.shape, bool)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """[..., L] distribution of each symbol in x (majority for unseen or padding)."""
        pos = np.where(self.known(x), np.searchsorted(self.seen, x), len(self.seen))
        return self.table[pos]


BACKOFFS = ("none", "state", "product")


def state_backoff(
    table: cx.Transitions,
    alphabet: np.ndarray,
    symbol_ratio: Lookup | None = None,
) -> cx.Transitions:
    """``table`` completed by a back-off at its unseen (state, symbol) pairs: every (q, x) with
    q a source state of the table and x in ``alphabet`` that has no row gets the rows of q
    summed over its inputs, n(q, ·, y, q') (the method's own p(y, q' | q): the back-off of an
    n-gram model to its shorter context), each weighted by p(y | x) / p(y) of ``symbol_ratio``
    (the per-symbol distribution of the label y on the training pushes over its training
    marginal; 1 for an unseen symbol) when given: the naive-Bayes product p(y | q) p(y | x) /
    p(y) of the two shorter contexts, normalised by the forward pass. Observed (q, x) rows are
    unchanged.
    """
    if not len(table):
        return table
    alphabet = np.unique(np.asarray(alphabet, np.int64))
    # n(q, ·, y, q'): the rows of each state over its inputs
    marg = cx.Transitions.from_rows(
        table.q, np.zeros(len(table), np.int64), table.y, table.next_q, table.count
    )
    states = np.unique(table.q)
    seen = np.zeros((len(states), len(alphabet)), bool)  # [S, A]
    at = np.searchsorted(alphabet, table.x)
    known = (at < len(alphabet)) & (alphabet[np.minimum(at, len(alphabet) - 1)] == table.x)
    seen[np.searchsorted(states, table.q[known]), at[known]] = True
    si, ai = np.nonzero(~seen)  # the missing (state, symbol) pairs
    if not len(si):
        return table
    start = np.searchsorted(marg.q, states)  # marg rows of each state: [start, stop)
    stop = np.searchsorted(marg.q, states, side="right")
    n_rows = (stop - start)[si]
    pair = np.repeat(np.arange(len(si)), n_rows)
    row = start[si][pair] + (np.arange(len(pair)) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows))
    sym, count = alphabet[ai][pair], marg.count[row]
    if symbol_ratio is not None:
        prior = symbol_ratio.majority  # [L]
        ratio = np.divide(
            symbol_ratio(sym),
            prior[None, :],
            out=np.zeros((len(sym), len(prior))),
            where=prior[None, :] > 0,
        )  # [R, L]
        count = count * ratio[np.arange(len(sym)), marg.y[row]]
        base = table.count.astype(np.float64)
    else:
        base = table.count
    return cx.Transitions.from_rows(
        np.concatenate([table.q, marg.q[row]]),
        np.concatenate([table.x, sym]),
        np.concatenate([table.y, marg.y[row]]),
        np.concatenate([table.next_q, marg.next_q[row]]),
        np.concatenate([base, count]),
    )


def backed_off(
    table: cx.Transitions,
    backoff: str,
    alphabet: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    n_labels: int,
) -> cx.Transitions:
    """``table`` through the ``backoff`` rule (:data:`BACKOFFS`); x, y: the training steps'
    symbols and labels (the per-symbol ratio of ``"product"``)."""
    if backoff not in BACKOFFS:
        raise ValueError(f"evaluation.backoff: unknown {backoff!r}; allowed: {BACKOFFS}")
    if backoff == "none":
        return table
    ratio = Lookup(x, y, n_labels) if backoff == "product" else None
    return state_backoff(table, alphabet, ratio)


def no_mass_causes(
    table: cx.Transitions, train_inputs: np.ndarray, q: np.ndarray, x: np.ndarray
) -> dict[str, float]:
    """Why one-step queries (q, x) (int [B, T], -1 = padding) have no row in ``table``, as
    fractions of the queries: ``unseen_symbol`` (x never in ``train_inputs``), ``unseen_state``
    (x seen, q has no row for any input), ``unseen_pair`` (both seen, never together)."""
    ok = (x >= 0) & (q >= 0)
    qv, xv = q[ok], x[ok]
    if not len(qv):
        return {"unseen_symbol": math.nan, "unseen_state": math.nan, "unseen_pair": math.nan}
    sym = ~np.isin(xv, train_inputs)
    state = ~sym & ~np.isin(qv, table.q)
    width = int(max(table.x.max(initial=0), xv.max()) + 1)
    pair = ~sym & ~state & ~np.isin(qv * width + xv, table.q * width + table.x)
    return {
        "unseen_symbol": float(sym.mean()),
        "unseen_state": float(state.mean()),
        "unseen_pair": float(pair.mean()),
    }
