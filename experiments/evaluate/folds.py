"""A fold's data (train / test event sequences, outcomes, action parameters) and its partitions."""

from __future__ import annotations

import dataclasses

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ExperimentConfig
from experiments.evaluate.splits import inner_split, selection_split
from experiments.events import Sequences, fold_sequences

__all__ = ["FoldData", "fold_data", "inner_fold", "inner_positions"]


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
    # (fit, selection) positions of the training pushes of a grouped split's inner split
    # (splits.inner_split); None: the pushes split (selection_split)
    inner: tuple[np.ndarray, np.ndarray] | None = None
    # int [B_train, 3] / [B, 3]: (start position, speed, angle in degrees) of each push (the
    # action table's cells); None where the fold was built without the grid actions
    grid_train: np.ndarray | None = None
    grid_test: np.ndarray | None = None


def _flat(seqs: tuple[np.ndarray, ...]) -> np.ndarray:
    return np.concatenate(seqs) if len(seqs) else np.zeros(0, np.int64)


def _alphabet(fd: FoldData) -> np.ndarray:
    """The input symbols of the fold's training and test pushes (no label is read)."""
    return np.unique(np.concatenate([_flat(fd.train.inputs), _flat(fd.test.inputs)]))


def fold_data(
    dataset: mp.Dataset, config: ExperimentConfig, train_idx, test_idx, kind: str = "pushes"
) -> tuple[FoldData, cx.Normalizer]:
    """The event sequences (and outcomes, action parameters) of one fold's train / test pushes.

    The ONE place the events are built for extraction and evaluation: both sets are normalised
    with the normaliser fitted on the training pushes (``events.fold_sequences``). ``kind``: the
    split the fold belongs to; a grouped kind's inner split (``FoldData.inner``) keeps its
    groups whole.
    """
    train, test, normalizer = fold_sequences(dataset, config.events, train_idx, test_idx)
    outcome = np.asarray(dataset.outcome, np.int64)
    actions = np.asarray(dataset.motor_features, np.float64)
    a = dataset.actions
    grid = np.stack([a.start_position, a.speed, a.angle], axis=1).astype(np.int64)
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
        grid_train=grid[tr],
        grid_test=grid[te],
    )
    if kind != "pushes":
        ev = config.evaluation
        inner = inner_split(dataset.actions, tr, kind, ev.selection_fraction, ev.seed)
        fd = dataclasses.replace(fd, inner=inner)
    return fd, normalizer


def inner_positions(fd: FoldData, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(fit, selection) positions of ``fd``'s training pushes: the fold's own grouped inner
    split when it has one, else :func:`selection_split` (the same draw for every method)."""
    if fd.inner is not None:
        return fd.inner
    return selection_split(len(fd.train), fraction, seed)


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
        inner=None,
        grid_train=None if fd.grid_train is None else fd.grid_train[fit],
        grid_test=None if fd.grid_train is None else fd.grid_train[sel],
    )
