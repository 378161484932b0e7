"""One experiment's stages: simulate -> events -> extract -> evaluate -> report, resumable.

This is the impure host-side wrapper of one experiment (house style): the stages are timed and
written through :class:`experiments.rundir.RunDir`, and a stage is skipped on rerun when its
output is present and consistent. Run directory layout::

    config.json        the resolved config (canonical JSON); a rerun with another config is refused
    .lock              held (fcntl.flock) by the process running in the directory; names its pid
    dataset.npz        mjx_polyflap Dataset (reused when its stored sim config matches)
    events.json        the k-fold partition + event-set summary (dataset hash it was built from)
    checkpoints/       orbax checkpoints of the extraction (cx.extract resumes from them)
    machine.json       the machine extracted from ALL pushes (cx.Machine.from_json; the one the
                       report draws), written once extraction ends
    extraction.json    converged, stop_reason, per-iteration history (its presence ends the stage)
    folds/<k>/         fold k of the evaluation: checkpoints/, machine.json, extraction.json of
                       the machine extracted from the other folds' pushes, scores.json (its
                       presence ends the fold; a killed run resumes at the first unfinished fold)
    evaluation.json    the k-fold table (experiments.evaluate.EvalRecord per method and mode)
    timings.json       seconds per stage (a stage skipped on resume keeps its first timing)
    summary.json, report.md, *.png, machine.dot   (report stage)

Killed at any moment and rerun, a run ends with the same machine.json byte for byte: the stages
before extraction are deterministic functions of the config, and extraction resumes from its last
orbax checkpoint (cryssmex_jax guarantees resume == uninterrupted run).
"""

from __future__ import annotations

import dataclasses
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import _io, report
from experiments.cluster import map_units
from experiments.cluster.units import fold_unit
from experiments.config import (
    ConfigError,
    ExperimentConfig,
    canonical_json,
    config_from_dict,
    config_hash,
)
from experiments.evaluate import (
    EvalRecord,
    FoldScore,
    aggregate,
    aggregate_tables,
    evaluation_json,
    evaluation_units,
    fold_data,
    fold_scores,
    records_of,
    training_predictions,
    unit_name,
)
from experiments.evaluate import compare_predictions as compare_predictions  # re-exported
from experiments.evaluate import score_fold as score_fold  # re-exported
from experiments.events import Sequences, sequences_from_dataset
from experiments.records import EventsRecord, ExtractionRecord
from experiments.rundir import DAMAGED, RunDir, RunDirError, damage_reason, log
from experiments.summary import ExperimentSummary

__all__ = [
    "STAGES",
    "IterationHook",
    "LoadedRun",
    "load_dataset_for",
    "load_run",
    "physics_key",
    "run_experiment",
    "with_encoding",
]

STAGES = ("simulate", "events", "extract", "evaluate", "report")
IterationHook = Callable[[cx.IterationRecord], None]


# --------------------------------------------------------------------------- datasets


def load_dataset_for(config: ExperimentConfig, path: Path) -> mp.Dataset | None:
    """The dataset at `path` if it exists, loads, and was simulated with this config; else None."""
    if not path.is_file():
        return None
    try:
        ds = mp.load_dataset(path)
    except (ValueError, OSError, KeyError, EOFError, zipfile.BadZipFile) as e:
        log(f"warning: {path}: damaged ({damage_reason(e)}); simulating again")
        return None
    if ds.config != config.sim_config():
        log(f"simulate: {path.name} was simulated with another config; simulating again")
        return None
    return ds


def physics_key(config: ExperimentConfig) -> str:
    """Canonical JSON of the sim config without its encoding: equal keys = the same physics."""
    return canonical_json(dataclasses.replace(config.sim_config(), encoding=mp.EncodingConfig()))


def with_encoding(dataset: mp.Dataset, config: ExperimentConfig) -> mp.Dataset:
    """`dataset` re-encoded for `config` when it holds the same physics (only [encoding] differs).

    The input symbols are a pure function of the actions, lengths, encoding and push protocol
    (mp.encode_inputs), so a dataset of the same simulated pushes needs no new simulation.
    Raises ValueError if the physics differ.
    """
    target = config.sim_config()
    if dataset.config == target:
        return dataset
    if dataclasses.replace(dataset.config, encoding=target.encoding) != target:
        raise ValueError("with_encoding: the dataset was simulated with other physics")
    inputs, n_symbols = mp.encode_inputs(
        dataset.actions, dataset.length, target.encoding, target.push
    )
    # encode_inputs pads to the config's longest push; the dataset stores its own longest only.
    inputs = inputs[:, : dataset.inputs.shape[1]]
    return dataclasses.replace(dataset, inputs=inputs, n_input_symbols=n_symbols, config=target)


# --------------------------------------------------------------------------- stages


def _stage_simulate(
    config: ExperimentConfig, rd: RunDir, dataset: mp.Dataset | None
) -> tuple[mp.Dataset, bool]:
    ds = load_dataset_for(config, rd / "dataset.npz")
    if ds is not None:
        return ds, True
    if dataset is None:
        log(f"simulate: {config.actions.mode} actions, backend {config.simulation.backend}")
        dataset = mp.simulate(config.sim_config(), progress=True)
    rd.write_with("dataset.npz", dataset.save)
    return dataset, False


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
    # How often an input symbol recurs across pushes: the encoding point.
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


def _stage_events(
    config: ExperimentConfig, rd: RunDir, dataset: mp.Dataset
) -> tuple[EventsRecord, bool]:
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


def _progress_bar(config: ExperimentConfig, hook: IterationHook | None):
    """The extraction's bar: a count of iterations (it stops when no split helps, long before
    ``max_iterations``), the states and remaining entropy, and the stop reason at the end."""
    bar = tqdm(desc="extract", unit="it", file=sys.stderr, dynamic_ncols=True)

    def progress(rec: cx.IterationRecord) -> None:
        bar.update(rec.iteration - bar.n)  # the iteration count, also when resumed
        bar.set_postfix_str(f"|Q|={rec.n_states} H={rec.sum_n_HY + rec.sum_n_HQ:.4g}")
        if hook is not None:
            hook(rec)

    def close(result: cx.ExtractResult | None = None) -> None:
        if result is not None:
            bar.n = result.iterations
            bar.set_postfix_str(
                f"|Q|={result.machine.n_states}, stopped: {result.stop_reason}", refresh=False
            )
        bar.close()

    return progress, close


def _extract(
    config: ExperimentConfig, train: Sequences, checkpoint_dir: Path, hook: IterationHook | None
) -> cx.ExtractResult:
    """cx.extract on the training sequences, resuming from (and writing) ``checkpoint_dir``."""
    if train.n_steps == 0:
        raise ValueError("extract: the training pushes have no recorded steps (no events)")
    events = cx.Events.from_sequences(list(train.states), list(train.inputs), list(train.outputs))
    progress, close = _progress_bar(config, hook)
    result = None
    try:
        result = cx.extract(
            events, config.extract, checkpoint_dir=checkpoint_dir, progress=progress
        )
        return result
    finally:
        close(result)


def _stage_extract(
    config: ExperimentConfig, rd: RunDir, ds: mp.Dataset, hook: IterationHook | None
) -> tuple[tuple[cx.Machine, ExtractionRecord], bool]:
    had = rd.exists("machine.json", "extraction.json")
    record = rd.read_or_drop("extraction.json", ExtractionRecord.from_dict)
    stored = rd.read_or_drop(
        "machine.json", lambda t: (t, cx.Machine.from_json(t)), json_file=False
    )
    if stored is not None and record is not None:
        if record.matches(*stored):
            return (stored[1], record), True
        log(
            f"warning: {rd / 'machine.json'}: not the machine {rd / 'extraction.json'} "
            f"describes ({stored[1].n_states} states, {record.n_states} there); recomputing it"
        )
    if had:  # the report (and a folds = 0 evaluation) may show the damaged machine: redo them
        rd.remove(*rd.report_files, *(() if config.evaluation.folds else ("evaluation.json",)))
    fd, normalizer = fold_data(ds, config, np.arange(len(ds.actions)), [])
    result = _extract(config, fd.train, rd / "checkpoints", hook)
    machine = result.machine.with_normalizer(normalizer)  # as saved: raw-unit methods
    record = ExtractionRecord.of(result, machine.to_json())
    # extraction.json last: its presence marks the stage done (machine.json alone is not enough).
    rd.write_text("machine.json", machine.to_json())
    rd.write_json("extraction.json", record.to_dict())
    return (machine, record), False


def _stage_evaluate(
    config: ExperimentConfig,
    rd: RunDir,
    ds: mp.Dataset,
    record: EventsRecord,
    machine: cx.Machine,
    hook: IterationHook | None,
    executor: Any = None,
) -> tuple[tuple[EvalRecord, ...], bool]:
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


# --------------------------------------------------------------------------- one experiment


def run_experiment(
    config: ExperimentConfig,
    rd: RunDir,
    *,
    dataset: mp.Dataset | None = None,
    on_iteration: IterationHook | None = None,
    executor: Any = None,
) -> ExperimentSummary:
    """Run (or resume) the stages of `config` in the prepared, locked run directory `rd`.

    dataset: an already simulated mp.Dataset for exactly config.sim_config() (the sweep passes
             one to reuse physics across runs); None = simulate (or reuse rd/dataset.npz).
    on_iteration: called once per extraction iteration (after the progress bar), e.g. to slow a
             run down in a kill test (in this process only: not on a cluster's workers).
    executor: None (every fold in this process) or a ``distributed.Client``: each fold one task
             (``experiments.cluster``).
    """
    if dataset is not None and dataset.config != config.sim_config():
        raise ConfigError("run: the dataset passed in was simulated with another config")
    ds = rd.stage("simulate", lambda: _stage_simulate(config, rd, dataset))
    _check_pushes(config, ds)
    record = rd.stage("events", lambda: _stage_events(config, rd, ds))
    machine, extraction = rd.stage("extract", lambda: _stage_extract(config, rd, ds, on_iteration))
    # A damaged stored result is dropped (one warning line naming it) and computed again.
    rd.read_or_drop("evaluation.json", records_of)
    for unit in evaluation_units(config, ds.actions):
        name = f"{unit_name(unit)}/scores.json"
        if rd.exists(name) and rd.read_or_drop(name, _fold_scores) is None:
            rd.remove("evaluation.json")  # aggregated from the folds: again with this one
    if rd.read_or_drop("summary.json", lambda d: list(d["files"])) is None:
        rd.remove(*rd.report_files)
    rows = rd.stage(
        "evaluate", lambda: _stage_evaluate(config, rd, ds, record, machine, on_iteration, executor)
    )
    files = rd.stage(
        "report",
        lambda: report.write_report(
            config,
            rd,
            report.ReportInputs(
                ds,
                machine,
                record,
                extraction,
                rows,
                tuple(rd.resumed),
            ),
        ),
    )
    return ExperimentSummary(
        out_dir=rd.path,
        name=config.name,
        n_actions=len(ds.actions),
        n_events=record.n_events,
        n_inputs=record.n_inputs_observed,
        n_outputs=extraction.n_outputs,
        iterations=extraction.iterations,
        n_states=extraction.n_states,
        converged=extraction.converged,
        stop_reason=extraction.stop_reason,
        timings=dict(rd.stage_timings(STAGES)),
        evaluation=rows,
        files=tuple(files),
        resumed=tuple(rd.resumed),
    )


def _fold_scores(d: list) -> list[FoldScore]:
    return [FoldScore.from_dict(x) for x in d]


def _check_pushes(config: ExperimentConfig, ds: mp.Dataset) -> None:
    """The simulated pushes against what the config needs of them (before any extraction):
    some pushes at all (every action may be excluded), and at least ``[evaluation] folds``."""
    n, folds = len(ds.actions), config.evaluation.folds
    if n == 0:
        reasons = sorted(set(ds.excluded_reasons))
        raise ConfigError(
            f"actions: every one of the {len(ds.excluded_actions)} actions is excluded "
            f"({', '.join(reasons) or 'none recorded'}), so there are no pushes; choose "
            "reachable actions"
        )
    if folds and folds > n:
        raise ConfigError(
            f"evaluation.folds: {folds} folds need at least {folds} pushes, but {n} were "
            f"simulated ({len(ds.excluded_actions)} actions excluded); lower folds or add actions"
        )


# --------------------------------------------------------------------------- reading a finished run


@dataclasses.dataclass(frozen=True)
class LoadedRun:
    """What a finished experiment's run directory holds (the one run-directory loader)."""

    config: ExperimentConfig
    dataset: mp.Dataset
    machine: cx.Machine
    events: EventsRecord
    rows: tuple[EvalRecord, ...]  # evaluation.json's records; () if evaluate has not run


def load_run(run_dir: str | Path) -> LoadedRun:
    """Read config.json, dataset.npz, machine.json, events.json (and evaluation.json) of a run.

    Raises RunDirError naming the first missing file.
    """
    rd = RunDir(run_dir)
    if not rd.path.is_dir():
        raise RunDirError(f"RUN_DIR {rd.path}: not a directory")
    for name in ("config.json", "dataset.npz", "events.json", "machine.json"):
        if not rd.exists(name):
            raise RunDirError(
                f"RUN_DIR {rd.path}: no {name} (run `python -m experiments run CONFIG` "
                "to its extract stage first)"
            )

    def read(name: str, parse: Callable[[Path], Any]) -> Any:
        try:
            return parse(rd / name)
        except (*DAMAGED, OSError, zipfile.BadZipFile) as e:
            raise RunDirError(
                f"{rd / name}: damaged ({damage_reason(e)}); rerun `python -m experiments run "
                f"CONFIG --out {rd.path}` with the run's config file to recompute it"
            ) from e

    config = read("config.json", lambda p: config_from_dict(_io.read_json(p), str(p)))
    rows = ()
    if rd.exists("evaluation.json"):
        rows = read("evaluation.json", lambda p: records_of(_io.read_json(p)))
    return LoadedRun(
        config=config,
        dataset=read("dataset.npz", mp.load_dataset),
        machine=read("machine.json", lambda p: cx.Machine.from_json(p.read_text("utf-8"))),
        events=read("events.json", lambda p: EventsRecord.from_dict(_io.read_json(p))),
        rows=rows,
    )
