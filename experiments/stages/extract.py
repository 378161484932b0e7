"""The extract stage: the machine of all pushes in ``machine.json`` (+ ``extraction.json``).

:func:`extract_events` is the one checkpointed extraction with its progress bar: this stage and
every evaluation fold (``experiments.evaluate.run_fold``) extract through it.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ExperimentConfig
from experiments.evaluate import fold_data
from experiments.events import Sequences
from experiments.records import ExtractionRecord
from experiments.rundir import RunDir, log, show_bars

__all__ = ["IterationHook", "extract_events", "progress_bar", "run", "stored_machine"]

IterationHook = Callable[[cx.IterationRecord], None]


def progress_bar(config: ExperimentConfig, hook: IterationHook | None):
    """The extraction's bar: a count of iterations (it stops when no split helps, long before
    ``max_iterations``), the states and remaining entropy, and at the end the stop reason as
    the report says it (``ExtractionRecord.stop_text``)."""
    bar = tqdm(
        desc="extract", unit="it", file=sys.stderr, dynamic_ncols=True, disable=not show_bars()
    )

    def progress(rec: cx.IterationRecord) -> None:
        bar.update(rec.iteration - bar.n)  # the iteration count, also when resumed
        bar.set_postfix_str(f"|Q|={rec.n_states} H={rec.sum_n_HY + rec.sum_n_HQ:.4g}")
        if hook is not None:
            hook(rec)

    def close(result: cx.ExtractResult | None = None) -> None:
        if result is not None:
            bar.n = result.iterations
            bar.set_postfix_str(
                f"|Q|={result.machine.n_states}, stopped: {ExtractionRecord.of(result).stop_text}",
                refresh=False,
            )
        bar.close()

    return progress, close


def extract_events(
    config: ExperimentConfig, train: Sequences, checkpoint_dir: Path, hook: IterationHook | None
) -> cx.ExtractResult:
    """cx.extract on the training sequences, resuming from (and writing) ``checkpoint_dir``."""
    if train.n_steps == 0:
        raise ValueError("extract: the training pushes have no recorded steps (no events)")
    events = cx.Events.from_sequences(list(train.states), list(train.inputs), list(train.outputs))
    progress, close = progress_bar(config, hook)
    result = None
    try:
        result = cx.extract(
            events, config.extract, checkpoint_dir=checkpoint_dir, progress=progress
        )
        return result
    finally:
        close(result)


def stored_machine(rd: RunDir, unit: str = "") -> tuple[cx.Machine, ExtractionRecord] | None:
    """The machine ``unit``/machine.json (the run's own for ``""``, a fold's for its
    sub-directory) and its ``extraction.json``, or None when either is missing or damaged, or
    the machine is not the one the record describes (then one warning line names it)."""
    where = f"{unit}/" if unit else ""
    record = rd.read_or_drop(f"{where}extraction.json", ExtractionRecord.from_dict)
    stored = rd.read_or_drop(
        f"{where}machine.json", lambda t: (t, cx.Machine.from_json(t)), json_file=False
    )
    if stored is None or record is None:
        return None
    if record.matches(*stored):
        return stored[1], record
    m = stored[1]
    why = (
        f"{m.n_states} states, {record.n_states} there"
        if m.n_states != record.n_states
        else "its bytes differ from the recorded SHA-256"
    )
    log(
        f"warning: {rd / where / 'machine.json'}: not the machine {rd / where / 'extraction.json'} "
        f"describes ({why}); recomputing it"
    )
    return None


def run(
    config: ExperimentConfig, rd: RunDir, ds: mp.Dataset, hook: IterationHook | None = None
) -> tuple[tuple[cx.Machine, ExtractionRecord], bool]:
    """((the machine, its extraction record), reused): machine.json + extraction.json kept when
    they agree, else extracted from all pushes (resuming from rd/checkpoints) and written."""
    had = rd.exists("machine.json", "extraction.json")
    stored = stored_machine(rd)
    if stored is not None:
        return stored, True
    if had:  # the report (and a folds = 0 evaluation) may show the damaged machine: redo them
        rd.remove(*rd.report_files, *(() if config.evaluation.folds else ("evaluation.json",)))
    fd, normalizer = fold_data(ds, config, np.arange(len(ds.actions)), [])
    result = extract_events(config, fd.train, rd / "checkpoints", hook)
    machine = result.machine.with_normalizer(normalizer)  # as saved: raw-unit methods
    record = ExtractionRecord.of(result, machine.to_json())
    # extraction.json last: its presence marks the stage done (machine.json alone is not enough).
    rd.write_text("machine.json", machine.to_json())
    rd.write_json("extraction.json", record.to_dict())
    return (machine, record), False
