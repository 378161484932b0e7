"""Per-fold scores -> one record per (method, mode, horizon) over folds, with the paired test."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from experiments.evaluate.keys import BASELINES, MODE_FORECAST
from experiments.evaluate.scoring import FoldScore

__all__ = ["EvalRecord", "Stat", "aggregate", "find_record", "paired_p"]


@dataclasses.dataclass(frozen=True)
class Stat:
    """A metric over folds: mean, sample sd (ddof 1; NaN for one fold), per-fold values."""

    mean: float
    sd: float
    folds: tuple[float, ...]

    @classmethod
    def of(cls, values) -> Stat:
        v = np.asarray([math.nan if x is None else x for x in values], dtype=np.float64)
        ok = v[np.isfinite(v)]
        mean = float(ok.mean()) if len(ok) else math.nan
        sd = float(ok.std(ddof=1)) if len(ok) > 1 else math.nan
        return cls(mean, sd, tuple(float(x) for x in v))

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "sd": self.sd, "folds": list(self.folds)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Stat:
        nan = math.nan
        return cls(
            nan if d["mean"] is None else d["mean"],
            nan if d["sd"] is None else d["sd"],
            tuple(nan if x is None else x for x in d["folds"]),
        )


_STATS = (
    "accuracy",
    "log_likelihood",
    "accuracy_common",
    "log_likelihood_common",
    "no_mass_fraction",
    "n_states",
    "log_likelihood_smoothed",
    "smoothing_weight",
)
_NO_STAT = Stat(math.nan, math.nan, ())  # a metric a stored evaluation.json does not hold


@dataclasses.dataclass(frozen=True)
class EvalRecord:
    """One (method, mode, horizon) record of ``evaluation.json`` (the report's table row).

    Each metric is a :class:`Stat` over the folds. For a non-baseline method, ``versus_*`` names
    the baseline with the best mean of that metric in the same mode and horizon, and ``p_*`` is
    the two-sided p of :data:`PAIRED_TEST` over the folds (NaN with < 2 folds; 1 / 0 when the
    per-fold differences are all equal (to 1e-12) and zero / non-zero: t is 0 / ±∞).
    """

    method: str
    mode: str
    horizon: int | None
    accuracy: Stat
    log_likelihood: Stat
    accuracy_common: Stat
    log_likelihood_common: Stat
    no_mass_fraction: Stat
    n_states: Stat
    n_steps: int
    n_common_steps: int
    baseline: bool
    versus_accuracy: str = ""
    p_accuracy: float = math.nan
    versus_log_likelihood: str = ""
    p_log_likelihood: float = math.nan
    details: dict[str, float] = dataclasses.field(default_factory=dict)
    log_likelihood_smoothed: Stat = _NO_STAT
    smoothing_weight: Stat = _NO_STAT
    versus_log_likelihood_smoothed: str = ""
    p_log_likelihood_smoothed: float = math.nan
    split: str = "pushes"  # the results table (splits.SPLIT_TABLES)

    @property
    def label(self) -> str:
        """The mode as the table writes it: ``one step``, ``forecast h=5``, ``forecast to end``."""
        if self.mode == MODE_FORECAST:
            return "forecast to end" if self.horizon is None else f"forecast h={self.horizon}"
        return self.mode.replace("_", " ")

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k in _STATS:
            d[k] = d[k].to_dict()
        d["details"] = dict(self.details)
        if self.split == "pushes":  # the default table: written as evaluation.json always had it
            del d["split"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvalRecord:
        f = dict(d)
        for k in _STATS:
            if k in f:  # an evaluation.json from before smoothing lacks the smoothed metrics
                f[k] = Stat.from_dict(f[k])
        for k in ("p_accuracy", "p_log_likelihood", "p_log_likelihood_smoothed"):
            f[k] = math.nan if f.get(k) is None else f[k]
        return cls(**f)


def paired_p(a, b) -> float:
    """Two-sided p of :data:`PAIRED_TEST` of per-fold values ``a`` vs ``b`` (EvalRecord rules)."""
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    d = (x - y)[ok]
    if len(d) < 2:
        return math.nan
    # Zero variance (up to rounding: fold means of equal counts differ in the last bits), where
    # scipy warns of catastrophic cancellation and returns NaN. Equal values: p = 1. A constant
    # nonzero difference leaves the test without a variance to judge it by (t = ±inf on two
    # folds that differ by the same amount is no evidence): no p, shown as "–" and never
    # counted significant.
    scale = max(1.0, float(np.abs(d).max()))
    if float(np.ptp(d)) <= 1e-12 * scale:
        return 1.0 if abs(float(d.mean())) <= 1e-12 * scale else math.nan
    from scipy.stats import ttest_rel  # lazy: only the k-fold table needs scipy

    return float(ttest_rel(x[ok], y[ok]).pvalue)


def aggregate(folds: Sequence[Sequence[FoldScore]]) -> tuple[EvalRecord, ...]:
    """Per-fold scores -> one EvalRecord per (method, mode, horizon), in first-fold order, with
    the paired test of each non-baseline against the best baseline of its mode (EvalRecord)."""
    keys: list[tuple[str, str, int | None]] = []
    by_key: dict[tuple[str, str, int | None], list[FoldScore | None]] = {}
    for k, fold in enumerate(folds):
        for s in fold:
            if s.key not in by_key:
                keys.append(s.key)
                by_key[s.key] = [None] * len(folds)
            by_key[s.key][k] = s

    def values(key, name):
        return [math.nan if s is None else float(getattr(s, name)) for s in by_key[key]]

    records = []
    for key in keys:
        method, mode, horizon = key
        ss = [s for s in by_key[key] if s is not None]
        details: dict[str, float] = {}
        for name in sorted({n for s in ss for n in s.details}):
            details[name] = Stat.of([s.details.get(name, math.nan) for s in ss]).mean
        rec = {n: Stat.of(values(key, n)) for n in _STATS}
        extra: dict[str, Any] = {}
        if method not in BASELINES:
            for metric in ("accuracy", "log_likelihood", "log_likelihood_smoothed"):
                rivals = [k for k in keys if k[0] in BASELINES and k[1:] == key[1:]]
                if not rivals:
                    continue
                best = max(
                    rivals,
                    key=lambda k: np.nan_to_num(Stat.of(values(k, metric)).mean, nan=-np.inf),
                )
                extra[f"versus_{metric}"] = best[0]
                extra[f"p_{metric}"] = paired_p(values(key, metric), values(best, metric))
        records.append(
            EvalRecord(
                method=method,
                mode=mode,
                horizon=horizon,
                n_steps=sum(s.n_steps for s in ss),
                n_common_steps=sum(s.n_common_steps for s in ss),
                baseline=method in BASELINES,
                details=details,
                **rec,
                **extra,
            )
        )
    return tuple(records)


def find_record(
    records: Sequence[EvalRecord],
    method: str,
    mode: str,
    horizon: int | None = None,
    split: str | None = None,
) -> EvalRecord | None:
    """The record of (method, mode, horizon) in table ``split`` (None: the first table that has
    one), or None."""
    return next(
        (
            r
            for r in records
            if (r.method, r.mode, r.horizon) == (method, mode, horizon) and split in (None, r.split)
        ),
        None,
    )
