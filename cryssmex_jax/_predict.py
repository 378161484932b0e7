"""Prediction and action uncertainty with an extracted machine (Jacobsson 2006, §5 "parsing").

An extracted substochastic sequential machine (SSM, see ``docs/cryssmex.md`` §2) is
used as a predictor: from a start vector, keep a distribution over states and push
it through ``p(q', y | q, x)`` along an action's input sequence. What comes out is
the predicted output distribution per step, the state distribution, a predicted
state vector (pose) and the probability mass that stayed on observed transitions.
The *uncertainty* of an action (seed paper: "the extracted automata give a measure
of how uncertain the consequences of an action are") is the summed entropy of its
predicted outputs, with unobserved transitions counted as maximally uncertain.

Every prediction here is one open-loop call of :func:`cryssmex_jax.forward` over the
machine's :class:`Transitions`; a single action is the batch of one.

The rules, stated once (they are what the tests check):

* **Substochastic propagation.** ``b_0`` is a point mass on ``quantize(start)``.
  Step ``t`` (input ``x_t``) forms ``J_t(y, q') = Σ_q b_{t-1}(q) p(q', y | q, x_t)``;
  ``mass[t]`` is the probability that every transition up to ``t`` was observed in
  training (the product of the step masses ``Σ J_t``); mass lost at an unobserved
  ``(q, x)`` never comes back.
* **Output distribution** ``output_probs[t] = Σ_q' J_t(·, q') / Σ J_t``: the
  output distribution given that the machine knows where it is. All-zero row
  when ``mass[t] == 0`` ("report it, don't invent a prediction", §5).
* **State distribution** ``state_probs[t] = Σ_y J_t(y, ·) / Σ J_t`` (all-zero at no mass).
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

import numpy as np

from cryssmex_jax._forward import check_symbols, forward
from cryssmex_jax._machine import Machine

__all__ = ["PredictResult", "action_uncertainty", "predict"]


def _centroids(machine: Machine) -> np.ndarray:
    """Centroid ``c_q`` of each state's model vectors: float64[n_states, D], NaN rows for none."""
    out = np.full((machine.n_states, machine.dim), np.nan)
    for q in range(machine.n_states):
        v = np.asarray(machine.model_vectors(q), dtype=np.float64)
        if v.shape[0] > 0:
            out[q] = v.mean(axis=0)
    return out


@dataclasses.dataclass(frozen=True)
class PredictResult:
    """What a machine predicts along N actions (``T`` steps, rules in the module docstring).

    Fields:
        start_state: int64[N] -- ``quantize(start_vector)``
        output_probs: float64[N, T, n_outputs] -- p(y_t | x_1..t), all-zero at no mass
        state_probs: float64[N, T, n_states] -- p(q_t | x_1..t), all-zero at no mass
        predicted_pose: float64[N, T, D] -- ``Σ_q state_probs[t, q] · c_q``, NaN at no mass
            ([N, T, 0] when ``predict(..., pose=False)``)
        mass: float64[N, T] -- probability that transitions 1..t were all observed
        likely_state: int64[N, T] -- argmax of ``state_probs``, -1 at no mass
    """

    start_state: np.ndarray
    output_probs: np.ndarray
    state_probs: np.ndarray
    predicted_pose: np.ndarray
    mass: np.ndarray
    likely_state: np.ndarray

    @property
    def predicted_outputs(self) -> np.ndarray:
        """int64[N, T]: argmax output per step (ties to the lowest index), -1 at no mass."""
        return np.where(self.mass > 0, np.argmax(self.output_probs, axis=-1), -1)

    def uncertainty(self, inputs: np.ndarray) -> np.ndarray:
        """float64[N] nats: the module docstring's ``U`` of these predictions over the steps of
        ``inputs`` int[N, T] that are not padding (:func:`action_uncertainty` without a second
        pass, for a caller that needs the prediction too)."""
        valid = np.asarray(inputs).reshape(self.mass.shape) >= 0
        return _uncertainty(self.output_probs, self.mass, valid, self.output_probs.shape[-1])


def _pose(state_probs: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """[..., S] x [S, D] -> [..., D]; states without a centroid are dropped and the rest renormalised."""
    has = np.all(np.isfinite(centroids), axis=1)  # [S]
    p = np.where(has, state_probs, 0.0)
    tot = p.sum(axis=-1, keepdims=True)
    c = np.where(has[:, None], centroids, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        pose = (p @ c) / tot
    return np.where(tot > 0, pose, np.nan)


def _batch(start_vectors, inputs, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(float64[N, D], int[N, T]); a start [D] with inputs [T] is the batch of one. ``dim``: the
    machine's D."""
    try:
        sv = np.asarray(start_vectors, dtype=np.float64)
        xs = np.asarray(inputs)
    except (TypeError, ValueError) as e:  # ragged lists, non-numbers
        raise ValueError(f"start_vectors / inputs: not arrays of numbers ({e})") from None
    given = xs.shape
    if xs.ndim == 1:
        xs = xs[None, :]
        if sv.ndim == 1:
            sv = sv[None, :]
    if xs.ndim != 2:
        raise ValueError(f"inputs: expected int[N, T] or int[T], got shape {xs.shape}")
    if sv.ndim == 1:
        sv = np.broadcast_to(sv, (xs.shape[0], sv.shape[0]))
    if sv.ndim != 2 or sv.shape[0] != xs.shape[0] or sv.shape[1] != dim:
        raise ValueError(
            f"start_vectors: expected [{xs.shape[0]}, {dim}] or [{dim}] for inputs of shape "
            f"{given}, got {np.shape(start_vectors)}"
        )
    return sv, xs


def predict(
    machine: Machine,
    start_vectors: np.ndarray,
    inputs: np.ndarray,
    *,
    pose: bool = True,
    unseen: str = "error",
) -> PredictResult:
    """Open-loop prediction for N actions at once (Jacobsson 2006 §5; rules in the module docstring).

    Args:
        machine: the extracted machine.
        start_vectors: float[N, D] start state vectors, or [D] shared by all actions.
        inputs: int[N, T] input symbols, -1 padding after each action's length; int[T] with a
            start [D] is the batch of one.
        pose: compute ``predicted_pose`` (False skips it: the field is [N, T, 0]).
        unseen: ``"error"`` (default): an input symbol the machine never observed raises
            ``cx.InputError`` naming it; ``"no_mass"``: its transitions carry no mass (the
            uncertainty rule counts them as ``log|Y|``).

    Returns:
        ``PredictResult`` whose fields carry a leading ``[N]`` axis.
    """
    sv, xs = _batch(start_vectors, inputs, machine.dim)
    xs = check_symbols(machine.transitions, xs, unseen)
    centroids = _centroids(machine) if pose else np.zeros((machine.n_states, 0))
    q0 = np.asarray(machine.quantize(np.ascontiguousarray(sv)), dtype=np.int64).reshape(-1)
    b0 = np.zeros((xs.shape[0], machine.n_states))
    b0[np.arange(xs.shape[0]), q0] = 1.0
    out_p, st_p, mass = forward(machine.transitions, b0, xs, n_outputs=machine.n_outputs)
    likely = np.where(mass > 0, np.argmax(st_p, axis=-1), -1)
    return PredictResult(
        start_state=q0,
        output_probs=out_p,
        state_probs=st_p,
        predicted_pose=_pose(st_p, centroids),
        mass=mass,
        likely_state=likely,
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


def action_uncertainty(
    machine: Machine, start_vectors: np.ndarray, inputs: np.ndarray, *, unseen: str = "error"
) -> np.ndarray:
    """Uncertainty of N actions (nats): float[N, D] or [D], int[N, T] (-1 padding) -> float64[N].

    ``U = Σ_t [mass[t] · H(output_probs[t]) + (1 - mass[t]) · log|Y|]`` over each action's
    own steps (the seed paper's action uncertainty; module docstring for the rule). A start
    [D] with inputs int[T] is the batch of one. ``unseen``: as in :func:`predict`
    (``"no_mass"`` to rank actions with new symbols).
    """
    sv, xs = _batch(start_vectors, inputs, machine.dim)
    return predict(machine, sv, xs, pose=False, unseen=unseen).uncertainty(xs)
