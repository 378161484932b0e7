"""The evaluate stage: the k-fold table in ``evaluation.json`` (and ``folds/<k>/`` per unit).

Each evaluation unit (split kind, fold) is one task of ``experiments.cluster.map_units``: in
this process or on a Dask cluster, the same bytes. A damaged ``folds/<k>/scores.json`` is
dropped by the driver before this stage, so the table is aggregated again with that unit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.cluster import map_units
from experiments.cluster.units import fold_unit
from experiments.config import ExperimentConfig
from experiments.evaluate import (
    EvalRecord,
    aggregate,
    aggregate_tables,
    evaluation_json,
    evaluation_units,
    fold_data,
    fold_scores,
    records_of,
    training_predictions,
)
from experiments.records import EventsRecord
from experiments.rundir import RunDir
from experiments.stages.extract import IterationHook

__all__ = ["run"]


def run(
    config: ExperimentConfig,
    rd: RunDir,
    ds: mp.Dataset,
    record: EventsRecord,
    machine: cx.Machine,
    hook: IterationHook | None = None,
    executor: Any = None,
) -> tuple[tuple[EvalRecord, ...], bool]:
    """(evaluation.json's records, reused). executor: None (every unit in this process) or a
    ``distributed.Client`` (each unit one task). With ``folds = 0`` only the all-pushes
    machine's fit on its own pushes is scored."""
    if rd.exists("evaluation.json"):
        return records_of(rd.read_json("evaluation.json")), True
    units = evaluation_units(config, ds.actions)
    if units:  # the one loop over the evaluation units (split kind, fold): a task each
        per_unit = map_units(
            fold_unit, config, rd.path, range(len(units)), executor=executor, dataset=ds, hook=hook
        )
        records = aggregate_tables(units, per_unit)
    else:  # folds = 0: only the fit of the all-pushes machine on its own pushes
        fd, _ = fold_data(ds, config, np.asarray(record.train), [])
        machine = machine.with_normalizer(None)  # the events are normalised: score in their units
        records = aggregate([fold_scores(training_predictions(machine, fd))])
    rd.write_json("evaluation.json", evaluation_json(config, records))
    # What the file holds (NaN -> null -> NaN), so a fresh run and a resumed one agree.
    return records_of(rd.read_json("evaluation.json")), False
