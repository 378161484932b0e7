"""The outcome mode's pieces written once: p(outcome | final state), its label-set monitor, and
the outcome fallback.

Two readouts of a state-based method's open loop (``[evaluation] outcome``, :data:`READOUTS`):

* ``"final_state"``: the belief over the final state through p(o | q_T), counted on the training
  pushes' final states.
* ``"label_set"``: the same pass over the method's states crossed with the set of labels the push
  has shown so far (:class:`LabelSets`), through p(o | q_T, labels shown). A push's outcome is a
  fact about its whole course (how far it tilted, how far it slid: ``mp``'s outcome rule), and
  pushes that tilted and fell back, slid, or never moved can all end at rest in one cell; the
  labels a push has shown keep that history, and the crossed pass gives the method's own
  probability of every set exactly (a forward pass over the product of the method and a
  deterministic monitor).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

import cryssmex_jax as cx
from experiments.evaluate.folds import FoldData
from experiments.evaluate.forward import final_belief, point
from experiments.evaluate.scoring import output_distribution
from experiments.events import Sequences

__all__ = [
    "READOUTS",
    "LabelSets",
    "machine_outcome_readout",
    "open_loop_outcome",
    "outcome_fallback",
    "outcome_table",
    "outcome_through",
    "training_outcome_table",
]

READOUTS = ("final_state", "label_set")
# Labels one push may show for the label-set monitor (it holds all 2^k subsets of a push's k
# labels; the robot's pushes show at most its 5).
MAX_SET_LABELS = 12


def outcome_table(final_beliefs: np.ndarray, outcomes: np.ndarray, n_outcomes: int) -> np.ndarray:
    """float [Q, C]: p(o | q), the outcome classes ``outcomes`` int [B] of the training pushes
    counted over their final-state beliefs ``final_beliefs`` float [B, Q] (point masses for a
    machine's observed final state, soft beliefs for a learnt model's); a state no training push
    ends in gets an all-zero row (no mass)."""
    onehot = np.eye(n_outcomes)[np.asarray(outcomes, np.int64)]  # [B, C]
    counts = np.asarray(final_beliefs, np.float64).T @ onehot  # [Q, C]
    row_n = counts.sum(axis=1, keepdims=True)
    return np.divide(counts, row_n, out=np.zeros_like(counts), where=row_n > 0)


def training_outcome_table(
    readout: str,
    final_beliefs: np.ndarray,
    outputs: Sequence[np.ndarray],
    outcomes: np.ndarray,
    n_outputs: int,
    n_outcomes: int,
) -> tuple[np.ndarray, LabelSets | None]:
    """(the outcome table, the label-set monitor or None) of ``readout`` (:data:`READOUTS`) from
    the training pushes' final-state beliefs ``final_beliefs`` float [B, Q], their label
    sequences ``outputs`` (labels < n_outputs) and outcome classes: :func:`outcome_table` [Q, C]
    for ``"final_state"``; for ``"label_set"`` the table [Q · n, C] over (final state, label set)
    and the monitor it is indexed by (``LabelSets.crossed`` runs an open loop over it)."""
    if readout not in READOUTS:
        raise ValueError(f"outcome readout {readout!r}; allowed: {list(READOUTS)}")
    sets = None
    if readout == "label_set":
        sets = LabelSets.of(outputs, n_outputs)
        final_beliefs = sets.joint(final_beliefs, outputs)
    return outcome_table(final_beliefs, outcomes, n_outcomes), sets


def machine_outcome_readout(
    machine: cx.Machine,
    final_vectors: np.ndarray,
    outputs: Sequence[np.ndarray],
    outcomes: np.ndarray,
    n_outcomes: int,
    readout: str,
) -> tuple[np.ndarray, LabelSets | None]:
    """:func:`training_outcome_table` over the states ``machine`` quantizes the pushes' last
    state vectors ``final_vectors`` float [B, D] to (the machine's own units)."""
    q = np.asarray(machine.quantize(np.ascontiguousarray(final_vectors)), np.int64)
    return training_outcome_table(
        readout, point(q, machine.n_states), outputs, outcomes, machine.n_outputs, n_outcomes
    )


def outcome_through(p_o: np.ndarray, final_beliefs: np.ndarray) -> np.ndarray:
    """float [B, C]: test pushes' final-state beliefs [B, Q] mapped through ``p_o``
    (:func:`outcome_table`), normalised; mass only from states the table knows."""
    known = p_o.sum(axis=1) > 0
    po = (final_beliefs * known[None, :]) @ p_o
    s_o = po.sum(axis=1, keepdims=True)
    return np.divide(po, s_o, out=np.zeros_like(po), where=s_o > 0)


@dataclasses.dataclass(frozen=True)
class LabelSets:
    """The labels a push has shown so far, as a deterministic monitor. Its states are every
    subset of a label set that some training push ends with (so every set that can still grow
    into one, in whatever order its labels come), the empty set first, and one last state for any
    other set: a set no training push ends within can only grow into sets that no training push
    ends with either, so that state keeps it (no outcome row: its mass drops out of
    :func:`outcome_through`)."""

    masks: tuple[int, ...]  # bit masks (bit y: label y shown), ascending: the empty set first

    @classmethod
    def of(cls, outputs: Sequence[np.ndarray], n_outputs: int) -> LabelSets:
        """The monitor of the training pushes' label sequences ``outputs`` (labels < n_outputs)."""
        if n_outputs > 62:
            raise ValueError(
                f"LabelSets: at most 62 labels are monitored as bit masks, got {n_outputs}"
            )
        seen = {0}
        for whole in {int(m) for m in _masks(outputs)}:
            if whole.bit_count() > MAX_SET_LABELS:
                raise ValueError(
                    f"LabelSets: a push shows {whole.bit_count()} labels; the monitor holds "
                    f"every subset of a push's labels, at most {MAX_SET_LABELS} of them"
                )
            sub = whole
            while sub:  # every nonempty submask of the push's whole set
                seen.add(sub)
                sub = (sub - 1) & whole
        return cls(tuple(sorted(seen)))

    @property
    def n(self) -> int:
        """Monitor states: the sets, then the one for any other set."""
        return len(self.masks) + 1

    def _index(self, masks: np.ndarray) -> np.ndarray:
        known = np.asarray(self.masks, np.int64)
        at = np.clip(np.searchsorted(known, masks), 0, len(known) - 1)
        return np.where(known[at] == masks, at, len(known))

    def final(self, outputs: Sequence[np.ndarray]) -> np.ndarray:
        """int64 [B]: the monitor state each whole label sequence ends in."""
        return self._index(_masks(outputs))

    def crossed(self, table: cx.Transitions) -> cx.Transitions:
        """``table`` over the states q · n + s: every row (q, x, y, q') once per monitor state s,
        to (q' · n + s ∪ {y}) with the same count (the other-set state stays where it is)."""
        n, k = self.n, len(self.masks)
        s = np.arange(n, dtype=np.int64)
        after = np.asarray(self.masks, np.int64)[np.minimum(s, k - 1)][None, :] | (
            1 << table.y[:, None]
        )
        nxt = np.where(s[None, :] < k, self._index(after), k)
        q = (table.q[:, None] * n + s[None, :]).ravel()
        x, y = np.repeat(table.x, n), np.repeat(table.y, n)
        nq = (table.next_q[:, None] * n + nxt).ravel()
        order = np.lexsort((nq, y, x, q))
        return cx.Transitions(
            q=q[order],
            x=x[order],
            y=y[order],
            next_q=nq[order],
            count=np.repeat(table.count, n)[order],
        )

    def start(self, belief: np.ndarray) -> np.ndarray:
        """float [B, Q · n]: a belief over the method's states [B, Q], nothing shown yet."""
        out = np.zeros((belief.shape[0], belief.shape[1] * self.n))
        out[:, :: self.n] = belief
        return out

    def joint(self, belief: np.ndarray, outputs: Sequence[np.ndarray]) -> np.ndarray:
        """float [B, Q · n]: final-state beliefs [B, Q] of pushes whose labels ``outputs`` are
        known (the training pushes'), on their own label set."""
        out = np.zeros((belief.shape[0], belief.shape[1], self.n))
        out[np.arange(belief.shape[0]), :, self.final(outputs)] = belief
        return out.reshape(belief.shape[0], -1)


def _masks(outputs: Sequence[np.ndarray]) -> np.ndarray:
    """int64 [B]: the bit mask of the labels each sequence shows."""
    return np.asarray(
        [np.bitwise_or.reduce(1 << np.asarray(ys, np.int64), initial=0) for ys in outputs],
        np.int64,
    )


def open_loop_outcome(
    readout: str,
    table: cx.Transitions,
    b0_test: np.ndarray,
    x_test: np.ndarray,
    length_test: np.ndarray,
    final_train: np.ndarray,
    train_outputs: Sequence[np.ndarray],
    outcome_train: np.ndarray,
    n_outputs: int,
    n_outcomes: int,
) -> np.ndarray:
    """float [B, C]: the test pushes' outcome distributions of a state-based method (its table
    ``table`` over Q states), open loop from ``b0_test`` [B, Q] over the symbols ``x_test``
    [B, T] (``length_test`` [B]), through the outcome table of the training pushes' final-state
    beliefs ``final_train`` [B_tr, Q], their labels and outcomes; ``readout`` one of
    :data:`READOUTS` (module docstring)."""
    p_o, sets = training_outcome_table(
        readout, final_train, train_outputs, outcome_train, n_outputs, n_outcomes
    )
    if sets is not None:
        table, b0_test = sets.crossed(table), sets.start(b0_test)
    b_final = final_belief(table, b0_test, x_test, n_outputs) * (length_test > 0)[:, None]
    return outcome_through(p_o, b_final)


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
