"""Comparison with an established automata learner: AALpy's passive IOAlergia.

IOAlergia (Mao et al., "Learning probabilistic automata for model checking",
QEST 2011; AALpy: Muškardin et al., "AALpy: an active automata learning library",
ISSE 2022) learns a *stochastic Mealy machine* (SMM) ``p(y, q' | q, x)`` from
(input, output) traces by merging the states of a frequency prefix tree whose
outgoing distributions pass a Hoeffding test at level ``eps``. It sees only the
symbols: it has no access to the poses CrySSMEx quantizes.

Data format required by ``aalpy.learning_algs.run_Alergia(data, automaton_type="smm")``
(checked in aalpy 2.0's ``FPTA.create_fpta``; its docstring's ``[I, O, I, O, ...]``
is out of date, the code reads pairs):

* one trace per push, every trace starting from the machine's reset (initial)
  state -- a push always starts from the same resting polyflap;
* a trace is a list of ``(input, output)`` tuples, ``[(x_1, y_1), (x_2, y_2), ...]``;
* symbols of one type: the prefix tree sorts prefixes, so mixing ``int`` and ``str``
  (or NumPy scalars with Python ones) fails or orders wrongly; we pass Python ``int``
  input codes and output-symbol indices (``mp.LABELS`` order);
* AALpy's merge and fold recurse along a trace (depth = trace length), so traces of
  more than ~900 steps hit Python's recursion limit; pushes here have <= ~100 steps.

AALpy has no likelihood function: its learned model becomes a ``cx.Transitions`` table
(probabilities as weights) and is scored by the experiments' k-fold evaluation itself
(``experiments.peers.ioalergia``: the one forward pass, the one scorer).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

import cryssmex_jax as cx

if TYPE_CHECKING:
    from aalpy.automata import StochasticMealyMachine

__all__ = ["learn_ioalergia", "smm_table", "to_aalpy_traces"]

Trace = tuple[np.ndarray, np.ndarray]  # (inputs int[T], outputs int[T])


def to_aalpy_traces(traces: Sequence[Trace]) -> list[list[tuple[int, int]]]:
    """(inputs int[T], outputs int[T]) per push -> AALpy SMM data ``[[(x, y), ...], ...]`` of Python ints."""
    data = []
    for k, (xs, ys) in enumerate(traces):
        xs = np.asarray(xs).reshape(-1)
        ys = np.asarray(ys).reshape(-1)
        if xs.shape != ys.shape:
            raise ValueError(
                f"trace {k}: inputs {xs.shape} and outputs {ys.shape} differ in length"
            )
        if xs.size and (xs.min() < 0 or ys.min() < 0):
            raise ValueError(f"trace {k}: symbols must be >= 0 (strip the -1 padding first)")
        data.append([(int(x), int(y)) for x, y in zip(xs, ys, strict=True)])
    return data


def learn_ioalergia(traces: Sequence[Trace], eps: float) -> StochasticMealyMachine:
    """Learn an SMM with IOAlergia (``aalpy.run_Alergia(..., automaton_type="smm", eps=eps)``).

    ``eps`` in (0, 2] is the Hoeffding test's significance (smaller = more merging).
    Raises ``ValueError`` for a bad ``eps`` or no data, ``ImportError`` with the pip
    extra to install when aalpy is missing.
    """
    if not (isinstance(eps, int | float) and 0 < eps <= 2):
        raise ValueError(f"compare.eps = {eps!r}: must be a number in (0, 2]")
    data = [t for t in to_aalpy_traces(traces) if t]
    if not data:
        raise ValueError("learn_ioalergia: no non-empty training traces")
    try:  # lazy: AALpy is an optional extra, needed only when a comparison is asked for
        from aalpy.learning_algs import run_Alergia
    except ImportError as e:
        raise ImportError(
            "the AALpy comparison needs the optional extra: pip install -e '.[aalpy]' in the checkout"
        ) from e
    return run_Alergia(data, automaton_type="smm", eps=float(eps), print_info=False)


def smm_table(model: StochasticMealyMachine) -> tuple[cx.Transitions, int, int]:
    """An AALpy ``StochasticMealyMachine`` as ``(cx.Transitions, n_states, initial state)``.

    States are numbered in ``model.states`` order; the transition probabilities are the rows'
    weights. Inputs must be non-negative ints and outputs ints (as ``to_aalpy_traces`` gives).
    """
    index = {id(s): k for k, s in enumerate(model.states)}
    q, x, y, nq, p = [], [], [], [], []
    for s in model.states:
        for inp, trans in s.transitions.items():
            for dest, out, prob in trans:
                q.append(index[id(s)])
                x.append(int(inp))
                y.append(int(out))
                nq.append(index[id(dest)])
                p.append(float(prob))
    table = cx.Transitions.from_rows(q, x, y, nq, np.asarray(p, dtype=np.float64))
    return table, len(model.states), index[id(model.initial_state)]
