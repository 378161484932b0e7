"""What ``experiments.run`` returns: one typed summary per kind of run.

``Summary`` is the union; every member has ``kind``, ``name``, ``out_dir`` and ``files``, so the
caller needs no ``hasattr`` probing. Their one screen of text (what the CLI prints) is
``experiments.report.summary.summary_text``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal

from experiments.config import ExperimentConfig, config_to_dict
from experiments.evaluate import EvalRecord

__all__ = ["ActiveSummary", "ExperimentSummary", "ReportSummary", "Summary", "SweepSummary"]


@dataclasses.dataclass(frozen=True)
class ExperimentSummary:
    """A finished experiment (what ``experiments.run`` returns; summary.json is its
    :class:`ReportSummary`)."""

    out_dir: Path
    name: str
    n_actions: int
    n_events: int
    n_inputs: int
    n_outputs: int
    iterations: int
    n_states: int
    converged: bool
    stop_reason: str
    timings: dict[str, float]
    evaluation: tuple[EvalRecord, ...]  # evaluation.json's k-fold records
    files: tuple[str, ...]
    resumed: tuple[str, ...]
    stop_text: str = ""  # the stop reason as the report says it (ExtractionRecord.stop_text)
    kind: Literal["experiment"] = "experiment"


@dataclasses.dataclass(frozen=True)
class ReportSummary:
    """An experiment's summary.json (``to_dict()``), written by the report stage: the counts and
    the evaluation the report shows, the timings of the stages before it, and what it drew."""

    name: str
    description: str
    n_actions: int
    n_train_pushes: int
    n_held_out_pushes: int
    n_events: int
    n_inputs: int
    n_input_symbols: int
    n_symbols_in_one_push_only: int
    n_outputs: int
    iterations: int
    n_states: int
    converged: bool
    stop_reason: str
    outcomes: dict[str, int]  # pushes per outcome class
    evaluation: tuple[EvalRecord, ...]
    timings: dict[str, float]
    resumed_stages: tuple[str, ...]
    package_versions: dict[str, str]
    dataset_hash: str
    paper: dict[str, Any]  # the seed paper's extraction (experiments.report.PAPER)
    config: ExperimentConfig
    notes: tuple[str, ...]
    files: tuple[str, ...]
    figures: tuple[dict[str, Any], ...]  # experiments.report.Figure.to_dict() per figure
    states: tuple[dict[str, Any], ...]  # {"q", "description", "frames"} per state
    forecasts: tuple[dict[str, Any], ...]  # the drawn held-out pushes' forecast scores

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["evaluation"] = [r.to_dict() for r in self.evaluation]
        d["config"] = config_to_dict(self.config)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


@dataclasses.dataclass(frozen=True)
class SweepSummary:
    """A finished sweep: one ExperimentSummary per combination and the table across them."""

    out_dir: Path
    name: str
    runs: tuple[ExperimentSummary, ...]
    rows: tuple[dict[str, Any], ...]  # one sweep.json row per combination (columns vary by sweep)
    table: str  # sweep.md's table
    files: tuple[str, ...] = ("sweep.md", "sweep.json", "sweep_base.json")
    kind: Literal["sweep"] = "sweep"


@dataclasses.dataclass(frozen=True)
class ActiveSummary:
    """A finished active-learning run (summary.json holds ``to_dict()``).

    curves: {metric: {strategy: {"n_pushes", "mean", "sd", "per_seed"}}} (round-record metrics:
            one_step_accuracy, one_step_log_likelihood, forecast_*, outcome_accuracy, ...)
    comparison: {"uncertainty vs random" | "uncertainty vs stratified": {metric: [one paired
            test per budget]}} (``experiments.active.stats.paired_tests``)
    verdict: {"target": the active-learning target worded, "<pair>: <metric>": one worded line}
    reach: {metric: pushes each strategy needs to reach random's final mean} (``stats.reach``)
    picks: {strategy: {seed: [picks per round]}}.
    """

    out_dir: Path
    name: str
    n_pool: int
    n_held_out: int
    initial_pushes: int
    batch_size: int
    rounds: int
    strategies: tuple[str, ...]
    seeds: tuple[int, ...]
    curves: dict[str, dict[str, dict[str, list]]]
    comparison: dict[str, dict | None]
    verdict: dict[str, str]
    picks: dict[str, dict[str, list[list[int]]]]
    seconds: float
    extract_seconds_total: float
    reach: dict[str, dict | None] = dataclasses.field(default_factory=dict)
    files: tuple[str, ...] = ("summary.json", "report.md", "learning_curves.png", "active/")
    kind: Literal["active"] = "active"

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["out_dir"] = str(self.out_dir)
        return d


Summary = ExperimentSummary | SweepSummary | ActiveSummary
