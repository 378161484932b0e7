"""A fold's data (train / test event sequences, outcomes, action parameters) and its partitions."""

from __future__ import annotations

import dataclasses

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ExperimentConfig
from experiments.events import Sequences, fold_sequences

__all__ = ["FoldData", "fold_data", "inner_fold", "kfold_split", "selection_split"]


@dataclasses.dataclass(frozen=True)
class FoldData:
    """What a fold's predictions are made from (all arrays of the test pushes unless named)."""

    train: Sequences
    test: Sequences
    outcome_train: np.ndarray  # int [B_train] outcome class (mp.OUTCOMES)
    outcome_test: np.ndarray  # int [B]
    actions_train: np.ndarray  # float [B_train, F] action parameters (z-scored motor features)
    actions_test: np.ndarray  # float [B, F]
    n_outputs: int
    n_outcomes: int
    rest_output: int  # the output y_0 "before" a push: the polyflap is at rest (label 0.0)


def _flat(seqs: tuple[np.ndarray, ...]) -> np.ndarray:
    return np.concatenate(seqs) if len(seqs) else np.zeros(0, np.int64)


def _alphabet(fd: FoldData) -> np.ndarray:
    """The input symbols of the fold's training and test pushes (no label is read)."""
    return np.unique(np.concatenate([_flat(fd.train.inputs), _flat(fd.test.inputs)]))


def fold_data(
    dataset: mp.Dataset, config: ExperimentConfig, train_idx, test_idx
) -> tuple[FoldData, cx.Normalizer]:
    """The event sequences (and outcomes, action parameters) of one fold's train / test pushes.

    The ONE place the events are built for extraction and evaluation: both sets are normalised
    with the normaliser fitted on the training pushes (``events.fold_sequences``).
    """
    train, test, normalizer = fold_sequences(dataset, config.events, train_idx, test_idx)
    outcome = np.asarray(dataset.outcome, np.int64)
    actions = np.asarray(dataset.motor_features, np.float64)
    tr, te = np.asarray(train_idx, np.int64), np.asarray(test_idx, np.int64)
    fd = FoldData(
        train=train,
        test=test,
        outcome_train=outcome[tr],
        outcome_test=outcome[te],
        actions_train=actions[tr],
        actions_test=actions[te],
        n_outputs=len(mp.LABELS),
        n_outcomes=len(mp.OUTCOMES),
        rest_output=mp.LABELS.index(0.0),
    )
    return fd, normalizer


def kfold_split(n: int, folds: int, seed: int) -> tuple[np.ndarray, ...]:
    """Seeded k-fold partition of pushes 0..n-1: the held-out pushes of each fold, sorted.

    A permutation by ``numpy.random.default_rng(seed)`` cut into ``folds`` parts of sizes
    differing by at most one (``numpy.array_split``); every push is held out exactly once.
    """
    if folds < 2 or folds > n:
        raise ValueError(f"kfold_split: need 2 <= folds <= n pushes, got folds={folds}, n={n}")
    perm = np.random.default_rng(seed).permutation(n)
    return tuple(np.sort(p).astype(np.int64) for p in np.array_split(perm, folds))


def selection_split(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded (fit, selection) positions of a fold's n training pushes, sorted; >= 1 in each.

    The inner split every method's settings are chosen on (IOAlergia's (encoding, eps) in
    ``experiments.peers``, the smoothing weight λ of every method): ``round(fraction * n)``
    pushes, drawn by ``numpy.random.default_rng([seed, 11])``, are scored, the rest fit.
    """
    if n < 2:
        raise ValueError(f"selection_split: need at least 2 training pushes, got {n}")
    n_sel = min(max(round(fraction * n), 1), n - 1)
    perm = np.random.default_rng([seed, 11]).permutation(n)
    return np.sort(perm[n_sel:]), np.sort(perm[:n_sel])


def inner_fold(fd: FoldData, fit: np.ndarray, sel: np.ndarray) -> FoldData:
    """A fold made of ``fd``'s training pushes only: positions ``fit`` train, ``sel`` are
    scored (no test push enters it). Its sequences keep ``fd``'s normalisation (fitted on all
    of ``fd``'s training pushes, selection pushes included: their poses, never their labels)."""
    return dataclasses.replace(
        fd,
        train=fd.train.subset(fit),
        test=fd.train.subset(sel),
        outcome_train=fd.outcome_train[fit],
        outcome_test=fd.outcome_train[sel],
        actions_train=fd.actions_train[fit],
        actions_test=fd.actions_train[sel],
    )
