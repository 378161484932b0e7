"""The outcome mode's pieces written once: p(outcome | final state) and the outcome fallback."""

from __future__ import annotations

import numpy as np

import cryssmex_jax as cx
from experiments.evaluate.folds import FoldData
from experiments.evaluate.forward import point
from experiments.evaluate.scoring import output_distribution
from experiments.events import Sequences

__all__ = ["machine_outcome_table", "outcome_fallback", "outcome_table", "outcome_through"]


def outcome_table(final_beliefs: np.ndarray, outcomes: np.ndarray, n_outcomes: int) -> np.ndarray:
    """float [Q, C]: p(o | q), the outcome classes ``outcomes`` int [B] of the training pushes
    counted over their final-state beliefs ``final_beliefs`` float [B, Q] (point masses for a
    machine's observed final state, soft beliefs for a learnt model's); a state no training push
    ends in gets an all-zero row (no mass)."""
    onehot = np.eye(n_outcomes)[np.asarray(outcomes, np.int64)]  # [B, C]
    counts = np.asarray(final_beliefs, np.float64).T @ onehot  # [Q, C]
    row_n = counts.sum(axis=1, keepdims=True)
    return np.divide(counts, row_n, out=np.zeros_like(counts), where=row_n > 0)


def machine_outcome_table(
    machine: cx.Machine, final_vectors: np.ndarray, outcomes: np.ndarray, n_outcomes: int
) -> np.ndarray:
    """float [Q, C]: :func:`outcome_table` over the states ``machine`` quantizes the pushes' last
    state vectors ``final_vectors`` float [B, D] to (the machine's own units)."""
    q = np.asarray(machine.quantize(np.ascontiguousarray(final_vectors)), np.int64)
    return outcome_table(point(q, machine.n_states), outcomes, n_outcomes)


def outcome_through(p_o: np.ndarray, final_beliefs: np.ndarray) -> np.ndarray:
    """float [B, C]: test pushes' final-state beliefs [B, Q] mapped through ``p_o``
    (:func:`outcome_table`), normalised; mass only from states the table knows."""
    known = p_o.sum(axis=1) > 0
    po = (final_beliefs * known[None, :]) @ p_o
    s_o = po.sum(axis=1, keepdims=True)
    return np.divide(po, s_o, out=np.zeros_like(po), where=s_o > 0)


def _sequence_keys(seqs: Sequences) -> list[bytes]:
    return [np.asarray(x, np.int64).tobytes() for x in seqs.inputs]


def outcome_fallback(fd: FoldData) -> np.ndarray:
    """[B, C]: p(o | the push's input sequence) on the training pushes, else the majority."""
    majority = output_distribution(fd.outcome_train, fd.n_outcomes)
    by_seq: dict[bytes, np.ndarray] = {}
    for k, o in zip(_sequence_keys(fd.train), fd.outcome_train, strict=True):
        by_seq.setdefault(k, np.zeros(fd.n_outcomes))[o] += 1.0
    rows = [
        by_seq[k] / by_seq[k].sum() if k in by_seq else majority for k in _sequence_keys(fd.test)
    ]
    return np.stack(rows) if rows else np.zeros((0, fd.n_outcomes))
