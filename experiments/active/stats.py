"""Active-learning statistics: learning curves over seeds, the paired comparison, the verdict."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["curves_of", "paired", "verdict"]


def curves_of(records: dict[str, list[list[dict]]], key: str) -> dict[str, dict[str, list[float]]]:
    out = {}
    for strategy, per_seed in records.items():
        vals = np.array([[rec["metrics"][key] for rec in recs] for recs in per_seed], dtype=float)
        out[strategy] = {
            "n_pushes": [int(rec["n_pushes"]) for rec in per_seed[0]],
            "mean": np.nanmean(vals, axis=0).tolist(),
            "sd": np.nanstd(vals, axis=0).tolist(),
            "per_seed": vals.tolist(),
        }
    return out


def paired(curves: dict, higher_is_better: bool = True) -> dict[str, Any] | None:
    """Uncertainty minus random, paired by seed: at the last round and averaged over rounds >= 1."""
    if "uncertainty" not in curves or "random" not in curves:
        return None
    u = np.asarray(curves["uncertainty"]["per_seed"])
    r = np.asarray(curves["random"]["per_seed"])
    diff = (u - r)[:, 1:] if u.shape[1] > 1 else u - r  # round 0 is shared: difference 0
    final, mean_over = diff[:, -1], diff.mean(axis=1)
    n = diff.shape[0]

    def stats(v):
        sd = float(np.std(v, ddof=1)) if n > 1 else math.nan
        return {
            "mean": float(np.mean(v)),
            "sd": sd,
            "sem": sd / math.sqrt(n) if n > 1 else math.nan,
            "seeds_better": int(np.sum(v > 0 if higher_is_better else v < 0)),
            "seeds_worse": int(np.sum(v < 0 if higher_is_better else v > 0)),
            "n_seeds": n,
        }

    return {"final": stats(final), "mean_over_rounds": stats(mean_over)}


def verdict(name: str, p: dict | None, unit: str) -> str:
    if p is None:
        return f"- {name}: only one strategy was run, no comparison."
    f, m = p["final"], p["mean_over_rounds"]
    sem = f["sem"]
    if not math.isfinite(sem):
        strength = "one seed: no spread, no claim"
        clear = False
    elif sem == 0:
        strength = "the same difference on every seed"
        clear = f["mean"] != 0
    else:
        strength = f"{f['mean'] / sem:+.1f} standard errors"
        clear = abs(f["mean"]) > 2 * sem  # a difference of more than two standard errors
    if clear and f["mean"] > 0:
        head = "uncertainty beats random"
    elif clear and f["mean"] < 0:
        head = "random beats uncertainty"
    else:
        head = "no clear difference between uncertainty and random"
    return (
        f"- {name}: **{head}** at the last round: {f['mean']:+.4f}{unit} "
        f"(uncertainty − random, paired by seed; sd {f['sd']:.4f}; {strength}; uncertainty better "
        f"on {f['seeds_better']} / {f['n_seeds']} seeds, worse on {f['seeds_worse']}). "
        f"Averaged over the acquisition rounds: {m['mean']:+.4f}{unit} "
        f"(better on {m['seeds_better']} / {m['n_seeds']} seeds)."
    )
