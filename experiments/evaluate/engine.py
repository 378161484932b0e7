"""One fold scored: every method's predictions, the inner split that chooses λ, the scorer.

:func:`score_fold` is the one entry every caller scores a fold through (the pipeline, the
report's forecasts, ``compare``, the benchmarks); :func:`run_fold` is the per-fold driver of
the pipeline (extract on the fold's training pushes, score, write its own sub-directory).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ConfigError, ExperimentConfig
from experiments.evaluate.aggregate import EvalRecord, aggregate
from experiments.evaluate.baselines import baseline_predictions, next_state_baselines
from experiments.evaluate.folds import FoldData, fold_data, inner_fold, inner_positions
from experiments.evaluate.keys import BASELINES, MODE_FORECAST, MODE_TRAINING, PAIRED_TEST
from experiments.evaluate.lookups import lookup_predictions
from experiments.evaluate.modes import machine_predictions
from experiments.evaluate.scoring import (
    PROB_FLOOR,
    FoldScore,
    Prediction,
    attach_inner,
    fold_scores,
)
from experiments.evaluate.splits import (
    SPLIT_TABLES,
    Fold,
    inner_split,
    outer_folds,
    selection_split,
    unit_name,
)
from experiments.events import Sequences
from experiments.records import ExtractionRecord
from experiments.rundir import RunDir, log

__all__ = [
    "aggregate_tables",
    "compare_predictions",
    "evaluation_json",
    "evaluation_units",
    "fold_predictions",
    "records_of",
    "rescore_peers",
    "run_fold",
    "score_fold",
    "training_predictions",
]

IterationHook = Callable[[cx.IterationRecord], None]


def _extract(
    config: ExperimentConfig, train: Sequences, checkpoint_dir: Path, hook: IterationHook | None
) -> cx.ExtractResult:
    """The extract stage's checkpointed extraction (its progress bar included)."""
    from experiments.stages.extract import extract_events  # lazy: the stages import this

    return extract_events(config, train, checkpoint_dir, hook)


def fold_predictions(
    config: ExperimentConfig, machine: cx.Machine | None, fd: FoldData, *, to_end: bool = True
) -> list[Prediction]:
    """Every row of one fold: the machine in every mode, the baselines, the peers if asked
    (``machine = None``: the baselines and the peers only). ``to_end`` False: no row of the
    forecast to the push's end (the machine's and the baselines' forecasts then run only
    max(horizons) steps: the active loop's scorer, whose curves use one horizon)."""
    ev = config.evaluation
    bo = ev.backoff
    preds: list[Prediction] = []
    if machine is not None:
        preds += machine_predictions(
            machine,
            fd,
            horizons=ev.horizons,
            filter_outputs=ev.filter_outputs,
            backoff=bo,
            to_end=to_end,
            outcome=ev.outcome,
        )
    preds += baseline_predictions(fd, horizons=ev.horizons, backoff=bo, to_end=to_end)
    if ev.lookups:
        preds += lookup_predictions(fd, horizons=ev.horizons)
    if machine is not None:
        preds += next_state_baselines(machine, fd, backoff=bo)
    if config.compare is not None:
        preds += compare_predictions(config, fd)
    if not to_end:
        preds = [p for p in preds if not (p.mode == MODE_FORECAST and p.horizon is None)]
    return preds


def compare_predictions(config: ExperimentConfig, fd: FoldData) -> list[Prediction]:
    """The peers' rows of a fold (``[compare]``; ``experiments.peers.peer_predictions``)."""
    from experiments.peers import peer_predictions  # the peers import this package

    if config.compare is None:
        raise ConfigError("compare_predictions: the config has no [compare] table")
    return peer_predictions(config, fd)


def score_fold(
    config: ExperimentConfig,
    rd: RunDir,
    name: str,
    machine: cx.Machine | None,
    fd: FoldData,
    hook: IterationHook | None = None,
    *,
    to_end: bool = True,
) -> list[FoldScore]:
    """Every row of fold ``name`` scored (``fold_scores``); with ``[evaluation] smoothing``
    each row's smoothing weight λ comes from its prediction of the fold's inner split (never
    from ``fd.test``'s labels). ``machine = None``: the baselines and peers only (no inner
    extraction; nothing is written under ``rd``). ``to_end``: as :func:`fold_predictions`."""
    preds = fold_predictions(config, machine, fd, to_end=to_end)
    if config.evaluation.smoothing:
        inner = _inner_predictions(
            config, rd, name, fd, hook, with_machine=machine is not None, to_end=to_end
        )
        preds = attach_inner(preds, inner)
    return fold_scores(preds)


def _inner_predictions(
    config: ExperimentConfig,
    rd: RunDir,
    name: str,
    fd: FoldData,
    hook: IterationHook | None,
    *,
    with_machine: bool = True,
    to_end: bool = True,
) -> list[Prediction]:
    """The machine and the baselines on the fold's inner split (``selection_split``): a machine
    extracted from its fit part (resumable, ``<fold>/inner/checkpoints``) predicts its selection
    part; these choose each method's smoothing weight λ (the peers bring their own)."""
    ev = config.evaluation
    fit, sel = inner_positions(fd, ev.selection_fraction, ev.seed)
    inner = inner_fold(fd, fit, sel)
    machine = None
    if with_machine:
        result = _extract(config, inner.train, rd / name / "inner" / "checkpoints", hook)
        machine = cx.Machine.from_json(result.machine.to_json())
    return fold_predictions(
        dataclasses.replace(config, compare=None), machine, inner, to_end=to_end
    )


def evaluation_units(config: ExperimentConfig, actions: mp.Actions) -> tuple[Fold, ...]:
    """Every outer fold of every ``[evaluation] split`` kind, in the config's kind order (none
    with ``folds = 0``): the pipeline's evaluation units."""
    ev = config.evaluation
    if not ev.folds:
        return ()
    return tuple(
        f for kind in ev.split_kinds for f in outer_folds(actions, kind, ev.folds, ev.seed)
    )


def unit_shortfall(config: ExperimentConfig, actions: mp.Actions) -> str | None:
    """What keeps ``actions`` from being evaluated as ``[evaluation]`` asks, in one sentence, or
    None: every outer fold needs training pushes whose inner split has a push (or group) to
    fit and one to score. Checked on the config's actions before simulating and on the
    simulated pushes after (an excluded action can leave a fold short)."""
    ev = config.evaluation
    try:
        units = evaluation_units(config, actions)
    except ValueError as e:
        return str(e)
    n = len(actions.angle)
    for fold in units:
        train = np.setdiff1d(np.arange(n), fold.test)
        try:
            if fold.kind == "pushes":
                selection_split(len(train), ev.selection_fraction, ev.seed)
            else:
                inner_split(actions, train, fold.kind, ev.selection_fraction, ev.seed)
        except ValueError:
            return (
                f"evaluation: fold {fold.index} of split {fold.kind!r} ({fold.group} held out) "
                f"leaves {len(train)} training push{'' if len(train) == 1 else 'es'}, too few "
                "to fit on some and choose settings on others"
            )
    return None


def run_fold(
    config: ExperimentConfig,
    rd: RunDir,
    ds: mp.Dataset,
    fold: Fold,
    hook: IterationHook | None = None,
) -> list[FoldScore]:
    """One evaluation unit: extract from the pushes not in ``fold.test`` (resumable), score,
    write its sub-directory (:func:`unit_name`: machine.json, extraction.json, scores.json, whose
    presence ends the unit). Writes nothing outside it."""
    name = unit_name(fold)
    if rd.exists(f"{name}/scores.json"):
        return [FoldScore.from_dict(d) for d in rd.read_json(f"{name}/scores.json")]
    (rd / name).mkdir(parents=True, exist_ok=True)
    held = np.asarray(fold.test, np.int64)
    train_idx = np.setdiff1d(np.arange(len(ds.actions)), held)
    fd, normalizer = fold_data(ds, config, train_idx, held, fold.kind)
    # Always through cx.extract: after a kill it resumes from the fold's checkpoints (at once when
    # the extraction had finished), and the machine it returns is in the fold's (normalised)
    # units, which is what its sequences are in; machine.json gets the normaliser for users.
    # Numbered from 0, as the run directory's folds/<k>/, summary.json and the figures number them.
    what = (
        f"fold {fold.index} of 0..{config.evaluation.folds - 1}"
        if fold.kind == "pushes"
        else f"{fold.kind} fold {fold.index} ({fold.group})"
    )
    log(f"evaluate: {what}, {len(train_idx)} training pushes")
    result = _extract(config, fd.train, rd / name / "checkpoints", hook)
    machine_json = result.machine.with_normalizer(normalizer).to_json()
    rd.write_text(f"{name}/machine.json", machine_json)
    rd.write_json(f"{name}/extraction.json", ExtractionRecord.of(result, machine_json).to_dict())
    # Scored with the machine as its JSON holds it, so a fresh fold and a resumed one agree.
    scoring = cx.Machine.from_json(result.machine.to_json())
    scores = score_fold(config, rd, name, scoring, fd, hook)
    rd.write_json(f"{name}/scores.json", [s.to_dict() for s in scores])
    return [FoldScore.from_dict(d) for d in rd.read_json(f"{name}/scores.json")]


def aggregate_tables(
    units: Sequence[Fold], per_unit: Sequence[Sequence[FoldScore]]
) -> tuple[EvalRecord, ...]:
    """One :func:`aggregate` per results table (:data:`SPLIT_TABLES` order), each record
    carrying its table in ``split``."""
    out: list[EvalRecord] = []
    for table in SPLIT_TABLES:
        scores = [s for f, s in zip(units, per_unit, strict=True) if f.table == table]
        if scores:
            out += [dataclasses.replace(r, split=table) for r in aggregate(scores)]
    return tuple(out)


def rescore_peers(
    config: ExperimentConfig, rd: RunDir, dataset: mp.Dataset, folds: Sequence[Sequence[int]]
) -> list[list[FoldScore]]:
    """Per fold of a finished run: its stored rows (``folds/<k>/scores.json``) with the peers of
    ``config``'s ``[compare]`` scored now through :func:`score_fold` (without the machine) in
    place of any stored row of the same method; a fold without stored rows gets the baselines
    and the peers. Writes nothing under ``rd``."""
    per_fold = []
    n = len(dataset.actions)
    for k, test in enumerate(folds):
        name = f"folds/{k}"
        held = np.asarray(test, np.int64)
        fd, _ = fold_data(dataset, config, np.setdiff1d(np.arange(n), held), held)
        fresh = score_fold(config, rd, name, None, fd)
        if not rd.exists(f"{name}/scores.json"):
            per_fold.append(fresh)
            continue
        peers = {s.method for s in fresh if s.method not in BASELINES}
        stored = [FoldScore.from_dict(d) for d in rd.read_json(f"{name}/scores.json")]
        kept = [s for s in stored if s.method not in peers]
        per_fold.append(kept + [s for s in fresh if s.method in peers])
    return per_fold


def evaluation_json(config: ExperimentConfig, records: Sequence[EvalRecord]) -> dict:
    """evaluation.json's content (one record per method and mode)."""
    ev = config.evaluation
    tables = {} if ev.split == "pushes" else {"split": list(ev.split_kinds)}
    return {
        **tables,
        "prob_floor": PROB_FLOOR,
        "folds": ev.folds,
        "seed": ev.seed,
        "horizons": list(ev.horizons),
        "filter_outputs": ev.filter_outputs,
        "smoothing": ev.smoothing,
        "selection_fraction": ev.selection_fraction,
        "test": PAIRED_TEST,
        "records": [r.to_dict() for r in records],
    }


def training_predictions(machine: cx.Machine, fd: FoldData) -> list[Prediction]:
    """The machine open loop on the pushes it was extracted from (``training`` mode only)."""
    own = dataclasses.replace(
        fd, test=fd.train, outcome_test=fd.outcome_train, actions_test=fd.actions_train
    )
    preds = machine_predictions(machine, own, horizons=(1,), filter_outputs=False)
    return [p for p in preds if p.mode == MODE_TRAINING]


def records_of(evaluation: dict) -> tuple[EvalRecord, ...]:
    """The EvalRecords of a parsed evaluation.json."""
    return tuple(EvalRecord.from_dict(r) for r in evaluation["records"])
