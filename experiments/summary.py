"""What ``experiments.run`` returns: one typed summary per kind of run, each with one screen of text.

``Summary`` is the union; every member has ``kind``, ``name``, ``out_dir``, ``files`` and
``text()`` (what the CLI prints), so the caller needs no ``hasattr`` probing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal

from experiments.evaluate import (
    METHOD_MACHINE,
    MODE_FORECAST,
    MODE_TRAINING,
    EvalRecord,
)

__all__ = ["ActiveSummary", "ExperimentSummary", "Summary", "SweepSummary"]


@dataclasses.dataclass(frozen=True)
class ExperimentSummary:
    """A finished experiment (also the core of its summary.json)."""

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
    kind: Literal["experiment"] = "experiment"

    def text(self) -> str:
        lines = [
            f"\n== {self.name}: {self.out_dir}",
            f"actions {self.n_actions}, events {self.n_events}, inputs {self.n_inputs}, "
            f"outputs {self.n_outputs}",
            f"extraction: {self.iterations} iterations, {self.n_states} states, "
            f"converged={self.converged} ({self.stop_reason})",
        ]
        lines += evaluation_lines(self.evaluation)
        lines.append("timings: " + ", ".join(f"{k} {v:.1f}s" for k, v in self.timings.items()))
        if self.resumed:
            lines.append("reused: " + ", ".join(self.resumed))
        lines.append("files: " + " ".join(self.files))
        lines.append(f"report: {self.out_dir / 'report.md'}")
        return "\n".join(lines)


def evaluation_lines(records: tuple[EvalRecord, ...]) -> list[str]:
    """The CLI's key rows: CrySSMEx per mode, mean ± sd over folds, vs the best baseline (p)."""
    ours = [r for r in records if r.method == METHOD_MACHINE and r.mode != MODE_TRAINING]
    if not ours:
        return []
    n = len(ours[0].accuracy.folds)
    out = [f"k-fold evaluation ({n} folds; accuracy mean ± sd; paired t-test vs best baseline):"]
    for r in ours:
        if r.mode == MODE_FORECAST and r.horizon is None:
            continue
        vs = f"  vs {r.versus_accuracy} p={r.p_accuracy:.3g}" if r.versus_accuracy else ""
        best = next(
            (
                b
                for b in records
                if b.method == r.versus_accuracy and b.mode == r.mode and b.horizon == r.horizon
            ),
            None,
        )
        base = f" ({best.accuracy.mean:.3f})" if best is not None else ""
        out.append(
            f"  {r.label:<15} {r.accuracy.mean:.3f} ± {r.accuracy.sd:.3f}{vs}{base}, "
            f"no-mass {r.no_mass_fraction.mean:.3f}"
        )
    return out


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

    def text(self) -> str:
        return (
            f"{self.table}\n\nsweep: {len(self.rows)} runs in {self.out_dir}; "
            f"table in {self.out_dir / 'sweep.md'}"
        )


@dataclasses.dataclass(frozen=True)
class ActiveSummary:
    """A finished active-learning run (summary.json holds ``to_dict()``).

    curves: {metric: {strategy: {"n_pushes", "mean", "sd", "per_seed"}}} (round-record metrics:
            one_step_accuracy, one_step_log_likelihood, forecast_*, outcome_accuracy, ...)
    comparison: {"uncertainty vs random" | "uncertainty vs stratified": {metric: [one paired
            test per budget]}} (``experiments.active.stats.paired_tests``)
    verdict: {"target": the issue's target worded, "<pair>: <metric>": one worded line}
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

    def text(self) -> str:
        lines = [f"== {self.name}: {self.out_dir}"]
        lines.append(
            f"pool {self.n_pool} pushes, {self.n_held_out} held out per seed; "
            f"{self.initial_pushes} + {self.rounds} x {self.batch_size} pushes; "
            f"seeds {list(self.seeds)}"
        )
        for key, name in (
            ("one_step_log_likelihood", "one-step log-lik"),
            ("forecast_accuracy", "forecast acc"),
            ("outcome_accuracy", "outcome acc"),
        ):
            for strategy, c in self.curves.get(key, {}).items():
                lines.append(
                    f"{strategy:>12} {name}: "
                    + "  ".join(
                        f"{n}: {m:.3f}±{sd:.3f}"
                        for n, m, sd in zip(c["n_pushes"], c["mean"], c["sd"], strict=True)
                    )
                )
        lines.append(self.verdict.get("target", ""))
        lines.append(f"time {self.seconds:.1f} s; files: " + " ".join(self.files))
        return "\n".join(lines)


Summary = ExperimentSummary | SweepSummary | ActiveSummary
