"""One experiment's stages, one module each, chained by :func:`run_experiment` (resumable).

    stage     module                        writes
    simulate  experiments.stages.simulate   dataset.npz
    events    experiments.stages.events     events.json
    extract   experiments.stages.extract    machine.json, extraction.json, checkpoints/
    evaluate  experiments.stages.evaluate   evaluation.json, folds/<k>/
    report    experiments.stages.report     report.md, report.html, summary.json, figures

Each module's ``run(config, rd, inputs...)`` returns (its outputs, reused): a stage whose output
is present and consistent is skipped on rerun, and :meth:`RunDir.stage` times it. Run
directory layout::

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
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import _io
from experiments.config import ConfigError, ExperimentConfig, config_from_dict
from experiments.evaluate import EvalRecord, FoldScore, evaluation_units, records_of, unit_name
from experiments.evaluate.engine import unit_shortfall
from experiments.records import EventsRecord
from experiments.rundir import DAMAGED, RunDir, RunDirError, damage_reason
from experiments.stages import evaluate, events, extract, report, simulate
from experiments.stages.extract import IterationHook
from experiments.summary import ExperimentSummary

__all__ = ["STAGES", "IterationHook", "LoadedRun", "load_run", "run_experiment"]

STAGES = ("simulate", "events", "extract", "evaluate", "report")
# What a run directory holds up to the simulate stage.
_UP_TO_SIMULATE = ("config.json", "provenance.json", "timings.json", "dataset.npz")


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
    Pushes the config cannot run on (every action excluded, too few for its folds) are a
    ConfigError after simulating; a directory holding nothing past the simulate stage is then
    emptied, so the corrected config can run in it.
    """
    if dataset is not None and dataset.config != config.sim_config():
        raise ConfigError("run: the dataset passed in was simulated with another config")
    ds = rd.stage("simulate", lambda: simulate.run(config, rd, dataset))
    try:
        _check_pushes(config, ds)
    except ConfigError:
        # Kept, the dataset would be refused again and config.json would refuse the corrected
        # config; a directory with later stages' results too (a check since made stricter) stays.
        rd.clear(only=_UP_TO_SIMULATE)
        raise
    record = rd.stage("events", lambda: events.run(config, rd, ds))
    machine, extraction = rd.stage("extract", lambda: extract.run(config, rd, ds, on_iteration))
    _drop_damaged(config, rd, ds)
    rows = rd.stage(
        "evaluate",
        lambda: evaluate.run(config, rd, ds, record, machine, on_iteration, executor),
    )
    files = rd.stage(
        "report", lambda: report.run(config, rd, ds, machine, record, extraction, rows)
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
        stop_text=extraction.stop_text,
        timings=dict(rd.stage_timings(STAGES)),
        evaluation=rows,
        files=tuple(files),
        resumed=tuple(rd.resumed),
    )


def _drop_damaged(config: ExperimentConfig, rd: RunDir, ds: mp.Dataset) -> None:
    """A damaged stored result is dropped (one warning line naming it) and computed again: a
    damaged fold's scores.json, machine.json or extraction.json redoes that fold (from its
    checkpoints) and the evaluation table, a damaged summary.json the report."""
    rd.read_or_drop("evaluation.json", records_of)
    for unit in evaluation_units(config, ds.actions):
        name = unit_name(unit)
        if not rd.exists(f"{name}/scores.json"):
            continue
        scores = rd.read_or_drop(f"{name}/scores.json", _fold_scores)
        if scores is None or extract.stored_machine(rd, name) is None:
            rd.remove(f"{name}/scores.json")  # the unit is done again, its machine rewritten
            rd.remove("evaluation.json", *rd.report_files)  # they read the fold's files
    if rd.read_or_drop("summary.json", lambda d: list(d["files"])) is None:
        rd.remove(*rd.report_files)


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
    short = unit_shortfall(config, ds.actions) if folds else None
    if short is not None:
        raise ConfigError(
            f"{short} ({n} pushes simulated, {len(ds.excluded_actions)} actions excluded); "
            "lower folds or add actions"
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


MEMBERS_SHOWN = 3  # a sweep's member directories named in the error for its root


def _refuse_other_kinds(path: Path) -> None:
    """Raise RunDirError where ``path`` is a sweep's or an active-learning run's directory,
    which hold no experiment of their own (a sweep's members each are one)."""
    from experiments.report.results import ResultsError, run_kind  # lazy: results reads reports

    try:
        kind = run_kind(path)
    except ResultsError:
        return  # no readable config.json: the missing-file error says what to do
    if kind == "sweep":
        members = sorted(p.name for p in path.iterdir() if p.is_dir() and p.name.isdigit())
        shown = ", ".join(str(path / m) for m in members[:MEMBERS_SHOWN])
        more = len(members) - MEMBERS_SHOWN
        raise RunDirError(
            f"RUN_DIR {path}: a sweep directory; pass one of its members' run directories"
            + (
                f" ({shown}" + (f" and {more} more" if more > 0 else "") + ")"
                if members
                else " (none has started yet)"
            )
        )
    if kind == "active":
        raise RunDirError(
            f"RUN_DIR {path}: an active-learning directory; rank and compare work on an "
            "experiment's run directory (its results: report.md, or `python -m experiments "
            "results`)"
        )


def load_run(run_dir: str | Path) -> LoadedRun:
    """Read config.json, dataset.npz, machine.json, events.json (and evaluation.json) of a run.

    Raises RunDirError naming the first missing file.
    """
    rd = RunDir(run_dir)
    if not rd.path.is_dir():
        raise RunDirError(f"RUN_DIR {rd.path}: not a directory")
    for name in ("config.json", "dataset.npz", "events.json", "machine.json"):
        if not rd.exists(name):
            _refuse_other_kinds(rd.path)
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
