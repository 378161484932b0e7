"""The active-learning report: learning-curve plot and report.md."""

from __future__ import annotations

import numpy as np

from experiments.active.pool import ActivePool
from experiments.config import ExperimentConfig
from experiments.evaluate import PROB_FLOOR
from experiments.report.figures import pyplot
from experiments.rundir import RunDir
from experiments.summary import ActiveSummary

__all__ = ["plot_curves", "report_markdown"]


def plot_curves(curves_acc: dict, curves_ll: dict, rd: RunDir, name: str, dpi: int) -> None:
    """Learning curves (mean ± sd over seeds) of accuracy and log-likelihood, both strategies."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, curves, label in (
        (axes[0], curves_acc, "held-out next-output accuracy"),
        (axes[1], curves_ll, "held-out log-likelihood per step (nats)"),
    ):
        for strategy, c in curves.items():
            x, mu, sd = np.array(c["n_pushes"]), np.array(c["mean"]), np.array(c["sd"])
            ax.plot(x, mu, marker="o", label=strategy)
            ax.fill_between(x, mu - sd, mu + sd, alpha=0.2)
        ax.set_xlabel("training pushes")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    n_seeds = len(next(iter(curves_acc.values()))["per_seed"])
    fig.suptitle(f"Active learning: mean ± sd over {n_seeds} seeds")
    fig.tight_layout()
    rd.write_with(name, lambda p: fig.savefig(p, dpi=dpi, format="png"))
    plt.close(fig)


def report_markdown(config: ExperimentConfig, pool: ActivePool, summary: ActiveSummary) -> str:
    """report.md of an active-learning run."""
    a = config.active
    acc, ll = summary.curves["accuracy"], summary.curves["log_likelihood_per_step"]
    lines = [
        f"# Active learning: {config.name}",
        "",
        config.description or "",
        "",
        f"Pool: {len(pool)} simulated pushes (the `[actions]` selection, simulated once; a pick is a "
        f"lookup of its recorded push). Per seed {summary.n_held_out} pushes are held out, "
        f"{a.initial_pushes} start the training set, then {a.rounds} rounds add {a.batch_size} "
        f"pushes each. Strategies: {', '.join(a.strategies)}; seeds: {list(a.seeds)}. "
        "Uncertainty = summed entropy of the machine's predicted outputs along the push, "
        "unobserved transitions counted as log|Y| per step (`cryssmex_jax.action_uncertainty`).",
        "",
        "![learning curves](learning_curves.png)",
        "",
        "## Verdict",
        "",
        summary.verdict["accuracy"],
        summary.verdict["log_likelihood_per_step"],
        "",
        "## Learning curves (mean ± sd over seeds)",
        "",
    ]
    strategies = list(acc)
    states = summary.curves["n_states"]
    nomass = summary.curves["no_mass_fraction"]
    base = summary.curves["per_input_accuracy"]
    head = (
        "| pushes | "
        + " | ".join(
            f"{s} accuracy | {s} log-lik/step | {s} no-mass | {s} states" for s in strategies
        )
        + " | "
        + " | ".join(f"per-input baseline accuracy ({s}'s pushes)" for s in strategies)
        + " |"
    )
    lines += [head, "|" + "---|" * (1 + 5 * len(strategies))]
    for k, n in enumerate(acc[strategies[0]]["n_pushes"]):
        row = [str(n)]
        for s in strategies:
            row.append(f"{acc[s]['mean'][k]:.3f} ± {acc[s]['sd'][k]:.3f}")
            row.append(f"{ll[s]['mean'][k]:.3f} ± {ll[s]['sd'][k]:.3f}")
            row.append(f"{nomass[s]['mean'][k]:.3f}")
            row.append(f"{states[s]['mean'][k]:.1f}")
        row += [f"{base[s]['mean'][k]:.3f}" for s in strategies]
        lines.append("| " + " | ".join(row) + " |")
    # Against the per-input baseline (experiments issue): said in numbers, whichever way it goes.
    lines += [
        "",
        "CrySSMEx against the per-input baseline on the same training pushes, last round:",
    ]
    for s in strategies:
        a_m, b_m = acc[s]["mean"][-1], base[s]["mean"][-1]
        word = "above" if a_m > b_m else ("equal to" if a_m == b_m else "below")
        lines.append(
            f"- {s}: accuracy {a_m:.3f} vs {b_m:.3f} ({word} the baseline, {a_m - b_m:+.3f}); the "
            f"log-likelihood scores the {nomass[s]['mean'][-1]:.1%} held-out steps without mass, "
            f"and every true output the machine gave probability 0, at the floor "
            f"ln {PROB_FLOOR:g}."
        )
    enc = config.encoding
    blind = ([] if enc.position else ["start position"]) + (
        ["angle"] if enc.angle == "none" else []
    )
    lines += [
        "",
        "## How the strategy sees the actions",
        "",
        "The machine predicts from the start pose and the input symbols only. "
        + (
            f"This encoding leaves the {' and '.join(blind)} out of the symbol, so actions that "
            "differ only there get the same uncertainty, and the seeded tie-break chooses among "
            "them. "
            if blind
            else ""
        )
        + "An input symbol never seen in training loses all mass at once and costs log|Y| per "
        "remaining step, so the first rounds favour long pushes (the slow speed) with unseen "
        "symbols. A batch is ranked with the machine of its round, so it can hold several "
        "near-identical actions (greedy batch selection, as the issue specifies).",
    ]
    lines += [
        "",
        f"Wall time of this process: {summary.seconds:.1f} s (a resumed run counts only its own "
        f"part); extraction time summed over all rounds: {summary.extract_seconds_total:.1f} s. "
        "Round records: `active/<strategy>/seed-<k>/round-<r>.json`.",
        "",
    ]
    return "\n".join(lines)
