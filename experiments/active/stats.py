"""Active-learning statistics: learning curves over seeds, paired tests per budget, the target.

Every comparison is paired by seed (the strategies of one seed share the pool, the held-out pushes
and the initial pushes) and tested at each budget with :data:`PAIRED_TEST` (two-sided p,
``experiments.evaluate.paired_p``). A strategy **beats** another at a budget only where its mean
difference is > 0 and p < :data:`ALPHA`; all curve metrics are higher-is-better.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from experiments.evaluate import paired_p

__all__ = [
    "ALPHA",
    "CURVE_METRICS",
    "FEWER_TARGET",
    "PAIRED_TEST",
    "curves_of",
    "paired_tests",
    "reach",
    "target",
]

ALPHA = 0.05
FEWER_TARGET = 0.30  # issue 12 item 5: random's final score with >= 30 % fewer pushes
PAIRED_TEST = "paired t-test over seeds (scipy.stats.ttest_rel, two-sided)"
# The learning curves' metrics (held-out, issue 12 item 3), all higher-is-better.
CURVE_METRICS = (
    "one_step_accuracy",
    "one_step_log_likelihood",
    "forecast_accuracy",
    "forecast_log_likelihood",
    "outcome_accuracy",
)


def curves_of(records: dict[str, list[list[dict]]], key: str) -> dict[str, dict[str, list[float]]]:
    """{strategy: {"n_pushes", "mean", "sd" (ddof 1; NaN for one seed), "per_seed" [seed][round]}}."""
    out = {}
    for strategy, per_seed in records.items():
        vals = np.array([[rec["metrics"][key] for rec in recs] for recs in per_seed], dtype=float)
        sd = np.std(vals, axis=0, ddof=1) if len(vals) > 1 else np.full(vals.shape[1], math.nan)
        out[strategy] = {
            "n_pushes": [int(rec["n_pushes"]) for rec in per_seed[0]],
            "mean": np.mean(vals, axis=0).tolist(),
            "sd": sd.tolist(),
            "per_seed": vals.tolist(),
        }
    return out


def paired_tests(curves: dict, a: str, b: str) -> list[dict[str, Any]]:
    """Per budget: ``a`` minus ``b`` paired by seed -> {"n_pushes", "mean", "sd", "p", "better",
    "worse", "n_seeds", "beats" (mean > 0 and p < ALPHA), "loses" (mean < 0 and p < ALPHA)}."""
    u, r = np.asarray(curves[a]["per_seed"]), np.asarray(curves[b]["per_seed"])
    out = []
    for k, n in enumerate(curves[a]["n_pushes"]):
        d = u[:, k] - r[:, k]
        p = paired_p(u[:, k], r[:, k])
        mean = float(np.mean(d))
        sig = math.isfinite(p) and p < ALPHA
        out.append(
            {
                "n_pushes": int(n),
                "mean": mean,
                "sd": float(np.std(d, ddof=1)) if len(d) > 1 else math.nan,
                "p": p,
                "better": int(np.sum(d > 0)),
                "worse": int(np.sum(d < 0)),
                "n_seeds": len(d),
                "beats": bool(sig and mean > 0),
                "loses": bool(sig and mean < 0),
            }
        )
    return out


def reach(curves: dict, reference: str = "random") -> dict[str, Any] | None:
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
    ns = [str(r["n_pushes"]) for r in rows if r[key]]
    return f"{', '.join(ns)} pushes" if ns else "no budget"


def target(curves: dict, tests: dict, reached: dict) -> dict[str, str]:
    """The worded result: one line per (comparison, metric) and the issue's target, plainly."""
    out: dict[str, str] = {}
    for pair, per_metric in tests.items():
        for metric, rows in per_metric.items():
            last = rows[-1]
            out[f"{pair}: {metric}"] = (
                f"{pair}, {metric.replace('_', ' ')}: beats at {_budgets(rows, 'beats')}, "
                f"loses at {_budgets(rows, 'loses')} (p < {ALPHA}, {PAIRED_TEST}); at "
                f"{last['n_pushes']} pushes {last['mean']:+.4f} (better on {last['better']} / "
                f"{last['n_seeds']} seeds, p = {last['p']:.3g})."
            )
    r = reached.get("one_step_log_likelihood")
    if r is None or "uncertainty" not in r["strategies"]:
        out["target"] = "Target not evaluated: needs the uncertainty and random strategies."
        return out
    u = r["strategies"]["uncertainty"]
    first = r["first_pushes"]
    # Reached at the shared initial pushes: random's final score is no better than where every
    # strategy started, so "fewer pushes" measures nothing; not counted as meeting the target.
    degenerate = u["n_pushes"] == first
    fewer_ok = not degenerate and u["fewer"] is not None and u["fewer"] >= FEWER_TARGET - 1e-12
    strat = tests.get("uncertainty vs stratified", {}).get("one_step_log_likelihood")
    beats_strat = bool(strat and strat[-1]["beats"])
    reach_txt = (
        f"reaches random's final one-step log-likelihood ({r['target']:.3f} nats at "
        f"{r['final_pushes']} pushes) at {u['n_pushes']} pushes ({u['fewer']:.0%} fewer; its "
        f"values there vs random's final, p = {u['p_vs_final']:.3g})"
        if u["n_pushes"] is not None
        else f"never reaches random's final one-step log-likelihood ({r['target']:.3f} nats)"
    )
    strat_txt = (
        "no stratified run"
        if strat is None
        else (
            f"against stratified random at {strat[-1]['n_pushes']} pushes "
            f"{strat[-1]['mean']:+.4f} nats, p = {strat[-1]['p']:.3g}"
        )
    )
    if degenerate:
        reach_txt += (
            f" -- the shared {first} initial pushes: random's final score is no better than the "
            "start, so this is no saving"
        )
    met = fewer_ok and beats_strat
    out["target"] = (
        f"Target (uncertainty reaches random's final one-step log-likelihood with >= "
        f"{FEWER_TARGET:.0%} fewer pushes and beats stratified random at p < {ALPHA}): "
        f"**{'met' if met else 'not met'}**. Uncertainty {reach_txt}; {strat_txt}."
    )
    return out
