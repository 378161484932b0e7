"""How recorded pushes become CrySSMEx event sequences, and the seeded train/held-out split.

Events (seed paper, Sec. 3; docs/cryssmex.md §1): one sequence per push, truncated at the push's
recorded length T_i: states s_0..s_T = the named components of [events] state (polyflap pose /
velocity, finger pose, motor features, the "rel.*" state in the polyflap's own frame;
``mp.Dataset.component``), inputs x_1..x_T = the dataset's
input symbols, outputs y_1..y_T = the dataset's output symbols (indices into mjx_polyflap.LABELS).

:func:`sequences_from_dataset` gives the states in raw units (or through a given normaliser);
:func:`fold_sequences` fits the ``cx.Normalizer`` of ``[events] normalize`` / ``scale`` on the
training pushes' frames and returns both sides normalised with it (the paper z-scores every
feature; the held-out pushes must not take part in the fit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import EvaluationConfig, EventsConfig

OUTPUT_PREFIX = "output."  # the previous-output indicator components (mp.COMPONENTS)

__all__ = [
    "OUTPUT_PREFIX",
    "Sequences",
    "fit_normalizer",
    "fold_sequences",
    "push_states",
    "sequences_from_dataset",
    "split_actions",
    "state_frames",
]


@dataclasses.dataclass(frozen=True)
class Sequences:
    """Event sequences of some pushes (one entry per push i).

    states:  float [T_i + 1, D]  (the [events] state components; raw or normalised, as built)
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

    def normalized(self, normalizer: cx.Normalizer) -> Sequences:
        """These sequences with every state vector through ``normalizer.apply`` (raw -> normalised)."""
        return dataclasses.replace(self, states=tuple(normalizer.apply(s) for s in self.states))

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


def push_states(dataset: mp.Dataset, cfg: EventsConfig, index: Sequence[int]) -> list[np.ndarray]:
    """float64 [T_i + 1, D] for each push ``i`` of ``index``: its frames 0..T_i of the [events]
    state components, raw units. A per-push motor feature (``"motor.angle"``) is repeated on every
    frame. Each component is read from the dataset once for all the pushes."""
    index = np.asarray(index, dtype=np.int64).reshape(-1)
    n_frames = np.asarray(dataset.poses).shape[1]
    block = np.empty((len(index), n_frames, len(cfg.components)))
    for k, name in enumerate(cfg.components):
        a = np.asarray(dataset.component(name))[index]
        block[:, :, k] = a[:, None] if a.ndim == 1 else a
    length = np.asarray(dataset.length)[index]
    return [block[j, : int(t) + 1] for j, t in enumerate(length)]


def state_frames(dataset: mp.Dataset, cfg: EventsConfig, i: int) -> np.ndarray:
    """float64 [T_i + 1, D]: push ``i``'s frames (:func:`push_states` of one push)."""
    return push_states(dataset, cfg, [i])[0]


def sequences_from_dataset(
    dataset: mp.Dataset,
    cfg: EventsConfig,
    index: Sequence[int],
    normalizer: cx.Normalizer | None = None,
) -> Sequences:
    """Event sequences of the pushes ``index`` (see module docstring): states in raw units, or
    ``normalizer.apply``-ed when one is given."""
    length = np.asarray(dataset.length)
    states, inputs, outputs = [], [], []
    for i, s in zip(index, push_states(dataset, cfg, index), strict=True):
        t = int(length[i])
        states.append(s if normalizer is None else normalizer.apply(s))
        inputs.append(np.asarray(dataset.inputs[i, :t], dtype=np.int64))
        outputs.append(np.asarray(dataset.output_symbols[i, :t], dtype=np.int64))
    return Sequences(
        tuple(states), tuple(inputs), tuple(outputs), np.asarray(index, dtype=np.int64)
    )


def fit_normalizer(
    dataset: mp.Dataset, cfg: EventsConfig, train_index: Sequence[int]
) -> cx.Normalizer:
    """The ``cx.Normalizer`` of ``cfg.normalize`` / ``cfg.scale`` fitted on every recorded frame
    s_0..s_T of the pushes ``train_index`` (mean / sd per component for "zscore"; the
    previous-output indicators "output.*" keep offset 0 / scale 1 under ``indicators = "unit"``)."""
    names = cfg.components
    frames = push_states(dataset, cfg, train_index)
    v = np.concatenate(frames) if frames else np.zeros((0, len(names)))
    if cfg.normalize == "zscore" and len(v) == 0:
        raise ValueError("fit_normalizer: normalize='zscore' needs at least one training push")
    fitted = cx.Normalizer.fit(v, names, cfg.normalize, cfg.scales)
    unit = [k for k, n in enumerate(names) if n.startswith(OUTPUT_PREFIX)]
    if cfg.normalize != "zscore" or cfg.indicators != "unit" or not unit:
        return fitted
    # The 0/1 indicators of y_t stay 0/1 (times their [events] scale): see EventsConfig.indicators.
    offset, scale = fitted.offset.copy(), fitted.scale.copy()
    offset[unit] = 0.0
    scale[unit] = 1.0 / np.asarray(cfg.scales, np.float64)[unit]
    return cx.Normalizer(offset, scale, names)


def fold_sequences(
    dataset: mp.Dataset,
    cfg: EventsConfig,
    train_index: Sequence[int],
    test_index: Sequence[int],
) -> tuple[Sequences, Sequences, cx.Normalizer]:
    """(train, test, normalizer): both sides' states normalised with the normaliser fitted on the
    TRAINING pushes' frames (:func:`fit_normalizer`); the test pushes take no part in the fit.

    Extract from ``train`` and score on these Sequences as they are; before saving the machine,
    ``machine.with_normalizer(normalizer)`` makes its methods take raw-unit vectors.
    """
    normalizer = fit_normalizer(dataset, cfg, train_index)
    train = sequences_from_dataset(dataset, cfg, train_index, normalizer)
    test = sequences_from_dataset(dataset, cfg, test_index, normalizer)
    return train, test, normalizer
