"""Held-out evaluation: one scorer, one probability floor, every method's table row.

Every machine row is a :func:`cryssmex_jax.forward` pass (the one forward kernel) over the
machine's transitions, scored by :func:`score`:

* **open loop** (row "CrySSMEx"): on every held-out push, start from the quantized first pose
  (a point mass on Λ(s_0), cryssmex.md §5) and feed the push's input symbols; the machine
  predicts a distribution over the next output at every step.
* **one step from the observed pose**: at every step the belief is reset to the quantized
  *observed* pose Λ(s_{t-1}) (``observed_states`` at every step), so ``y_t`` is predicted from
  ``p(y | Λ(s_{t-1}), x_t)`` marginalised over q'. It shows what the states carry.
* the **AALpy IOAlergia** model (``experiments.aalpy``) is scored by the same open-loop pass
  from its initial state.

The scoring rule (:func:`score`), per step:

* **no mass**: the machine has no observed transition for the current belief and input
  (substochastic rows, cryssmex.md §2) -- also every step at or after an input symbol the machine
  has never seen. Such a step counts as a wrong prediction and its probability of the true
  output is the floor :data:`PROB_FLOOR`.
* **accuracy**: the prediction is the most probable output (ties -> the lowest label index);
  correct when it equals the true output. ``accuracy_with_mass`` is the same over the steps
  with mass only.
* **log-likelihood per step**: mean over all held-out steps of ln max(p(true y), PROB_FLOOR),
  with p the step's output distribution normalised over its mass (a true output of probability 0
  under a distribution that has mass is floored the same way).

All pushes start from the same resting pose, so open-loop prediction knows no more about a push
than its input symbols (it is compared with the per-input baseline below).

Baselines in the same table, both one-state machines fitted on the training events:
``majority`` always predicts the training output distribution; ``per-input`` predicts the output
distribution of the input symbol in training (falling back to the majority distribution for a
symbol never seen in training -- the fraction of such steps is ``unseen_input_fraction``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

import cryssmex_jax as cx
from experiments.events import Sequences

__all__ = [
    "METHOD_AALPY",
    "METHOD_MACHINE",
    "METHOD_MAJORITY",
    "METHOD_ONE_STEP",
    "METHOD_PER_INPUT",
    "METHOD_TRAINING",
    "PROB_FLOOR",
    "EvalRow",
    "Scores",
    "evaluate_machine",
    "evaluate_machine_one_step",
    "evaluate_majority",
    "evaluate_per_input",
    "evaluate_transitions",
    "one_step_probs",
    "open_loop_probs",
    "score",
]

# Probability floor of the log-likelihood: a step without mass scores ln 1e-6 = -13.8 nats, about
# ten times the worst per-step loss of a real prediction on the paper run (min p ~ 1e-2 -> -4.6),
# so a missing prediction is clearly worse than any made one but does not swamp the mean.
PROB_FLOOR = 1e-6

# Method names of the table rows (the display labels; code keys rows on these constants).
METHOD_MACHINE = "CrySSMEx"
METHOD_ONE_STEP = "CrySSMEx (one step from the observed pose)"
METHOD_TRAINING = "CrySSMEx (training pushes)"
METHOD_MAJORITY = "baseline: majority output"
METHOD_PER_INPUT = "baseline: most frequent output per input symbol"
METHOD_AALPY = "AALpy IOAlergia"


@dataclasses.dataclass(frozen=True)
class Scores:
    """What :func:`score` measures over the valid steps of a batch (module docstring rules)."""

    accuracy: float
    accuracy_with_mass: float
    log_likelihood_per_step: float
    no_mass_fraction: float
    n_steps: int


def score(output_probs: np.ndarray, outputs: np.ndarray) -> Scores:
    """Score predicted output distributions against the true outputs (the one scorer).

    output_probs: float [B, T, Y] (rows sum to 1, or all 0 = no mass);
    outputs: int [B, T] true output symbols, -1 = padding (not scored).
    Steps are taken push by push in order, so the means are reproducible bit for bit.
    """
    p_all = np.asarray(output_probs, dtype=np.float64)
    y_all = np.asarray(outputs, dtype=np.int64)
    if p_all.ndim != 3 or y_all.shape != p_all.shape[:2]:
        raise ValueError(
            f"score: expected output_probs [B, T, Y] and outputs [B, T], got {p_all.shape}, "
            f"{y_all.shape}"
        )
    valid = y_all >= 0
    p, y = p_all[valid], y_all[valid]  # [S, Y], [S]
    if len(y) == 0:
        return Scores(math.nan, math.nan, math.nan, math.nan, 0)
    if y.max() >= p.shape[1]:
        raise ValueError(f"score: output symbol {y.max()} >= Y = {p.shape[1]}")
    has_mass = p.sum(axis=1) > 0
    pred = np.argmax(p, axis=1)  # ties -> lowest index
    correct = has_mass & (pred == y)
    ll = np.log(np.maximum(p[np.arange(len(y)), y], PROB_FLOOR))
    return Scores(
        accuracy=float(correct.mean()),
        accuracy_with_mass=float(correct[has_mass].mean()) if has_mass.any() else math.nan,
        log_likelihood_per_step=float(ll.mean()),
        no_mass_fraction=float(1.0 - has_mass.mean()),
        n_steps=len(y),
    )


@dataclasses.dataclass(frozen=True)
class EvalRow:
    """One row of the held-out table (``evaluation.json`` rows; report and sweep read these).

    eps: IOAlergia's Hoeffding parameter (the AALpy row only). error: why a row has no scores.
    """

    method: str
    accuracy: float
    accuracy_with_mass: float
    log_likelihood_per_step: float
    no_mass_fraction: float
    n_steps: int
    unseen_input_fraction: float
    n_states: int
    seconds: float
    eps: float | None = None
    error: str = ""

    @classmethod
    def of(
        cls, method: str, s: Scores, unseen: float, n_states: int, seconds: float, **extra: Any
    ) -> EvalRow:
        return cls(
            method,
            s.accuracy,
            s.accuracy_with_mass,
            s.log_likelihood_per_step,
            s.no_mass_fraction,
            s.n_steps,
            unseen,
            n_states,
            seconds,
            **extra,
        )

    @classmethod
    def failed(cls, method: str, error: str) -> EvalRow:
        nan = math.nan
        return cls(method, nan, nan, nan, nan, 0, nan, 0, 0.0, error=error)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if self.eps is None:
            del d["eps"]
        if not self.error:
            del d["error"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvalRow:
        nan = math.nan
        f = {k: (nan if v is None else v) for k, v in d.items()}  # NaN is stored as null
        f.setdefault("accuracy_with_mass", nan)
        return cls(**f)


def unseen_input_fraction(train: Sequences, held: Sequences) -> float:
    """Fraction of held-out steps whose input symbol never occurs in the training pushes."""
    if held.n_steps == 0:
        return math.nan
    seen = np.unique(np.concatenate(train.inputs)) if train.n_steps else np.zeros(0, np.int64)
    x = np.concatenate(held.inputs)
    return float(1.0 - np.isin(x, seen).mean())


def _normalised(out_p: np.ndarray) -> np.ndarray:
    """Rows with mass scaled to sum exactly 1 (forward's rows do up to rounding)."""
    mass = out_p.sum(axis=2, keepdims=True)  # [B, T, 1]
    return np.divide(out_p, mass, out=np.zeros_like(out_p), where=mass > 0)


def open_loop_probs(
    table: cx.Transitions, n_states: int, n_outputs: int, q0: np.ndarray, inputs: np.ndarray
) -> np.ndarray:
    """[B, T, Y] open-loop output distributions from start states ``q0`` int[B] (forward)."""
    b0 = np.zeros((len(q0), n_states))
    b0[np.arange(len(q0)), q0] = 1.0
    out_p, _, _ = cx.forward(table, b0, inputs, n_outputs=n_outputs)
    return _normalised(out_p)


def one_step_probs(machine: cx.Machine, seqs: Sequences) -> np.ndarray:
    """[B, T, Y]: p(y_t | Λ(s_{t-1}), x_t), the belief reset to the observed pose at every step."""
    qs = seqs.observed_states(machine.quantize)
    b0 = np.zeros((len(seqs), machine.n_states))
    out_p, _, _ = cx.forward(
        machine.transitions,
        b0,
        seqs.padded_inputs(),
        n_outputs=machine.n_outputs,
        observed_states=qs,
    )
    return _normalised(out_p)


def evaluate_machine(
    machine: cx.Machine, train: Sequences, held: Sequences, *, method: str = METHOD_MACHINE
) -> EvalRow:
    """Held-out open-loop metrics of an extracted machine (rules in the module docstring)."""
    t0 = time.perf_counter()
    q0 = machine.quantize(held.first_states()) if len(held) else np.zeros(0, np.int64)
    probs = open_loop_probs(
        machine.transitions, machine.n_states, machine.n_outputs, q0, held.padded_inputs()
    )
    s = score(probs, held.padded_outputs())
    return EvalRow.of(
        method,
        s,
        unseen_input_fraction(train, held),
        machine.n_states,
        time.perf_counter() - t0,
    )


def evaluate_machine_one_step(
    machine: cx.Machine, train: Sequences, held: Sequences, *, method: str = METHOD_ONE_STEP
) -> EvalRow:
    """Held-out metrics of p(y_t | Λ(s_{t-1}), x_t): the machine read with the observed poses."""
    t0 = time.perf_counter()
    s = score(one_step_probs(machine, held), held.padded_outputs())
    return EvalRow.of(
        method,
        s,
        unseen_input_fraction(train, held),
        machine.n_states,
        time.perf_counter() - t0,
    )


def evaluate_transitions(
    method: str,
    table: cx.Transitions,
    n_states: int,
    q0: int,
    train: Sequences,
    held: Sequences,
    *,
    n_outputs: int,
    seconds: float,
    eps: float | None = None,
) -> EvalRow:
    """Open-loop metrics of any sparse model from its initial state ``q0`` (the AALpy row)."""
    probs = open_loop_probs(
        table, n_states, n_outputs, np.full(len(held), q0, np.int64), held.padded_inputs()
    )
    s = score(probs, held.padded_outputs())
    return EvalRow.of(method, s, unseen_input_fraction(train, held), n_states, seconds, eps=eps)


def _output_distribution(outputs: np.ndarray, n_outputs: int) -> np.ndarray:
    counts = np.bincount(outputs, minlength=n_outputs).astype(np.float64)[:n_outputs]
    return counts / max(counts.sum(), 1.0)


def _baseline_row(
    method: str, probs: np.ndarray, train: Sequences, held: Sequences, t0: float
) -> EvalRow:
    """A one-state baseline's table row from its per-step output distributions [B, T, Y]."""
    s = score(probs, held.padded_outputs())
    return EvalRow.of(method, s, unseen_input_fraction(train, held), 1, time.perf_counter() - t0)


def evaluate_majority(train: Sequences, held: Sequences, n_outputs: int) -> EvalRow:
    """Baseline: always the training output distribution (prediction = its most frequent output)."""
    t0 = time.perf_counter()
    y_train = np.concatenate(train.outputs) if train.n_steps else np.zeros(0, np.int64)
    dist = _output_distribution(y_train, n_outputs)
    xs = held.padded_inputs()
    probs = np.broadcast_to(dist, (*xs.shape, n_outputs))
    return _baseline_row(METHOD_MAJORITY, probs, train, held, t0)


def evaluate_per_input(train: Sequences, held: Sequences, n_outputs: int) -> EvalRow:
    """Baseline: the training output distribution of each input symbol (majority fallback)."""
    t0 = time.perf_counter()
    x_train = np.concatenate(train.inputs) if train.n_steps else np.zeros(0, np.int64)
    y_train = np.concatenate(train.outputs) if train.n_steps else np.zeros(0, np.int64)
    majority = _output_distribution(y_train, n_outputs)
    seen = np.unique(x_train)
    dists = np.stack(
        [_output_distribution(y_train[x_train == x], n_outputs) for x in seen] + [majority]
    )  # [n_seen + 1, Y]: the last row is the fallback
    xs = held.padded_inputs()
    pos = np.searchsorted(seen, xs)
    known = (pos < len(seen)) & (
        seen[np.minimum(pos, max(len(seen) - 1, 0))] == xs if len(seen) else False
    )
    probs = dists[np.where(known, pos, len(seen))]  # [B, T, Y]
    return _baseline_row(METHOD_PER_INPUT, probs, train, held, t0)
