"""The one screen of text the CLI prints for a finished run, one per kind of summary."""

from __future__ import annotations

import math

from experiments.evaluate import METHOD_MACHINE, MODE_FORECAST, MODE_TRAINING, EvalRecord
from experiments.summary import ActiveSummary, ExperimentSummary, Summary, SweepSummary

__all__ = ["evaluation_lines", "summary_text"]


def summary_text(summary: Summary) -> str:
    """What ``python -m experiments run`` prints at the end of a run of any kind."""
    if isinstance(summary, SweepSummary):
        return _sweep_text(summary)
    if isinstance(summary, ActiveSummary):
        return _active_text(summary)
    return _experiment_text(summary)


def _experiment_text(s: ExperimentSummary) -> str:
    lines = [
        f"\n== {s.name}: {s.out_dir}",
        f"actions {s.n_actions}, events {s.n_events}, inputs {s.n_inputs}, outputs {s.n_outputs}",
        f"extraction: {s.iterations} iterations, {s.n_states} states, "
        f"converged={s.converged} ({s.stop_text or s.stop_reason})",
    ]
    lines += evaluation_lines(s.evaluation)
    lines.append("timings: " + ", ".join(f"{k} {v:.1f}s" for k, v in s.timings.items()))
    if s.resumed:
        lines.append("reused: " + ", ".join(s.resumed))
    lines.append("files: " + " ".join(s.files))
    lines.append(f"report: {s.out_dir / 'report.md'}")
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
        p = f"{r.p_accuracy:.3g}" if math.isfinite(r.p_accuracy) else "– (no test)"
        vs = f"  vs {r.versus_accuracy} p={p}" if r.versus_accuracy else ""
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


def _sweep_text(s: SweepSummary) -> str:
    return (
        f"{s.table}\n\nsweep: {len(s.rows)} runs in {s.out_dir}; table in {s.out_dir / 'sweep.md'}"
    )


def _active_text(s: ActiveSummary) -> str:
    lines = [f"== {s.name}: {s.out_dir}"]
    lines.append(
        f"pool {s.n_pool} pushes, {s.n_held_out} held out per seed; "
        f"{s.initial_pushes} + {s.rounds} x {s.batch_size} pushes; "
        f"seeds {list(s.seeds)}"
    )
    for key, name in (
        ("one_step_log_likelihood", "one-step log-lik"),
        ("forecast_accuracy", "forecast acc"),
        ("outcome_accuracy", "outcome acc"),
    ):
        for strategy, c in s.curves.get(key, {}).items():
            lines.append(
                f"{strategy:>12} {name}: "
                + "  ".join(
                    f"{n}: {m:.3f}±{sd:.3f}"
                    for n, m, sd in zip(c["n_pushes"], c["mean"], c["sd"], strict=True)
                )
            )
    lines.append(s.verdict.get("target", ""))
    lines.append(f"time {s.seconds:.1f} s; files: " + " ".join(s.files))
    return "\n".join(lines)
