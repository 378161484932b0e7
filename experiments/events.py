"""How recorded pushes become CrySSMEx event sequences, and the seeded train/held-out split.

Events (seed paper, Sec. 3; cryssmex.md §1): one sequence per push, truncated at the push's
recorded length T_i: states s_0..s_T = the polyflap pose components chosen in [events] (scaled),
inputs x_1..x_T = the dataset's input symbols, outputs y_1..y_T = the dataset's output symbols
(indices into mjx_polyflap.LABELS).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

import mjx_polyflap as mp
from experiments.config import EvaluationConfig, EventsConfig

__all__ = ["Sequences", "sequences_from_dataset", "split_actions"]


@dataclasses.dataclass(frozen=True)
class Sequences:
    """Event sequences of some pushes (one entry per push i).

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
        """(inputs int[T], outputs int[T]) per push: what a symbols-only learner (AALpy) sees."""
        return list(zip(self.inputs, self.outputs, strict=True))

    def subset(self, index: Sequence[int]) -> Sequences:
        """The sequences at positions ``index`` of this set (in that order)."""
        idx = np.asarray(index, dtype=np.int64)
        return Sequences(
            tuple(self.states[i] for i in idx),
            tuple(self.inputs[i] for i in idx),
            tuple(self.outputs[i] for i in idx),
            self.index[idx] if len(self.index) else idx,
        )

    def padded_inputs(self) -> np.ndarray:
        """int64 [n, T_max] input symbols, -1 after each push's length."""
        return _pad(self.inputs)

    def padded_outputs(self) -> np.ndarray:
        """int64 [n, T_max] output symbols, -1 after each push's length."""
        return _pad(self.outputs)

    def observed_states(self, quantize) -> np.ndarray:
        """int64 [n, T_max]: ``quantize(s_{t-1})`` for step t of each push, -1 after its length.

        ``quantize`` maps float [N, D] -> int [N] (``cx.Machine.quantize``); one call for all.
        """
        starts = [s[:-1] for s in self.states]  # [T_i, D]: the pose each step's input acts on
        flat = np.concatenate(starts) if starts else np.zeros((0, 0))
        q = np.asarray(quantize(flat), dtype=np.int64) if len(flat) else np.zeros(0, np.int64)
        out = np.full((len(self), max((len(x) for x in self.inputs), default=0)), -1, np.int64)
        k = 0
        for i, s in enumerate(starts):
            out[i, : len(s)] = q[k : k + len(s)]
            k += len(s)
        return out

    def first_states(self) -> np.ndarray:
        """float64 [n, D]: s_0 of every push."""
        return np.stack([s[0] for s in self.states]) if len(self) else np.zeros((0, 0))


def _pad(seqs: Sequence[np.ndarray]) -> np.ndarray:
    out = np.full((len(seqs), max((len(s) for s in seqs), default=0)), -1, dtype=np.int64)
    for i, s in enumerate(seqs):
        out[i, : len(s)] = s
    return out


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


def sequences_from_dataset(
    dataset: mp.Dataset, cfg: EventsConfig, index: Sequence[int]
) -> Sequences:
    """Event sequences of the pushes `index` of a dataset (see module docstring)."""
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
