"""Active-learning statistics: learning curves over seeds, corrected paired tests, the target.

Every comparison is against stratified random (:data:`REFERENCE`, the control to beat), paired
by seed (the strategies of one seed share the pool, the held-out pushes and the initial pushes)
and tested at each budget with :data:`PAIRED_TEST`. The p-values of one metric -- every other
strategy at every budget after the shared first one -- are one family, corrected by Holm's
step-down method (:func:`holm`). A strategy **beats** the reference at a budget where its mean
difference is > 0 and the corrected p < :data:`ALPHA`; all curve metrics are higher-is-better.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from experiments.evaluate import paired_p

__all__ = [
    "ALPHA",
    "CORRECTION",
    "CURVE_METRICS",
    "FEWER_TARGET",
    "PAIRED_TEST",
    "RARE_OUTCOMES",
    "REFERENCE",
    "curves_of",
    "holm",
    "paired_tests",
    "reach",
    "target",
]

ALPHA = 0.05
# The outcome classes whose log-likelihood is its own curve: the rare consequences of a push.
RARE_OUTCOMES = ("tilted", "flipped")
FEWER_TARGET = 0.30  # the reference's final score with >= 30 % fewer pushes
REFERENCE = "stratified"
PAIRED_TEST = "paired t-test over seeds (scipy.stats.ttest_rel, two-sided)"
CORRECTION = "Holm step-down over every strategy and budget of a metric"
# The learning curves' metrics (held-out, smoothed log-likelihoods), all higher-is-better.
CURVE_METRICS = (
    "one_step_log_likelihood",
    "one_step_accuracy",
    "forecast_log_likelihood",
    "forecast_accuracy",
    "outcome_log_likelihood",
    "outcome_accuracy",
    "rare_outcome_log_likelihood",
)


def curves_of(records: dict[str, list[list[dict]]], key: str) -> dict[str, dict[str, list[float]]]:
    """{strategy: {"n_pushes", "mean", "sd" (ddof 1; NaN for one seed), "sem", "per_seed"
    [seed][round]}}; NaN values (a seed without any held-out push of a class) are left out."""
    out = {}
    for strategy, per_seed in records.items():
        vals = np.array([[rec["metrics"][key] for rec in recs] for recs in per_seed], dtype=float)
        n = np.isfinite(vals).sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(n > 0, np.nansum(vals, axis=0) / np.maximum(n, 1), math.nan)
            dev = np.where(np.isfinite(vals), vals - mean[None, :], 0.0)
            sd = np.where(n > 1, np.sqrt((dev**2).sum(axis=0) / np.maximum(n - 1, 1)), math.nan)
        out[strategy] = {
            "n_pushes": [int(rec["n_pushes"]) for rec in per_seed[0]],
            "mean": mean.tolist(),
            "sd": sd.tolist(),
            "sem": (sd / np.sqrt(np.maximum(n, 1))).tolist(),
            "per_seed": vals.tolist(),
        }
    return out


def holm(p: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (NaN stays NaN and is not counted in the family)."""
    p = np.asarray(p, np.float64)
    ok = np.flatnonzero(np.isfinite(p))
    adj = np.full(len(p), math.nan)
    order = ok[np.argsort(p[ok], kind="stable")]
    m, run = len(order), 0.0
    for k, i in enumerate(order):
        run = max(run, min(1.0, (m - k) * p[i]))
        adj[i] = run
    return adj.tolist()


def paired_tests(curves: dict, strategies: Sequence[str], reference: str) -> dict[str, list]:
    """Per strategy and budget, the strategy minus ``reference`` paired by seed ->
    {strategy: [{"n_pushes", "mean", "sd", "p" (uncorrected), "p_holm", "better", "worse",
    "n_seeds", "beats" (mean > 0 and p_holm < ALPHA), "loses"}]}; the first budget (shared by
    every strategy) is reported but not tested."""
    ref = np.asarray(curves[reference]["per_seed"])
    rows: dict[str, list[dict[str, Any]]] = {}
    for s in strategies:
        u = np.asarray(curves[s]["per_seed"])
        rows[s] = []
        for k, n in enumerate(curves[s]["n_pushes"]):
            d = u[:, k] - ref[:, k]
            d = d[np.isfinite(d)]
            rows[s].append(
                {
                    "n_pushes": int(n),
                    "mean": float(np.mean(d)) if len(d) else math.nan,
                    "sd": float(np.std(d, ddof=1)) if len(d) > 1 else math.nan,
                    "p": paired_p(u[:, k], ref[:, k]) if k > 0 else math.nan,
                    "better": int(np.sum(d > 0)),
                    "worse": int(np.sum(d < 0)),
                    "n_seeds": len(d),
                }
            )
    flat = [r for s in strategies for r in rows[s]]
    for r, q in zip(flat, holm([r["p"] for r in flat]), strict=True):
        sig = math.isfinite(q) and q < ALPHA
        r["p_holm"] = q
        r["beats"] = bool(sig and r["mean"] > 0)
        r["loses"] = bool(sig and r["mean"] < 0)
    return rows


def reach(curves: dict, reference: str = REFERENCE) -> dict[str, Any] | None:
    """Pushes each strategy needs for its mean curve to reach ``reference``'s final mean.

    {"target": the reference's mean at its last budget, "final_pushes": that budget,
    "first_pushes": the first (shared) budget,
    "strategies": {s: {"n_pushes" (first budget whose mean >= target, None if none),
    "fewer" (1 - n_pushes / final_pushes), "p_vs_final" (PAIRED_TEST of s at that budget against
    the reference's final values; None where not reached)}}}; None without the reference.
    """
    if reference not in curves:
        return None
    ref = curves[reference]
    goal, n_final = float(ref["mean"][-1]), int(ref["n_pushes"][-1])
    ref_final = np.asarray(ref["per_seed"])[:, -1]
    out: dict[str, Any] = {}
    for s, c in curves.items():
        hit = next((k for k, m in enumerate(c["mean"]) if m >= goal), None)
        if hit is None:
            out[s] = {"n_pushes": None, "fewer": None, "p_vs_final": None}
            continue
        n = int(c["n_pushes"][hit])
        out[s] = {
            "n_pushes": n,
            "fewer": 1.0 - n / n_final,
            "p_vs_final": paired_p(np.asarray(c["per_seed"])[:, hit], ref_final),
        }
    return {
        "target": goal,
        "final_pushes": n_final,
        "first_pushes": int(ref["n_pushes"][0]),
        "strategies": out,
    }


def _budgets(rows: list[dict], key: str) -> str:
    ns = [str(r["n_pushes"]) for r in rows if r.get(key)]
    return f"{', '.join(ns)} pushes" if ns else "no budget"


def target(curves: dict, tests: dict, reached: dict, strategy: str = "information_gain") -> dict:
    """The worded result: one line per (strategy, metric) against the reference, and the target
    (``strategy`` reaches the reference's final smoothed one-step log-likelihood with >=
    FEWER_TARGET fewer pushes and beats it on the rare-outcome log-likelihood at some budget)."""
    out: dict[str, str] = {}
    for metric, per in tests.items():
        for s, rows in per.items():
            last = rows[-1]
            out[f"{s} vs {REFERENCE}: {metric}"] = (
                f"{s} vs {REFERENCE}, {metric.replace('_', ' ')}: beats at "
                f"{_budgets(rows, 'beats')}, loses at {_budgets(rows, 'loses')} (Holm-corrected "
                f"p < {ALPHA}); at {last['n_pushes']} pushes {last['mean']:+.4f} (better on "
                f"{last['better']} / {last['n_seeds']} seeds, p = {last['p']:.3g}, corrected "
                f"{last['p_holm']:.3g})."
            )
    r = reached.get("one_step_log_likelihood")
    rare = tests.get("rare_outcome_log_likelihood", {}).get(strategy)
    if r is None or strategy not in r["strategies"] or rare is None:
        out["target"] = f"Target not evaluated: needs the {strategy} and {REFERENCE} strategies."
        return out
    u = r["strategies"][strategy]
    first = r["first_pushes"]
    degenerate = u["n_pushes"] == first
    fewer_ok = not degenerate and u["fewer"] is not None and u["fewer"] >= FEWER_TARGET - 1e-12
    beats = [row for row in rare if row["beats"]]
    reach_txt = (
        f"reaches {REFERENCE}'s final smoothed one-step log-likelihood ({r['target']:.3f} nats "
        f"at {r['final_pushes']} pushes) at {u['n_pushes']} pushes ({u['fewer']:.0%} fewer)"
        if u["n_pushes"] is not None
        else f"never reaches {REFERENCE}'s final smoothed one-step log-likelihood "
        f"({r['target']:.3f} nats)"
    )
    if degenerate:
        reach_txt += f" -- the shared {first} initial pushes, so no saving"
    best = max(rare[1:], key=lambda row: row["mean"] if math.isfinite(row["mean"]) else -math.inf)
    rare_txt = (
        f"beats it on the rare-outcome log-likelihood at {_budgets(rare, 'beats')}"
        if beats
        else f"does not beat it on the rare-outcome log-likelihood at any budget (best: "
        f"{best['mean']:+z.3f} nats at {best['n_pushes']} pushes, corrected p = "
        f"{best['p_holm']:.3g})"
    )
    met = fewer_ok and bool(beats)
    out["target"] = (
        f"Target ({strategy} reaches {REFERENCE} random's final smoothed one-step "
        f"log-likelihood with >= {FEWER_TARGET:.0%} fewer pushes and beats it on the rare-outcome "
        f"log-likelihood at some budget, Holm-corrected p < {ALPHA}): "
        f"**{'met' if met else 'not met'}**. {strategy} {reach_txt}; it {rare_txt}."
    )
    return out
