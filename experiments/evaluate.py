"""Events from a dataset, the train/held-out split, and the held-out evaluation of a machine.

Events (seed paper, Sec. 3; cryssmex.md §1): one sequence per push, truncated at the push's
recorded length T_i: states s_0..s_T = the polyflap pose components chosen in [events] (scaled),
inputs x_1..x_T = the dataset's input symbols, outputs y_1..y_T = the dataset's output symbols
(indices into mjx_polyflap.LABELS).

Evaluation (issue 4, "Evaluation in every run"): on every held-out push, start from the quantized
first pose (a point mass on Λ(s_0), cryssmex.md §5) and feed the push's input symbols; the machine
predicts a distribution over the next output at every step. Per step:

* **no mass**: the machine has no observed transition for the current belief and input
  (substochastic rows, cryssmex.md §2) -- also every step at or after an input symbol the machine
  has never seen (x >= machine.n_inputs). Such a step counts as a wrong prediction and its
  probability of the true output is the floor ``eps`` (EvaluationConfig.eps, default 1e-6).
* **accuracy**: the prediction is the most probable output (ties -> the lowest label index);
  correct when it equals the true output. ``accuracy_with_mass`` is the same over the steps
  with mass only.
* **log-likelihood per step**: mean over all held-out steps of ln max(p(true y), eps), with p the
  step's output distribution normalised over its mass (a true output of probability 0 under a
  distribution that has mass is floored the same way).

All pushes start from the same resting pose, so that open-loop prediction knows no more about a
push than its input symbols (it is compared with the per-input baseline below). The row
"one step from the observed pose" shows what the states carry: at every step it quantizes the
*observed* pose s_{t-1} and predicts y_t from p(y | Λ(s_{t-1}), x_t) (marginalised over q'); an
unobserved (state, input) pair is a no-mass step under the same rule.

Baselines in the same table, both one-state machines fitted on the training events:
``majority`` always predicts the training output distribution; ``per-input`` predicts the output
distribution of the input symbol in training (falling back to the majority distribution for a
symbol never seen in training -- the fraction of such steps is ``unseen_input_fraction``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from experiments.config import EvaluationConfig, EventsConfig

__all__ = [
    "Sequences",
    "evaluate_distributions",
    "evaluate_machine",
    "evaluate_machine_one_step",
    "evaluate_majority",
    "evaluate_per_input",
    "machine_output_probs",
    "one_step_probs",
    "sequences_from_dataset",
    "split_actions",
]


@dataclasses.dataclass(frozen=True)
class Sequences:
    """Event sequences of some pushes (lists, one entry per push i).

    states:  float [T_i + 1, D]  (scaled pose components)
    inputs:  int [T_i]
    outputs: int [T_i]
    index:   int [n] the pushes' indices in the dataset
    """

    states: tuple[np.ndarray, ...]
    inputs: tuple[np.ndarray, ...]
    outputs: tuple[np.ndarray, ...]
    index: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @property
    def n_steps(self) -> int:
        return int(sum(len(x) for x in self.inputs))

    def pairs(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(inputs int[T], outputs int[T]) per push, the format of experiments.compare."""
        return list(zip(self.inputs, self.outputs, strict=True))


def split_actions(n: int, cfg: EvaluationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split of push indices 0..n-1 -> (train int[n_train], held_out int[n_held]), sorted.

    n_held = round(held_out_fraction * n), at least 1 when the fraction is > 0 and n >= 2, and at
    most n - 1 (the machine needs one training push).
    """
    if n < 1:
        raise ValueError(f"split_actions: need at least one push, got n={n}")
    n_held = round(cfg.held_out_fraction * n)
    if cfg.held_out_fraction > 0 and n >= 2:
        n_held = max(n_held, 1)
    n_held = min(n_held, n - 1)
    perm = np.random.default_rng(cfg.seed).permutation(n)
    return np.sort(perm[n_held:]), np.sort(perm[:n_held])


def sequences_from_dataset(dataset: Any, cfg: EventsConfig, index: Sequence[int]) -> Sequences:
    """Event sequences of the pushes `index` of an mjx_polyflap Dataset (see module docstring)."""
    cols = np.asarray(cfg.indices)
    scale = np.asarray(cfg.scales, dtype=np.float64)
    length = np.asarray(dataset.length)
    states, inputs, outputs = [], [], []
    for i in index:
        t = int(length[i])
        pose = np.asarray(dataset.poses[i, : t + 1], dtype=np.float64)  # [T+1, 6]
        states.append(pose[:, cols] * scale[None, :])  # [T+1, D]
        inputs.append(np.asarray(dataset.inputs[i, :t], dtype=np.int64))
        outputs.append(np.asarray(dataset.output_symbols[i, :t], dtype=np.int64))
    return Sequences(
        tuple(states), tuple(inputs), tuple(outputs), np.asarray(index, dtype=np.int64)
    )


def machine_output_probs(machine: Any, start: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Predicted output distributions [T, n_outputs] of `machine` from state vector `start` [D].

    Steps from the first input symbol the machine has never seen (>= n_inputs) on are rows of 0
    (no mass); rows with mass are normalised to sum 1.
    """
    inputs = np.asarray(inputs, dtype=np.int64)
    n_out = int(machine.n_outputs)
    out = np.zeros((len(inputs), n_out), dtype=np.float64)
    unknown = np.flatnonzero((inputs < 0) | (inputs >= int(machine.n_inputs)))
    t_ok = int(unknown[0]) if len(unknown) else len(inputs)
    if t_ok > 0:
        p = np.asarray(machine.predict_outputs(np.asarray(start), inputs[:t_ok]), dtype=np.float64)
        out[:t_ok] = p.reshape(t_ok, n_out)
    mass = out.sum(axis=1, keepdims=True)  # [T, 1]
    np.divide(out, mass, out=out, where=mass > 0)
    return out


def evaluate_distributions(
    probs: Sequence[np.ndarray], outputs: Sequence[np.ndarray], eps: float
) -> dict[str, float]:
    """Accuracy / log-likelihood / no-mass fraction of per-step output distributions.

    probs: per push float [T_i, n_outputs] (rows sum to 1, or all 0 = no mass);
    outputs: per push int [T_i], the true output symbols. Rule for no mass: see module docstring.
    """
    if not probs:
        return {
            "accuracy": math.nan,
            "accuracy_with_mass": math.nan,
            "log_likelihood_per_step": math.nan,
            "no_mass_fraction": math.nan,
            "n_steps": 0,
        }
    p = np.concatenate([np.asarray(a, dtype=np.float64) for a in probs], axis=0)  # [S, n_out]
    y = np.concatenate([np.asarray(a, dtype=np.int64) for a in outputs])  # [S]
    if len(y) == 0:
        return {
            "accuracy": math.nan,
            "accuracy_with_mass": math.nan,
            "log_likelihood_per_step": math.nan,
            "no_mass_fraction": math.nan,
            "n_steps": 0,
        }
    has_mass = p.sum(axis=1) > 0
    pred = np.argmax(p, axis=1)  # ties -> lowest index
    correct = has_mass & (pred == y)
    p_true = np.where(y < p.shape[1], p[np.arange(len(y)), np.minimum(y, p.shape[1] - 1)], 0.0)
    ll = np.log(np.maximum(p_true, eps))
    return {
        "accuracy": float(correct.mean()),
        "accuracy_with_mass": float(correct[has_mass].mean()) if has_mass.any() else math.nan,
        "log_likelihood_per_step": float(ll.mean()),
        "no_mass_fraction": float(1.0 - has_mass.mean()),
        "n_steps": len(y),
    }


def _unseen_fraction(train: Sequences, held: Sequences) -> float:
    if held.n_steps == 0:
        return math.nan
    seen = np.unique(np.concatenate(train.inputs)) if train.n_steps else np.zeros(0, np.int64)
    x = np.concatenate(held.inputs)
    return float(1.0 - np.isin(x, seen).mean())


def _output_distribution(outputs: np.ndarray, n_outputs: int) -> np.ndarray:
    counts = np.bincount(outputs, minlength=n_outputs).astype(np.float64)[:n_outputs]
    return counts / max(counts.sum(), 1.0)


def _baseline_row(
    method: str, probs: list[np.ndarray], train: Sequences, held: Sequences, eps: float, t0: float
) -> dict[str, Any]:
    """A one-state baseline's table row from its per-step output distributions."""
    return {
        "method": method,
        **evaluate_distributions(probs, held.outputs, eps),
        "unseen_input_fraction": _unseen_fraction(train, held),
        "n_states": 1,
        "seconds": time.perf_counter() - t0,
    }


def evaluate_majority(
    train: Sequences, held: Sequences, n_outputs: int, eps: float
) -> dict[str, Any]:
    """Baseline: always the training output distribution (prediction = its most frequent output)."""
    t0 = time.perf_counter()
    y_train = np.concatenate(train.outputs) if train.n_steps else np.zeros(0, np.int64)
    dist = _output_distribution(y_train, n_outputs)
    probs = [np.broadcast_to(dist, (len(y), n_outputs)) for y in held.outputs]
    return _baseline_row("baseline: majority output", probs, train, held, eps, t0)


def evaluate_per_input(
    train: Sequences, held: Sequences, n_outputs: int, eps: float
) -> dict[str, Any]:
    """Baseline: the training output distribution of each input symbol (majority fallback)."""
    t0 = time.perf_counter()
    x_train = np.concatenate(train.inputs) if train.n_steps else np.zeros(0, np.int64)
    y_train = np.concatenate(train.outputs) if train.n_steps else np.zeros(0, np.int64)
    majority = _output_distribution(y_train, n_outputs)
    table: dict[int, np.ndarray] = {}
    for x in np.unique(x_train):
        table[int(x)] = _output_distribution(y_train[x_train == x], n_outputs)
    probs = [
        np.stack([table.get(int(x), majority) for x in xs]) if len(xs) else np.zeros((0, n_outputs))
        for xs in held.inputs
    ]
    return _baseline_row(
        "baseline: most frequent output per input symbol", probs, train, held, eps, t0
    )


def evaluate_machine(
    machine: Any, train: Sequences, held: Sequences, eps: float, *, method: str = "CrySSMEx"
) -> dict[str, Any]:
    """Held-out metrics of an extracted machine (rules in the module docstring)."""
    t0 = time.perf_counter()
    probs = [
        machine_output_probs(machine, s[0], x)
        for s, x in zip(held.states, held.inputs, strict=True)
    ]
    row = evaluate_distributions(probs, held.outputs, eps)
    return {
        "method": method,
        **row,
        "unseen_input_fraction": _unseen_fraction(train, held),
        "n_states": int(machine.n_states),
        "seconds": time.perf_counter() - t0,
    }


def one_step_probs(machine: Any, states: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """p(y_t | Λ(s_{t-1}), x_t) for one push: states float [T+1, D], inputs int [T] -> [T, n_out].

    From the machine's transition counts, marginalised over the next state; rows of 0 where the
    machine never observed the pair (Λ(s_{t-1}), x_t).
    """
    n_out = int(machine.n_outputs)
    inputs = np.asarray(inputs, dtype=np.int64)
    out = np.zeros((len(inputs), n_out), dtype=np.float64)
    if len(inputs) == 0:
        return out
    q = np.asarray(machine.quantize(np.asarray(states[:-1])), dtype=np.int64)  # [T]
    t = machine.transitions
    tq, tx = np.asarray(t.q, np.int64), np.asarray(t.x, np.int64)
    ty, tn = np.asarray(t.y, np.int64), np.asarray(t.count, np.float64)
    for i, (qi, xi) in enumerate(zip(q, inputs, strict=True)):
        hit = (tq == qi) & (tx == xi)
        if hit.any():
            out[i] = np.bincount(ty[hit], weights=tn[hit], minlength=n_out)[:n_out]
    mass = out.sum(axis=1, keepdims=True)
    np.divide(out, mass, out=out, where=mass > 0)
    return out


def evaluate_machine_one_step(
    machine: Any,
    train: Sequences,
    held: Sequences,
    eps: float,
    *,
    method: str = "CrySSMEx (one step from the observed pose)",
) -> dict[str, Any]:
    """Held-out metrics of p(y_t | Λ(s_{t-1}), x_t): the machine read with the observed poses."""
    t0 = time.perf_counter()
    probs = [one_step_probs(machine, s, x) for s, x in zip(held.states, held.inputs, strict=True)]
    row = evaluate_distributions(probs, held.outputs, eps)
    return {
        "method": method,
        **row,
        "unseen_input_fraction": _unseen_fraction(train, held),
        "n_states": int(machine.n_states),
        "seconds": time.perf_counter() - t0,
    }
