"""The one scorer, the probability floor and the one smoothing rule (package docstring)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from experiments.events import Sequences

__all__ = [
    "PROB_FLOOR",
    "FoldScore",
    "Prediction",
    "Scores",
    "attach_inner",
    "fold_scores",
    "normalised",
    "output_distribution",
    "score",
    "smoothed",
    "smoothing_weight",
    "unseen_input_fraction",
]

# Probability floor of the log-likelihood: a step without mass scores ln 1e-6 = -13.8 nats, about
# ten times the worst per-step loss of a real prediction on the paper run (min p ~ 1e-2 -> -4.6),
# so a missing prediction is clearly worse than any made one but does not swamp the mean.
PROB_FLOOR = 1e-6


@dataclasses.dataclass(frozen=True)
class Scores:
    """What :func:`score` measures over the valid steps of a batch (module docstring rules)."""

    accuracy: float
    accuracy_with_mass: float
    log_likelihood_per_step: float
    no_mass_fraction: float
    n_steps: int


def score(output_probs: np.ndarray, outputs: np.ndarray) -> Scores:
    """Score predicted output distributions against the true outputs (the one scorer).

    output_probs: float [B, T, Y] (rows sum to 1, or all 0 = no mass);
    outputs: int [B, T] true output symbols, -1 = padding (not scored).
    Steps are taken push by push in order, so the means are reproducible bit for bit.
    """
    p_all = np.asarray(output_probs, dtype=np.float64)
    y_all = np.asarray(outputs, dtype=np.int64)
    if p_all.ndim != 3 or y_all.shape != p_all.shape[:2]:
        raise ValueError(
            f"score: expected output_probs [B, T, Y] and outputs [B, T], got {p_all.shape}, "
            f"{y_all.shape}"
        )
    valid = y_all >= 0
    p, y = p_all[valid], y_all[valid]  # [S, Y], [S]
    if len(y) == 0:
        return Scores(math.nan, math.nan, math.nan, math.nan, 0)
    if y.max() >= p.shape[1]:
        raise ValueError(f"score: output symbol {y.max()} >= Y = {p.shape[1]}")
    has_mass = p.sum(axis=1) > 0
    pred = np.argmax(p, axis=1)  # ties -> lowest index
    correct = has_mass & (pred == y)
    ll = np.log(np.maximum(p[np.arange(len(y)), y], PROB_FLOOR))
    return Scores(
        accuracy=float(correct.mean()),
        accuracy_with_mass=float(correct[has_mass].mean()) if has_mass.any() else math.nan,
        log_likelihood_per_step=float(ll.mean()),
        no_mass_fraction=float(1.0 - has_mass.mean()),
        n_steps=len(y),
    )


def unseen_input_fraction(train: Sequences, held: Sequences) -> float:
    """Fraction of held-out steps whose input symbol never occurs in the training pushes."""
    if held.n_steps == 0:
        return math.nan
    seen = np.unique(np.concatenate(train.inputs)) if train.n_steps else np.zeros(0, np.int64)
    x = np.concatenate(held.inputs)
    return float(1.0 - np.isin(x, seen).mean())


def normalised(out_p: np.ndarray) -> np.ndarray:
    """Rows with mass scaled to sum exactly 1 (forward's rows do up to rounding)."""
    mass = out_p.sum(axis=2, keepdims=True)  # [B, T, 1]
    return np.divide(out_p, mass, out=np.zeros_like(out_p), where=mass > 0)


def output_distribution(outputs: np.ndarray, n_outputs: int) -> np.ndarray:
    counts = np.bincount(outputs, minlength=n_outputs).astype(np.float64)[:n_outputs]
    return counts / max(counts.sum(), 1.0)


@dataclasses.dataclass(frozen=True)
class Prediction:
    """One method's per-step distributions in one mode of one fold (before the fallback).

    probs: float [B, T, L] (rows sum to 1, or all 0 = no mass); fallback: float [B, T, L] the
    per-symbol/majority distribution of each step; targets: int [B, T], -1 = not scored.
    """

    method: str
    mode: str
    horizon: int | None
    probs: np.ndarray
    fallback: np.ndarray
    targets: np.ndarray
    n_states: int
    details: tuple[tuple[str, float], ...] = ()
    inner: Prediction | None = None  # the same method and mode on the inner split: chooses λ


@dataclasses.dataclass(frozen=True)
class FoldScore:
    """One (method, mode, horizon) row of one fold (``folds/<k>/scores.json``)."""

    method: str
    mode: str
    horizon: int | None
    accuracy: float
    log_likelihood: float
    accuracy_common: float
    log_likelihood_common: float
    no_mass_fraction: float
    n_steps: int
    n_common_steps: int
    n_states: int
    details: dict[str, float] = dataclasses.field(default_factory=dict)
    log_likelihood_smoothed: float = math.nan  # NaN: no inner split to choose λ on
    smoothing_weight: float = math.nan  # λ of the back-off mixture (module docstring)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FoldScore:
        # null is a NaN metric, but a None horizon ("to the end" / no horizon) stays None: a NaN
        # key only matched other rows' keys because math.nan is one object.
        return cls(**{k: (math.nan if v is None and k != "horizon" else v) for k, v in d.items()})

    @property
    def key(self) -> tuple[str, str, int | None]:
        return (self.method, self.mode, self.horizon)


def _true_output_probs(pred: Prediction) -> tuple[np.ndarray, np.ndarray]:
    """(p, f) float [S]: the method's and its fallback's probability of the true target at the
    scored steps where the method has mass (the only steps where λ acts)."""
    sel = (pred.targets >= 0) & (pred.probs.sum(axis=2) > 0)  # [B, T]
    y = pred.targets[sel]
    rows = np.arange(len(y))
    return pred.probs[sel][rows, y], pred.fallback[sel][rows, y]


def smoothing_weight(pred: Prediction) -> float:
    """The back-off weight λ in [0, 1] that maximises the mean log-likelihood of the mixture
    (1 − λ) p + λ p_fallback over ``pred``'s steps with mass (module docstring).

    Meant for a prediction on the inner split of the training pushes (``Prediction.inner``).
    The mean of ln((1 − λ) p + λ f) is concave in λ, so its maximiser is where the slope
    Σ (f − p) / ((1 − λ) p + λ f) changes sign: λ = 0 when the slope at 0 is <= 0 (every true
    output already has p > 0 and the fallback does not help), λ = 1 when it is still >= 0 at 1,
    else bisection (60 halvings, deterministic). Steps where p = f (to 1e-12; p = f = 0 is the
    floor) are constant in λ and left out; the floor itself (below 1e-6) is not part of the
    objective. 0 when no step depends on λ.
    """
    p, f = _true_output_probs(pred)
    # Steps where p = f (to rounding: a method whose distribution is its fallback, e.g. the
    # per-symbol baseline) do not depend on λ either; kept, they make a flat objective's
    # bisection return a meaningless λ.
    keep = ((p > 0) | (f > 0)) & (np.abs(f - p) > 1e-12)
    p, f = p[keep], f[keep]
    d = f - p
    if not len(p):
        return 0.0
    if np.all(p > 0) and float(np.sum(d / p)) <= 0.0:
        return 0.0
    if np.all(f > 0) and float(np.sum(d / f)) >= 0.0:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(60):  # inside (0, 1) every denominator is > 0: p > 0 or f > 0
        mid = 0.5 * (lo + hi)
        if float(np.sum(d / ((1.0 - mid) * p + mid * f))) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def smoothed(pred: Prediction, weight: float) -> np.ndarray:
    """float [B, T, L]: (1 − λ) p + λ p_fallback where the method has mass, the fallback where
    it has none (λ = ``weight``)."""
    has = pred.probs.sum(axis=2, keepdims=True) > 0
    return np.where(has, (1.0 - weight) * pred.probs + weight * pred.fallback, pred.fallback)


def attach_inner(preds: Sequence[Prediction], inner: Sequence[Prediction]) -> list[Prediction]:
    """``preds`` with each one's ``inner`` set to the prediction of the same (method, mode,
    horizon) in ``inner`` (those already carrying one, e.g. the peers', are kept as they are)."""
    by_key = {(p.method, p.mode, p.horizon): p for p in inner}
    return [
        p
        if p.inner is not None
        else dataclasses.replace(p, inner=by_key.get((p.method, p.mode, p.horizon)))
        for p in preds
    ]


def fold_scores(preds: Sequence[Prediction]) -> list[FoldScore]:
    """Score one fold's predictions: fallback, the one scorer, the common-mass steps (per mode),
    and the smoothed log-likelihood with λ chosen on each prediction's ``inner`` split (NaN
    without one). Accuracy is that of the unsmoothed distribution (module docstring)."""
    groups: dict[tuple[str, int | None], list[Prediction]] = {}
    for p in preds:
        groups.setdefault((p.mode, p.horizon), []).append(p)
    out = []
    for group in groups.values():
        valid = group[0].targets >= 0
        masses = [p.probs.sum(axis=2) > 0 for p in group]
        common = np.logical_and.reduce(masses) & valid
        for p, has in zip(group, masses, strict=True):
            filled = smoothed(p, 0.0)  # the fallback where the method has no mass
            s = score(filled, p.targets)
            sc = score(filled, np.where(common, p.targets, -1))
            lam = smoothing_weight(p.inner) if p.inner is not None else math.nan
            ll_s = (
                score(smoothed(p, lam), p.targets).log_likelihood_per_step
                if math.isfinite(lam)
                else math.nan
            )
            n_valid = int(valid.sum())
            out.append(
                FoldScore(
                    method=p.method,
                    mode=p.mode,
                    horizon=p.horizon,
                    accuracy=s.accuracy,
                    log_likelihood=s.log_likelihood_per_step,
                    accuracy_common=sc.accuracy,
                    log_likelihood_common=sc.log_likelihood_per_step,
                    no_mass_fraction=float(1.0 - has[valid].mean()) if n_valid else math.nan,
                    n_steps=n_valid,
                    n_common_steps=int(common.sum()),
                    n_states=p.n_states,
                    details=dict(p.details),
                    log_likelihood_smoothed=ll_s,
                    smoothing_weight=lam,
                )
            )
    return out
