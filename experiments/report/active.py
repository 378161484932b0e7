"""The active-learning report: one learning-curve figure per score, its table, the tests."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

import mjx_polyflap as mp
from experiments.active.stats import (
    ALPHA,
    CORRECTION,
    CURVE_METRICS,
    PAIRED_TEST,
    RARE_OUTCOMES,
    REFERENCE,
)
from experiments.config import ExperimentConfig, run_description
from experiments.evaluate import PROB_FLOOR
from experiments.report.figures import pyplot
from experiments.rundir import RunDir
from experiments.summary import ActiveSummary

__all__ = [
    "band_halfwidth",
    "curve_file",
    "metric_label",
    "pick_mix",
    "plot_curves",
    "report_markdown",
]

# The band of every curve: this two-sided t-interval of the mean over the seeds.
BAND_LEVEL = 0.95


def band_halfwidth(curve: dict) -> np.ndarray:
    """Half the :data:`BAND_LEVEL` t-interval of the mean at each point of one strategy's curve
    (``experiments.active.stats.curves_of``): t_{n-1} quantile x sd / sqrt(n), n the seeds with
    a value at that point; 0 where fewer than two have one."""
    n = np.isfinite(np.asarray(curve["per_seed"], float)).sum(axis=0)
    t = stats.t.ppf(0.5 + BAND_LEVEL / 2, np.maximum(n - 1, 1))
    return np.where(n > 1, t * np.nan_to_num(np.asarray(curve["sem"], float)), 0.0)


def metric_label(metric: str, horizon: int) -> str:
    """The display name of a curve metric."""
    return {
        "one_step_accuracy": "one-step accuracy",
        "one_step_log_likelihood": "one-step log-lik, smoothed (nats/step)",
        "one_step_log_likelihood_raw": "one-step log-lik, raw (nats/step)",
        "one_step_zero_probability": "one-step share of p(true) = 0",
        "forecast_accuracy": f"forecast h={horizon} accuracy",
        "forecast_log_likelihood": f"forecast h={horizon} log-lik, smoothed (nats/step)",
        "outcome_accuracy": "outcome accuracy",
        "outcome_log_likelihood": "outcome log-lik, smoothed (nats/push)",
        "rare_outcome_log_likelihood": "rare-outcome (tilted, flipped) log-lik, smoothed "
        "(nats/push)",
        "one_step_no_mass": "one-step no-mass share",
    }.get(metric, metric.replace("_", " "))


def curve_file(metric: str) -> str:
    """The run-directory file of one metric's figure."""
    return f"curves/{metric}.png"


def _draw(ax, curves: dict, metric: str, tests: dict) -> None:
    for strategy, c in curves[metric].items():
        x, mu = np.array(c["n_pushes"]), np.array(c["mean"], float)
        band = band_halfwidth(c)
        (line,) = ax.plot(x, mu, marker="o", ms=3, label=strategy)
        ax.fill_between(x, mu - band, mu + band, alpha=0.15, color=line.get_color())
        rows = tests.get(metric, {}).get(strategy, [])
        won = [k for k, r in enumerate(rows) if r["beats"]]
        if won:
            ax.plot(x[won], mu[won], "*", ms=13, color=line.get_color(), mec="k", mew=0.6)
    ax.set_xlabel("training pushes")
    ax.grid(alpha=0.3)


def plot_curves(
    curves: dict, tests: dict, horizon: int, rd: RunDir, name: str, dpi: int
) -> list[str]:
    """One figure per curve metric (``curve_file``) and all of them in ``name``: mean over seeds,
    the 95 % t-interval of the mean (:func:`band_halfwidth`), a star where a strategy beats the
    reference (corrected test). Returns the files written."""
    plt = pyplot()
    (rd / "curves").mkdir(parents=True, exist_ok=True)
    n_seeds = len(next(iter(curves[CURVE_METRICS[0]].values()))["per_seed"])
    note = (
        f"mean over {n_seeds} seeds, band: {100 * BAND_LEVEL:.0f} % t-interval of the mean; "
        f"* beats {REFERENCE} (Holm-corrected p < {ALPHA})"
    )
    files = []
    for metric in CURVE_METRICS:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        _draw(ax, curves, metric, tests)
        ax.set_title(f"{metric_label(metric, horizon)}\n{note}", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        rd.write_with(curve_file(metric), lambda p, f=fig: f.savefig(p, dpi=dpi, format="png"))
        plt.close(fig)
        files.append(curve_file(metric))
    over = (*CURVE_METRICS, "one_step_zero_probability")
    fig, axes = plt.subplots(2, 4, figsize=(19, 8))
    for ax, metric in zip(axes.ravel(), over, strict=True):
        _draw(ax, curves, metric, tests)
        ax.set_title(metric_label(metric, horizon), fontsize=10)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Active learning on held-out pushes: {note}")
    fig.tight_layout()
    rd.write_with(name, lambda p: fig.savefig(p, dpi=dpi, format="png"))
    plt.close(fig)
    return [name, *files]


def _p(p: float | None) -> str:
    return "–" if p is None or not math.isfinite(p) else f"{p:.3g}"


def _split_text(config: ExperimentConfig) -> str:
    kind = config.active.split
    share = config.evaluation.held_out_fraction
    if kind == "start_positions":
        return f"every push of a seeded {share:.0%} of the start positions (unseen starts)"
    return f"a seeded {share:.0%} of the pushes"


def pick_mix(dataset: mp.Dataset, picks: dict[str, dict[str, list[list[int]]]]) -> list[str]:
    """A table of what each strategy picked, every round of every seed pooled (``picks``:
    ``ActiveSummary.picks``, indices into the pool ``dataset``), against the whole pool: the
    share of rare outcomes (:data:`RARE_OUTCOMES`), the spread of a seed's push angles and the
    start positions its picks cover (means over the seeds), and the share of each speed. Does a
    strategy seek out the rare consequences, or spread its pushes wider than the pool is
    spread?"""
    outcome = np.asarray(dataset.outcome, np.int64)
    angle = np.asarray(dataset.actions.angle, np.float64)
    start = np.asarray(dataset.actions.start_position, np.int64)
    speed = np.asarray(dataset.actions.speed, np.int64)
    rare = np.isin(outcome, [mp.OUTCOMES.index(o) for o in RARE_OUTCOMES])
    n_speeds = int(speed.max(initial=0)) + 1

    def row(name: str, groups: list[np.ndarray]) -> str:
        every = np.concatenate(groups)
        shares = np.bincount(speed[every], minlength=n_speeds) / max(len(every), 1)
        spread = np.mean([angle[g].std() for g in groups])
        starts = np.mean([len(np.unique(start[g])) for g in groups])
        return (
            f"| {name} | {len(every) / len(groups):.0f} | {rare[every].mean():.1%} | "
            f"{spread:.1f} | {starts:.1f} | {' / '.join(f'{v:.2f}' for v in shares)} |"
        )

    lines = [
        "## What each strategy picked (every round of every seed)",
        "",
        "A seed picks among the pushes it did not hold out; the spread of the angles and the "
        "start positions covered are a seed's own, averaged over the seeds.",
        "",
        f"| strategy | pushes per seed | {' or '.join(RARE_OUTCOMES)} | sd of the angle (°) | "
        f"start positions | speeds {' / '.join(map(str, range(n_speeds)))} |",
        "|---|---|---|---|---|---|",
    ]
    for strategy, seeds in picks.items():
        groups = [
            np.concatenate([np.asarray(r, np.int64) for r in rounds]) for rounds in seeds.values()
        ]
        if groups and sum(map(len, groups)):
            lines.append(row(strategy, groups))
    lines.append(row("the pool", [np.arange(len(outcome))]))
    return lines


def report_markdown(
    config: ExperimentConfig, summary: ActiveSummary, dataset: mp.Dataset | None = None
) -> str:
    """report.md of an active-learning run: per score its figure and table side by side, and
    with the pool's ``dataset`` what each strategy picked (:func:`pick_mix`)."""
    a, ev = config.active, config.evaluation
    h = a.horizon
    cv = summary.curves
    strategies = list(summary.strategies)
    lines = [
        f"# Active learning: {config.name}",
        "",
        run_description(config),
        "",
        f"Pool: {summary.n_pool} simulated pushes (the `[actions]` selection, simulated once; a "
        f"pick is a lookup of its recorded push). Held out per seed: {_split_text(config)} "
        f"({summary.n_held_out} pushes for the first seed); {a.initial_pushes} pushes start the "
        f"training set; both the same for every strategy of a seed. Then {a.rounds} rounds add "
        f"{a.batch_size} pushes each. Strategies: {', '.join(strategies)}; {len(a.seeds)} seeds. "
        f"State: `{', '.join(config.events.components)}`. Every score is the evaluation's one "
        f"scorer (`experiments.evaluate.score_fold`: back-off `{ev.backoff}`, log-likelihoods "
        "smoothed with λ chosen on each round's inner split); the raw log-likelihood and the "
        "share of steps whose true output got probability 0 are diagnostics. Information gain: "
        f"Dirichlet posteriors (prior strength {a.prior_strength:g}, the back-off distribution "
        f"as the prior's shape), averaged over {a.committee} bootstrap count tables, greedy over "
        "the batch (`experiments.active.acquire`).",
        "",
        "## Result",
        "",
        summary.verdict["target"],
        "",
        f"Tests: {PAIRED_TEST} of each strategy against {REFERENCE} random at every budget; "
        f"{CORRECTION} (p_holm); a star in a figure and **beats** in a table: mean difference "
        f"> 0 and p_holm < {ALPHA}.",
        "",
    ]
    for metric in CURVE_METRICS:
        lines += [
            f"## {metric_label(metric, h)}",
            "",
            f"![{metric}]({curve_file(metric)})",
            "",
            "| pushes | "
            + " | ".join(strategies)
            + " | "
            + " | ".join(f"{s} − {REFERENCE} (p_holm)" for s in strategies if s != REFERENCE)
            + " |",
        ]
        others = [s for s in strategies if s != REFERENCE]
        lines.append("|" + "---|" * (1 + len(strategies) + len(others)))
        tests = summary.comparison.get(metric, {})
        for k, n in enumerate(cv[metric][strategies[0]]["n_pushes"]):
            row = [str(n)]
            for s in strategies:
                c = cv[metric][s]
                row.append(f"{c['mean'][k]:.3f} ± {np.nan_to_num(c['sd'][k]):.3f}")
            for s in others:
                if s not in tests:
                    row.append("–")
                    continue
                t = tests[s][k]
                mark = " **beats**" if t["beats"] else (" **loses**" if t["loses"] else "")
                row.append(f"{t['mean']:+z.4f} ({_p(t['p_holm'])}){mark}")
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    lines += [f"## Pushes needed to reach {REFERENCE}'s final score (mean curves)", ""]
    lines.append(f"| metric | {REFERENCE}'s final | " + " | ".join(strategies) + " |")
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
    if dataset is not None:
        lines += ["", *pick_mix(dataset, summary.picks)]
    diag = ("one_step_log_likelihood_raw", "one_step_zero_probability", "n_states")
    lines += ["", "## Diagnostics (mean ± sd over seeds)", ""]
    lines.append("| pushes | strategy | " + " | ".join(metric_label(m, h) for m in diag) + " |")
    lines.append("|" + "---|" * (2 + len(diag)))
    for k, n in enumerate(cv[diag[0]][strategies[0]]["n_pushes"]):
        for s in strategies:
            cells = [
                f"{cv[m][s]['mean'][k]:.3f} ± {np.nan_to_num(cv[m][s]['sd'][k]):.3f}" for m in diag
            ]
            lines.append(f"| {n} | {s} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Baselines of the scorer on the same training pushes (mean over seeds, last round): "
        + "; ".join(
            f"{s}: Markov one-step {cv['markov_one_step_log_likelihood'][s]['mean'][-1]:.3f}, "
            f"per-symbol one-step {cv['per_symbol_one_step_log_likelihood'][s]['mean'][-1]:.3f}, "
            f"Markov h={h} {cv['markov_forecast_log_likelihood'][s]['mean'][-1]:.3f} (smoothed "
            f"nats/step), nearest-neighbour outcome accuracy "
            f"{cv['nearest_outcome_accuracy'][s]['mean'][-1]:.3f}"
            for s in strategies
        )
        + f". Log-likelihood floor ln {PROB_FLOOR:g}.",
        "",
        f"Wall time of this process: {summary.seconds:.1f} s (a resumed run counts only its own "
        f"part); extraction time summed over all distinct training sets: "
        f"{summary.extract_seconds_total:.1f} s. Round records: "
        "`active/<strategy>/seed-<k>/round-<r>.json`.",
        "",
    ]
    return "\n".join(lines)
