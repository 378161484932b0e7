"""What ``experiments.run`` returns: one typed summary per kind of run, each with one screen of text.

``Summary`` is the union; every member has ``kind``, ``name``, ``out_dir``, ``files`` and
``text()`` (what the CLI prints), so the caller needs no ``hasattr`` probing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal

from experiments.evaluate import METHOD_MACHINE, EvalRow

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
    evaluation: tuple[EvalRow, ...]
    files: tuple[str, ...]
    resumed: tuple[str, ...]
    kind: Literal["experiment"] = "experiment"

    def row(self, method: str) -> EvalRow | None:
        """The evaluation row of `method` (one of experiments.evaluate's METHOD_* names)."""
        return next((r for r in self.evaluation if r.method == method), None)

    def text(self) -> str:
        m = self.row(METHOD_MACHINE)
        lines = [
            f"\n== {self.name}: {self.out_dir}",
            f"actions {self.n_actions}, events {self.n_events}, inputs {self.n_inputs}, "
            f"outputs {self.n_outputs}",
            f"extraction: {self.iterations} iterations, {self.n_states} states, "
            f"converged={self.converged} ({self.stop_reason})",
        ]
        if m is not None:
            lines.append(
                f"held-out: accuracy {m.accuracy:.3f}, log-lik/step "
                f"{m.log_likelihood_per_step:.3f}, no-mass {m.no_mass_fraction:.3f}"
            )
        lines.append("timings: " + ", ".join(f"{k} {v:.1f}s" for k, v in self.timings.items()))
        if self.resumed:
            lines.append("reused: " + ", ".join(self.resumed))
        lines.append("files: " + " ".join(self.files))
        lines.append(f"report: {self.out_dir / 'report.md'}")
        return "\n".join(lines)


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

    curves: {metric: {strategy: {"n_pushes", "mean", "sd", "per_seed"}}}
    comparison: {metric: paired uncertainty-minus-random statistics, or None}
    picks: {strategy: {seed: [picks per round]}}; verdict: {metric: one worded line}.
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
        for key, name in (("accuracy", "accuracy"), ("log_likelihood_per_step", "log-lik/step")):
            for strategy, c in self.curves[key].items():
                lines.append(
                    f"{strategy:>12} {name}: "
                    + "  ".join(
                        f"{n}: {m:.3f}±{sd:.3f}"
                        for n, m, sd in zip(c["n_pushes"], c["mean"], c["sd"], strict=True)
                    )
                )
        lines.append(self.verdict["accuracy"])
        lines.append(self.verdict["log_likelihood_per_step"])
        lines.append(f"time {self.seconds:.1f} s; files: " + " ".join(self.files))
        return "\n".join(lines)


Summary = ExperimentSummary | SweepSummary | ActiveSummary
