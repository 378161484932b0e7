"""The events stage: the k-fold partition and the training events' summary in ``events.json``.

A changed (or damaged) ``events.json`` discards what was extracted and evaluated from it.
"""

from __future__ import annotations

import numpy as np

import mjx_polyflap as mp
from experiments.config import ExperimentConfig, config_hash
from experiments.evaluate import evaluation_units
from experiments.events import sequences_from_dataset
from experiments.records import EventsRecord
from experiments.rundir import RunDir, log

__all__ = ["events_record", "run"]


def events_record(config: ExperimentConfig, dataset: mp.Dataset) -> EventsRecord:
    """The k-fold partition and the (all-pushes) training events' summary for `config`."""
    n = len(dataset.actions)
    train_idx = np.arange(n, dtype=np.int64)
    units = evaluation_units(config, dataset.actions)
    folds = tuple(f.test for f in units if f.kind == "pushes")
    splits = tuple(
        {"kind": f.kind, "index": f.index, "group": f.group, "table": f.table, "test": f.test}
        for f in units
        if f.kind != "pushes"
    )
    train = sequences_from_dataset(dataset, config.events, train_idx)
    x_train = np.concatenate(train.inputs) if train.n_steps else np.zeros(0, np.int64)
    # How often an input symbol recurs across pushes (a symbol seen in one push only teaches
    # the machine nothing about other pushes).
    pushes_per_symbol: dict[int, int] = {}
    for xs in train.inputs:
        for x in np.unique(xs):
            pushes_per_symbol[int(x)] = pushes_per_symbol.get(int(x), 0) + 1
    counts = np.asarray(list(pushes_per_symbol.values()) or [0])
    return EventsRecord(
        dataset_hash=dataset.content_hash,
        events_hash=config_hash(config.events) + config_hash(config.evaluation),
        train=tuple(int(i) for i in train_idx),
        held_out=(),
        n_train_pushes=n,
        n_held_out_pushes=len(np.unique(np.concatenate([f.test for f in units]))) if units else 0,
        n_events=int(train.n_steps),
        state_components=tuple(config.events.state),
        n_input_symbols=int(dataset.n_input_symbols),
        n_inputs_observed=len(pushes_per_symbol),
        n_symbols_in_one_push_only=int((counts == 1).sum()) if pushes_per_symbol else 0,
        mean_pushes_per_symbol=float(counts.mean()) if pushes_per_symbol else 0.0,
        n_outputs_observed=len(np.unique(np.concatenate(train.outputs))) if train.n_steps else 0,
        n_train_events_input_max=int(x_train.max()) if len(x_train) else -1,
        folds=tuple(tuple(int(i) for i in f) for f in folds),
        splits=tuple({**d, "test": [int(i) for i in d["test"]]} for d in splits),
    )


def run(config: ExperimentConfig, rd: RunDir, dataset: mp.Dataset) -> tuple[EventsRecord, bool]:
    """(the events record, reused): events.json kept when it equals the fresh record; else
    written, after removing the machine, checkpoints, folds, evaluation and report built on it."""
    fresh = events_record(config, dataset)
    had = rd.exists("events.json")
    stored = rd.read_or_drop("events.json", lambda d: d)
    if stored == fresh.to_dict():
        return fresh, True
    if had:  # changed or damaged: what was extracted from it cannot be trusted
        if stored is not None:
            log("events: dataset or split changed; discarding the extraction")
        rd.remove("machine.json", "extraction.json", "evaluation.json", *rd.report_files)
        rd.remove("checkpoints", "folds")
    rd.write_json("events.json", fresh.to_dict())
    return fresh, False
