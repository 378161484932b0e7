"""Prediction and action uncertainty with an extracted machine (Jacobsson 2006, §5 "parsing").

An extracted substochastic sequential machine (SSM, see ``docs/cryssmex.md`` §2) is
used as a predictor: from a start vector, keep a distribution over states and push
it through ``p(q', y | q, x)`` along an action's input sequence. What comes out is
the predicted output distribution per step, the state distribution, a predicted
state vector (pose) and the probability mass that stayed on observed transitions.
The *uncertainty* of an action (seed paper: "the extracted automata give a measure
of how uncertain the consequences of an action are") is the summed entropy of its
predicted outputs, with unobserved transitions counted as maximally uncertain.

Implementation: the forward pass is a plain NumPy kernel over the machine's sparse
transition list (``q, x, y, next_q, probability`` rows sorted by ``x``), batched
over actions. It is not a JAX kernel on purpose: input alphabets are sparse (codes
up to 10^5, a few thousand used), so a step gathers, per action, only the few rows
with that action's input (``searchsorted`` + ``bincount``); a dense JAX version
would touch every row for every action and step (``N·T·R``, ~10^9 for the full
grid) or need an ``[n_states, n_inputs, ...]`` table. Float64 throughout, and
``bincount`` sums in a fixed order, so results are bit-identical run to run.

The rules, stated once (they are what the tests check):

* **Substochastic propagation.** ``b_0`` is a point mass on ``quantize(start)``.
  Step ``t`` (input ``x_t``) forms ``J_t(y, q') = Σ_q b_{t-1}(q) p(q', y | q, x_t)``
  and ``b_t(q') = Σ_y J_t(y, q')``, *not renormalised*. ``mass[t] = Σ b_t`` is the
  probability that every transition up to ``t`` was observed in training; mass
  lost at an unobserved ``(q, x)`` never comes back.
* **Output distribution** ``output_probs[t] = Σ_q' J_t(·, q') / mass[t]``: the
  output distribution given that the machine knows where it is. All-zero row
  when ``mass[t] == 0`` ("report it, don't invent a prediction", §5).
* **State distribution** ``state_probs[t] = b_t / mass[t]`` (all-zero at no mass).
* **Predicted pose** ``predicted_pose[t] = Σ_q state_probs[t, q] · c_q`` where
  ``c_q`` is the centroid (mean) of the model vectors of state ``q``
  (``machine.model_vectors(q)``). States without a model vector (the root leaf of
  a one-state machine) carry no pose: their probability is dropped and the rest
  renormalised; NaN when no state with a model vector has mass.
* **Uncertainty** ``U = Σ_t [ mass[t] · H(output_probs[t]) + (1 - mass[t]) · log|Y| ]``
  in nats, ``|Y| = n_outputs``. Missing mass is treated as a uniform output
  distribution: each unit of it costs the maximum entropy ``log|Y|`` at that step
  and at every later step (the machine has lost track of the state). So an action
  the training data covers exactly has ``U = 0`` under a deterministic machine,
  and every unseen transition raises ``U`` by ``log|Y|`` per remaining step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "Prediction",
    "TransitionTable",
    "action_uncertainty",
    "action_uncertainty_batch",
    "forward",
    "predict",
    "predict_batch",
    "state_centroids",
    "transition_table",
]


@dataclasses.dataclass(frozen=True)
class TransitionTable:
    """A machine's transitions as sorted sparse rows ``p(next_q, y | q, x)``.

    Fields (``R`` rows, sorted by ``(x, q, y, next_q)``):
        q: int64[R]; x: int64[R]; y: int64[R]; next_q: int64[R]
        prob: float64[R] -- ``n(q, x, y, q') / n(q, x)`` (rows of one ``(q, x)`` sum to 1)
        n_states, n_outputs: static sizes.
    """

    q: np.ndarray
    x: np.ndarray
    y: np.ndarray
    next_q: np.ndarray
    prob: np.ndarray
    n_states: int
    n_outputs: int

    def __post_init__(self) -> None:
        r = self.q.shape[0]
        for name in ("q", "x", "y", "next_q", "prob"):
            a = getattr(self, name)
            if a.ndim != 1 or a.shape[0] != r:
                raise ValueError(f"TransitionTable.{name}: expected shape [{r}], got {a.shape}")
        if self.n_states < 1 or self.n_outputs < 1:
            raise ValueError(
                f"TransitionTable: n_states={self.n_states}, n_outputs={self.n_outputs}; both must be >= 1"
            )
        if r and (self.q.min() < 0 or self.q.max() >= self.n_states):
            raise ValueError(f"TransitionTable.q: states must lie in 0..{self.n_states - 1}")
        if r and (self.next_q.min() < 0 or self.next_q.max() >= self.n_states):
            raise ValueError(f"TransitionTable.next_q: states must lie in 0..{self.n_states - 1}")
        if r and (self.y.min() < 0 or self.y.max() >= self.n_outputs):
            raise ValueError(f"TransitionTable.y: outputs must lie in 0..{self.n_outputs - 1}")
        if r and np.any(np.diff(self.x) < 0):
            raise ValueError("TransitionTable.x: rows must be sorted by input symbol")

    @classmethod
    def from_rows(
        cls,
        q: Sequence[int] | np.ndarray,
        x: Sequence[int] | np.ndarray,
        y: Sequence[int] | np.ndarray,
        next_q: Sequence[int] | np.ndarray,
        weight: Sequence[float] | np.ndarray,
        *,
        n_states: int,
        n_outputs: int,
    ) -> TransitionTable:
        """Build from unsorted rows; ``weight`` are counts or probabilities, normalised per ``(q, x)``.

        Rows with weight 0 are dropped. Duplicate ``(q, x, y, next_q)`` rows are summed.
        """
        q, x, y, nq = (np.asarray(a, dtype=np.int64).reshape(-1) for a in (q, x, y, next_q))
        w = np.asarray(weight, dtype=np.float64).reshape(-1)
        if not (q.shape == x.shape == y.shape == nq.shape == w.shape):
            raise ValueError(
                "TransitionTable.from_rows: q, x, y, next_q, weight must have equal length"
            )
        if np.any(~np.isfinite(w)) or np.any(w < 0):
            raise ValueError("TransitionTable.from_rows: weights must be finite and >= 0")
        keep = w > 0
        q, x, y, nq, w = q[keep], x[keep], y[keep], nq[keep], w[keep]
        if q.size:
            # Merge duplicates, then sort by (x, q, y, next_q) so a step's rows are contiguous.
            keys = np.stack([x, q, y, nq], axis=1)
            uniq, inv = np.unique(keys, axis=0, return_inverse=True)
            w = np.bincount(inv.reshape(-1), weights=w, minlength=uniq.shape[0])
            x, q, y, nq = uniq[:, 0], uniq[:, 1], uniq[:, 2], uniq[:, 3]
            pair = np.unique(np.stack([x, q], axis=1), axis=0, return_inverse=True)[1].reshape(-1)
            total = np.bincount(pair, weights=w)
            p = w / total[pair]
        else:
            p = w
        return cls(
            q=q, x=x, y=y, next_q=nq, prob=p, n_states=int(n_states), n_outputs=int(n_outputs)
        )


def _get(obj: Any, name: str) -> Any:
    """Attribute or mapping access (the machine's sparse transitions may be either)."""
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def transition_table(machine: Any) -> TransitionTable:
    """The sparse table of a ``cryssmex_jax.Machine`` (from ``machine.transitions``: q, x, y, next_q, count).

    Probabilities are ``n(q, x, y, q') / n(q, x)`` (``docs/cryssmex.md`` §2).
    """
    t = machine.transitions
    return TransitionTable.from_rows(
        np.asarray(_get(t, "q")),
        np.asarray(_get(t, "x")),
        np.asarray(_get(t, "y")),
        np.asarray(_get(t, "next_q")),
        np.asarray(_get(t, "count")),
        n_states=int(machine.n_states),
        n_outputs=int(machine.n_outputs),
    )


def state_centroids(machine: Any) -> np.ndarray:
    """Centroid ``c_q`` of each state's model vectors: float64[n_states, D], NaN rows for none."""
    rows = []
    dim = None
    for q in range(int(machine.n_states)):
        v = np.asarray(machine.model_vectors(q), dtype=np.float64)
        if v.ndim == 2 and v.shape[0] > 0:
            dim = v.shape[1]
            rows.append(v.mean(axis=0))
        else:
            rows.append(None)
    if dim is None:
        dim = int(getattr(machine, "dim", 0) or 0)
    out = np.full((len(rows), dim), np.nan)
    for q, r in enumerate(rows):
        if r is not None:
            out[q] = r
    return out


def forward(
    table: TransitionTable,
    belief0: np.ndarray,
    inputs: np.ndarray,
    outputs: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched substochastic forward pass (module docstring rules).

    Args:
        table: sparse transitions.
        belief0: float[N, n_states] initial state distributions (rows sum to <= 1).
        inputs: int[N, T] input symbols, -1 = padding (the step is skipped: no output,
            belief and mass carried). Symbols the table never saw have no mass.
        outputs: optional int[N, T] true outputs. If given, the belief is *conditioned*
            on them (filtering): after step ``t`` only ``J_t(y_t, ·)`` is kept and the
            returned ``output_probs[t]`` is the one-step prediction
            ``p(y_t | x_1..t, y_1..t-1)`` given the machine still knows the state;
            ``mass[t]`` is then the (unnormalised) probability of ``y_1..y_t``.
            ``outputs=None`` is the open-loop prediction of ``predict``.

    Returns:
        output_probs float64[N, T, n_outputs], state_probs float64[N, T, n_states],
        mass float64[N, T] (the ``mass[t]`` of the rules; open loop: mass that
        stayed on observed transitions).
    """
    b = np.asarray(belief0, dtype=np.float64)
    xs = np.asarray(inputs, dtype=np.int64)
    if b.ndim != 2 or b.shape[1] != table.n_states:
        raise ValueError(f"belief0: expected shape [N, {table.n_states}], got {b.shape}")
    if xs.ndim != 2 or xs.shape[0] != b.shape[0]:
        raise ValueError(f"inputs: expected shape [{b.shape[0]}, T], got {xs.shape}")
    ys = None
    if outputs is not None:
        ys = np.asarray(outputs, dtype=np.int64)
        if ys.shape != xs.shape:
            raise ValueError(f"outputs: expected shape {xs.shape}, got {ys.shape}")
    n, t_max = xs.shape
    s, n_y = table.n_states, table.n_outputs
    out_p = np.zeros((n, t_max, n_y))
    st_p = np.zeros((n, t_max, s))
    mass = np.zeros((n, t_max))
    arange_n = np.arange(n)
    for t in range(t_max):  # T is ~60: a Python loop over steps, vectorised over actions and rows
        x = xs[:, t]
        valid = x >= 0
        lo = np.searchsorted(table.x, x, side="left")
        hi = np.searchsorted(table.x, x, side="right")
        cnt = np.where(valid, hi - lo, 0)
        start = np.cumsum(cnt) - cnt
        act = np.repeat(arange_n, cnt)  # [P] action of each (action, row) pair
        row = lo[act] + (np.arange(act.shape[0]) - start[act])  # [P] table row
        w = b[act, table.q[row]] * table.prob[row]  # [P] mass carried by the pair
        y_dist = np.bincount(act * n_y + table.y[row], weights=w, minlength=n * n_y).reshape(n, n_y)
        if ys is not None:
            w = np.where(table.y[row] == ys[act, t], w, 0.0)
        nb = np.bincount(act * s + table.next_q[row], weights=w, minlength=n * s).reshape(n, s)
        b = np.where(valid[:, None], nb, b)
        m = b.sum(axis=1)
        prev = y_dist.sum(axis=1)  # mass before conditioning (== m in open loop)
        with np.errstate(invalid="ignore", divide="ignore"):
            out_p[:, t] = np.where((prev > 0)[:, None], y_dist / prev[:, None], 0.0)
            st_p[:, t] = np.where((m > 0)[:, None], b / m[:, None], 0.0)
        out_p[~valid, t] = 0.0
        mass[:, t] = m if ys is not None else prev
        mass[~valid, t] = m[~valid]
    return out_p, st_p, mass


@dataclasses.dataclass(frozen=True)
class Prediction:
    """What a machine predicts along one action (single instance; see ``predict_batch`` for [N, ...]).

    Fields (``T`` steps, rules in the module docstring):
        start_state: int -- ``quantize(start_vector)``
        output_probs: float64[T, n_outputs] -- p(y_t | x_1..t), all-zero at no mass
        state_probs: float64[T, n_states] -- p(q_t | x_1..t), all-zero at no mass
        predicted_pose: float64[T, D] -- ``Σ_q state_probs[t, q] · c_q``, NaN at no mass
        mass: float64[T] -- probability that transitions 1..t were all observed
        likely_state: int64[T] -- argmax of ``state_probs``, -1 at no mass
    """

    start_state: int | np.ndarray
    output_probs: np.ndarray
    state_probs: np.ndarray
    predicted_pose: np.ndarray
    mass: np.ndarray
    likely_state: np.ndarray

    @property
    def predicted_outputs(self) -> np.ndarray:
        """int64[T]: argmax output per step (ties to the lowest index), -1 at no mass."""
        return np.where(self.mass > 0, np.argmax(self.output_probs, axis=-1), -1)


def _pose(state_probs: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """[..., S] x [S, D] -> [..., D]; states without a centroid are dropped and the rest renormalised."""
    has = np.all(np.isfinite(centroids), axis=1)  # [S]
    p = np.where(has, state_probs, 0.0)
    tot = p.sum(axis=-1, keepdims=True)
    c = np.where(has[:, None], centroids, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        pose = (p @ c) / tot
    return np.where(tot > 0, pose, np.nan)


def predict_batch(
    machine: Any,
    start_vectors: np.ndarray,
    inputs: np.ndarray,
    *,
    table: TransitionTable | None = None,
    centroids: np.ndarray | None = None,
) -> Prediction:
    """Open-loop prediction for N actions at once (Jacobsson 2006 §5; rules in the module docstring).

    Args:
        machine: a ``cryssmex_jax.Machine`` (uses ``quantize``, ``transitions``, ``model_vectors``).
        start_vectors: float[N, D] (or [D], shared by all actions) start state vectors.
        inputs: int[N, T] input symbols, -1 padding after each action's length.
        table, centroids: precomputed ``transition_table(machine)`` / ``state_centroids(machine)``
            (pass them when calling repeatedly with one machine).

    Returns:
        ``Prediction`` whose fields carry a leading ``[N]`` axis (``start_state`` int64[N]).
    """
    xs = np.asarray(inputs, dtype=np.int64)
    if xs.ndim != 2:
        raise ValueError(f"inputs: expected int[N, T], got shape {xs.shape}")
    sv = np.asarray(start_vectors, dtype=np.float64)
    if sv.ndim == 1:
        sv = np.broadcast_to(sv, (xs.shape[0], sv.shape[0]))
    if sv.ndim != 2 or sv.shape[0] != xs.shape[0]:
        raise ValueError(f"start_vectors: expected [{xs.shape[0]}, D] or [D], got {sv.shape}")
    table = transition_table(machine) if table is None else table
    centroids = state_centroids(machine) if centroids is None else centroids
    q0 = np.asarray(machine.quantize(np.ascontiguousarray(sv)), dtype=np.int64).reshape(-1)
    b0 = np.zeros((xs.shape[0], table.n_states))
    b0[np.arange(xs.shape[0]), q0] = 1.0
    out_p, st_p, mass = forward(table, b0, xs)
    pose = _pose(st_p, centroids)
    likely = np.where(mass > 0, np.argmax(st_p, axis=-1), -1)
    return Prediction(
        start_state=q0,
        output_probs=out_p,
        state_probs=st_p,
        predicted_pose=pose,
        mass=mass,
        likely_state=likely,
    )


def predict(machine: Any, start_vector: np.ndarray, inputs: np.ndarray) -> Prediction:
    """Open-loop prediction along one action: start_vector float[D], inputs int[T] -> ``Prediction``.

    Jacobsson 2006 §5 (parsing): the initial distribution is a point mass on the
    quantized start vector; ``P'(q') ∝ Σ_q P(q) Σ_y p(q', y | q, x)`` and
    ``P(y) ∝ Σ_q P(q) Σ_q' p(q', y | q, x)``; see the module docstring for how
    missing mass and the predicted pose are defined.
    """
    sv = np.asarray(start_vector, dtype=np.float64)
    xs = np.asarray(inputs, dtype=np.int64)
    if sv.ndim != 1:
        raise ValueError(f"start_vector: expected float[D], got shape {sv.shape}")
    if xs.ndim != 1:
        raise ValueError(f"inputs: expected int[T], got shape {xs.shape}")
    p = predict_batch(machine, sv[None, :], xs[None, :])
    return Prediction(
        start_state=int(p.start_state[0]),
        output_probs=p.output_probs[0],
        state_probs=p.state_probs[0],
        predicted_pose=p.predicted_pose[0],
        mass=p.mass[0],
        likely_state=p.likely_state[0],
    )


def _uncertainty(
    output_probs: np.ndarray, mass: np.ndarray, valid: np.ndarray, n_outputs: int
) -> np.ndarray:
    """[N, T, Y], [N, T], bool[N, T] -> float64[N] (the module docstring's rule)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        plogp = np.where(output_probs > 0, output_probs * np.log(output_probs), 0.0)
    h = -plogp.sum(axis=-1)  # [N, T]
    per_step = mass * h + (1.0 - mass) * math.log(n_outputs)
    # Clamp rounding noise (mass = 1 - 1e-16) so a covered deterministic action is exactly 0.
    per_step = np.where(np.abs(per_step) < 1e-12, 0.0, per_step)
    return np.where(valid, per_step, 0.0).sum(axis=-1)


def action_uncertainty_batch(
    machine: Any,
    start_vectors: np.ndarray,
    inputs: np.ndarray,
    *,
    table: TransitionTable | None = None,
) -> np.ndarray:
    """Uncertainty of N actions: float[N, D] or [D], int[N, T] (-1 padding) -> float64[N] nats.

    ``U = Σ_t [mass[t] · H(output_probs[t]) + (1 - mass[t]) · log|Y|]`` over each action's
    own steps (the seed paper's action uncertainty; module docstring for the rule).
    """
    xs = np.asarray(inputs, dtype=np.int64)
    table = transition_table(machine) if table is None else table
    centroids = np.zeros((table.n_states, 0))  # the pose is not needed here
    p = predict_batch(machine, start_vectors, xs, table=table, centroids=centroids)
    return _uncertainty(p.output_probs, p.mass, xs >= 0, table.n_outputs)


def action_uncertainty(machine: Any, start_vector: np.ndarray, inputs: np.ndarray) -> float:
    """Uncertainty of one action (nats): summed entropy of its predicted outputs, missing mass
    counted as ``log|Y|`` per unit per step (module docstring). start_vector float[D], inputs int[T].
    """
    sv = np.asarray(start_vector, dtype=np.float64)
    xs = np.asarray(inputs, dtype=np.int64)
    if sv.ndim != 1 or xs.ndim != 1:
        raise ValueError(
            f"action_uncertainty: expected start_vector float[D] and inputs int[T], got {sv.shape}, {xs.shape}"
        )
    return float(action_uncertainty_batch(machine, sv[None, :], xs[None, :])[0])
