"""Hand-made machines and a plain reference forward pass (tests of cryssmex_jax prediction)."""

from __future__ import annotations

import numpy as np

import cryssmex_jax as cx


class HandMachine:
    """A hand-made machine with the parts of the ``cryssmex_jax.Machine`` contract that
    prediction uses: ``n_states``, ``n_inputs``, ``n_outputs``, ``dim``, ``transitions``
    (a real ``cx.Transitions``), ``quantize`` (nearest model vector), ``model_vectors(q)`` and
    the dense ``transition(q, x) -> [n_outputs, n_states]`` used by the slow reference.
    """

    def __init__(self, rows, vectors, n_outputs, n_inputs=None):
        # rows: (q, x, y, next_q, count); vectors: {state: [[...], ...]}
        r = np.asarray(rows, dtype=np.int64).reshape(-1, 5)
        self.transitions = cx.Transitions.from_rows(r[:, 0], r[:, 1], r[:, 2], r[:, 3], r[:, 4])
        self._vectors = {int(k): np.asarray(v, dtype=np.float64) for k, v in vectors.items()}
        self.n_states = len(self._vectors)
        self.n_outputs = int(n_outputs)
        self.n_inputs = int(n_inputs if n_inputs is not None else r[:, 1].max() + 1)
        dim = next(iter(self._vectors.values())).shape[1]
        self.dim = dim
        self._all = np.concatenate([self._vectors[q] for q in range(self.n_states)]).reshape(
            -1, dim
        )
        self._owner = np.concatenate(
            [np.full(len(self._vectors[q]), q) for q in range(self.n_states)]
        )

    def quantize(self, vectors):
        v = np.asarray(vectors, dtype=np.float64)
        d = ((v[:, None, :] - self._all[None, :, :]) ** 2).sum(-1)
        return self._owner[np.argmin(d, axis=1)]

    def model_vectors(self, q):
        return self._vectors[int(q)]

    def transition(self, q, x):
        t = self.transitions
        out = np.zeros((self.n_outputs, self.n_states))
        sel = (t.q == q) & (t.x == x)
        np.add.at(out, (t.y[sel], t.next_q[sel]), t.count[sel].astype(np.float64))
        total = out.sum()
        return out / total if total > 0 else out


def slow_predict(machine, start_vector, inputs):
    """Plain reference of the forward pass: a Python loop over steps and states using transition()."""
    b = np.zeros(machine.n_states)
    b[int(machine.quantize(np.asarray(start_vector)[None, :])[0])] = 1.0
    outs, masses, states = [], [], []
    for x in inputs:
        j = np.zeros((machine.n_outputs, machine.n_states))
        for q in range(machine.n_states):
            if b[q] > 0 and 0 <= x < machine.n_inputs:
                j += b[q] * np.asarray(machine.transition(q, int(x)))
        b = j.sum(axis=0)
        m = b.sum()
        outs.append(j.sum(axis=1) / m if m > 0 else np.zeros(machine.n_outputs))
        states.append(b / m if m > 0 else np.zeros(machine.n_states))
        masses.append(m)
    return np.array(outs), np.array(states), np.array(masses)


class TwoStateMachine:
    """States by the sign of the first state component: q = 1 where it is > 0. Hand-made counts:
    (q0, x0): 3 x (y2, q0), 1 x (y4, q1); (q1, x0): 2 x (y1, q1); no row for x1 (every step on x1
    has no mass). Five outputs."""

    n_states, n_outputs, n_inputs, dim = 2, 5, 2, 2
    transitions = cx.Transitions(
        q=np.array([0, 0, 1]),
        x=np.array([0, 0, 0]),
        y=np.array([2, 4, 1]),
        next_q=np.array([0, 1, 1]),
        count=np.array([3, 1, 2]),
    )

    def quantize(self, v):
        return (np.asarray(v)[:, 0] > 0).astype(np.int64)
