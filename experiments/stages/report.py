"""The report stage: report.md, report.html, summary.json, states.json, the figures and
machine.dot (``experiments.report.write_report``), from what the earlier stages returned."""

from __future__ import annotations

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import report
from experiments.config import ExperimentConfig
from experiments.evaluate import EvalRecord
from experiments.records import EventsRecord, ExtractionRecord
from experiments.rundir import RunDir

__all__ = ["run"]


def run(
    config: ExperimentConfig,
    rd: RunDir,
    ds: mp.Dataset,
    machine: cx.Machine,
    events: EventsRecord,
    extraction: ExtractionRecord,
    rows: tuple[EvalRecord, ...],
) -> tuple[list[str], bool]:
    """(the files of the run, reused): the report of the stages' outputs; kept when
    summary.json, report.md and report.html are present."""
    inputs = report.ReportInputs(ds, machine, events, extraction, rows, tuple(rd.resumed))
    return report.write_report(config, rd, inputs)
