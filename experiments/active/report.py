"""The active-learning report: one learning-curve figure, one curve table, the paired tests."""

from __future__ import annotations

import math

import numpy as np

from experiments.active.acquire import TIE_DECIMALS
from experiments.active.pool import ActivePool
from experiments.active.stats import ALPHA, CURVE_METRICS, PAIRED_TEST
from experiments.config import ExperimentConfig
from experiments.evaluate import PROB_FLOOR
from experiments.report.figures import pyplot
from experiments.rundir import RunDir
from experiments.summary import ActiveSummary

__all__ = ["metric_label", "plot_curves", "report_markdown"]


def metric_label(metric: str, horizon: int) -> str:
    """The display name of a curve metric."""
    return {
        "one_step_accuracy": "one-step accuracy",
        "one_step_log_likelihood": "one-step log-lik (nats/step)",
        "forecast_accuracy": f"forecast h={horizon} accuracy",
        "forecast_log_likelihood": f"forecast h={horizon} log-lik (nats/step)",
        "outcome_accuracy": "outcome accuracy",
        "one_step_no_mass": "one-step no-mass fraction",
    }.get(metric, metric.replace("_", " "))


def plot_curves(curves: dict, horizon: int, rd: RunDir, name: str, dpi: int) -> None:
    """Learning curves (mean ± sd over seeds) of every curve metric, every strategy, one figure."""
    plt = pyplot()
    metrics = (*CURVE_METRICS, "one_step_no_mass")
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    for ax, metric in zip(axes.ravel(), metrics, strict=True):
        for strategy, c in curves[metric].items():
            x, mu = np.array(c["n_pushes"]), np.array(c["mean"])
            sd = np.nan_to_num(np.array(c["sd"]))
            ax.plot(x, mu, marker="o", label=strategy)
            ax.fill_between(x, mu - sd, mu + sd, alpha=0.15)
        ax.set_xlabel("training pushes")
        ax.set_title(metric_label(metric, horizon), fontsize=10)
        ax.grid(alpha=0.3)
    axes[0, 0].legend()
    n_seeds = len(next(iter(curves[CURVE_METRICS[0]].values()))["per_seed"])
    fig.suptitle(f"Active learning, held-out pushes: mean ± sd over {n_seeds} seeds")
    fig.tight_layout()
    rd.write_with(name, lambda p: fig.savefig(p, dpi=dpi, format="png"))
    plt.close(fig)


def _p(p: float) -> str:
    return "–" if not math.isfinite(p) else f"{p:.3g}"


def report_markdown(config: ExperimentConfig, pool: ActivePool, summary: ActiveSummary) -> str:
    """report.md of an active-learning run."""
    a = config.active
    h = a.horizon
    cv = summary.curves
    strategies = list(summary.strategies)
    lines = [
        f"# Active learning: {config.name}",
        "",
        config.description or "",
        "",
        f"Pool: {len(pool)} simulated pushes (the `[actions]` selection, simulated once; a pick is a "
        f"lookup of its recorded push). Per seed {summary.n_held_out} pushes are held out and "
        f"{a.initial_pushes} start the training set, the same for every strategy; then {a.rounds} "
        f"rounds add {a.batch_size} pushes each. Strategies: {', '.join(strategies)}; "
        f"{len(a.seeds)} seeds. State: `{', '.join(config.events.components)}` "
        f"({config.events.normalize}, fitted on each round's training pushes). "
        "Uncertainty = expected entropy of one predicted output step (the summed output entropy "
        "over the push's steps) + expected entropy of the predicted outcome class, unobserved "
        f"transitions at the maximum (`experiments.active.acquire`; ties to 1e-{TIE_DECIMALS} "
        "nats by the seed). Stratified random: each (start position, speed) once before any "
        "repeats.",
        "",
        "![learning curves](learning_curves.png)",
        "",
        "## Result",
        "",
        summary.verdict["target"],
        "",
    ]
    lines += [f"- {v}" for k, v in summary.verdict.items() if k != "target"]
    lines += ["", "## Learning curves (held-out, mean ± sd over seeds)", ""]
    cols = [*CURVE_METRICS, "one_step_no_mass", "n_states"]
    lines.append("| pushes | strategy | " + " | ".join(metric_label(m, h) for m in cols) + " |")
    lines.append("|" + "---|" * (2 + len(cols)))
    for k, n in enumerate(cv[CURVE_METRICS[0]][strategies[0]]["n_pushes"]):
        for s in strategies:
            row = [str(n), s]
            for m in cols:
                c = cv[m][s]
                fmt = ".1f" if m == "n_states" else ".3f"
                row.append(f"{c['mean'][k]:{fmt}} ± {np.nan_to_num(c['sd'][k]):{fmt}}")
            lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "Baselines on the same training pushes (mean over seeds, last round): "
        + "; ".join(
            f"{s}: Markov one-step log-lik {cv['markov_one_step_log_likelihood'][s]['mean'][-1]:.3f}, "
            f"Markov forecast h={h} log-lik {cv['markov_forecast_log_likelihood'][s]['mean'][-1]:.3f}, "
            f"nearest-neighbour outcome accuracy {cv['nearest_outcome_accuracy'][s]['mean'][-1]:.3f}"
            for s in strategies
        )
        + f". Steps without mass fall back to the per-symbol distribution (floor ln {PROB_FLOOR:g}).",
        "",
        f"## Paired tests per budget ({PAIRED_TEST}; beats = mean > 0 and p < {ALPHA})",
        "",
    ]
    if summary.comparison:
        pairs = list(summary.comparison)
        lines.append(
            "| metric | pushes | " + " | ".join(f"{p}: mean diff (p)" for p in pairs) + " |"
        )
        lines.append("|" + "---|" * (2 + len(pairs)))
        for m in CURVE_METRICS:
            for k, n in enumerate(cv[m][strategies[0]]["n_pushes"]):
                if k == 0:
                    continue  # round 0 is shared by every strategy: difference 0
                row = [metric_label(m, h), str(n)]
                for p in pairs:
                    t = summary.comparison[p][m][k]
                    mark = " **beats**" if t["beats"] else (" **loses**" if t["loses"] else "")
                    row.append(f"{t['mean']:+.4f} ({_p(t['p'])}){mark}")
                lines.append("| " + " | ".join(row) + " |")
        rows = [
            t
            for p in pairs
            for m in CURVE_METRICS
            for t in summary.comparison[p][m][1:]  # round 0 shared
        ]
        n_sig = sum(t["beats"] or t["loses"] for t in rows)
        lines += [
            "",
            f"{n_sig} of these {len(rows)} tests reach p < {ALPHA}; with no difference at all, "
            f"about {len(rows) * ALPHA:.1f} would by chance (no correction for multiple tests).",
        ]
    else:
        lines.append("Only one strategy: no comparison.")
    lines += ["", "## Pushes needed to reach random's final score (mean curves)", ""]
    lines.append("| metric | random's final | " + " | ".join(strategies) + " |")
    lines.append("|" + "---|" * (2 + len(strategies)))
    for m in CURVE_METRICS:
        r = summary.reach.get(m)
        if r is None:
            continue
        row = [metric_label(m, h), f"{r['target']:.3f} at {r['final_pushes']}"]
        for s in strategies:
            v = r["strategies"][s]
            row.append(
                "not reached"
                if v["n_pushes"] is None
                else f"{v['n_pushes']} ({v['fewer']:.0%} fewer)"
            )
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        f"Wall time of this process: {summary.seconds:.1f} s (a resumed run counts only its own "
        f"part); extraction time summed over all distinct training sets: "
        f"{summary.extract_seconds_total:.1f} s (nearly all XLA compilation for each new event "
        "count). Round records: `active/<strategy>/seed-<k>/round-<r>.json`.",
        "",
    ]
    return "\n".join(lines)
