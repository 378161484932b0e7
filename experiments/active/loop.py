"""The active-learning loop: per (strategy, seed) rounds of extract -> score -> pick (resumable)."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from typing import Any

import numpy as np
from tqdm.auto import tqdm

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.active.acquire import action_uncertainty, outcome_table, select_batch
from experiments.active.pool import (
    TAG_RANDOM,
    TAG_STRATA,
    TAG_TIES,
    ActivePool,
    build_pool,
    rng,
    split_pool,
)
from experiments.active.report import plot_curves, report_markdown
from experiments.active.stats import CURVE_METRICS, curves_of, paired_tests, reach, target
from experiments.config import ExperimentConfig
from experiments.evaluate import (
    BASE_MARKOV,
    BASE_NEAREST,
    BASE_PERSISTENCE,
    METHOD_MACHINE,
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OUTCOME,
    FoldScore,
    baseline_predictions,
    fold_data,
    fold_scores,
    machine_predictions,
)
from experiments.rundir import RunDir
from experiments.summary import ActiveSummary

__all__ = ["RoundMetrics", "RoundRecord", "run_active", "select_batch"]

# Every number of a round record (the curves' keys; extract_seconds is timing, not a result).
CURVE_KEYS = (
    *CURVE_METRICS,
    "one_step_no_mass",
    "forecast_no_mass",
    "outcome_no_mass",
    "markov_one_step_log_likelihood",
    "markov_forecast_log_likelihood",
    "nearest_outcome_accuracy",
    "n_states",
)
_TAGS = {"uncertainty": TAG_TIES, "random": TAG_RANDOM, "stratified": TAG_STRATA}


@dataclasses.dataclass(frozen=True)
class RoundMetrics:
    """A round's machine on the seed's held-out pushes (``experiments.evaluate``'s k-fold modes and
    scorer on one split), with the Markov / persistence / nearest-neighbour baselines beside it.

    ``*_log_likelihood`` is per scored step (floor ``PROB_FLOOR``); ``*_no_mass`` the fraction of
    held-out queries the machine has no observed transition for (before the fallback).
    ``forecast_*`` is open loop ``[active] horizon`` steps ahead from every observed state.
    """

    one_step_accuracy: float
    one_step_log_likelihood: float
    one_step_no_mass: float
    forecast_accuracy: float
    forecast_log_likelihood: float
    forecast_no_mass: float
    outcome_accuracy: float
    outcome_log_likelihood: float
    outcome_no_mass: float
    markov_one_step_accuracy: float
    markov_one_step_log_likelihood: float
    persistence_one_step_accuracy: float
    persistence_one_step_log_likelihood: float
    markov_forecast_accuracy: float
    markov_forecast_log_likelihood: float
    nearest_outcome_accuracy: float
    n_states: int
    iterations: int
    converged: bool
    stop_reason: str
    extract_seconds: float  # wall time of the extraction (the cache keeps the first one)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RoundMetrics:
        return cls(**{k: (math.nan if v is None else v) for k, v in d.items()})


@dataclasses.dataclass(frozen=True)
class RoundRecord:
    """``active/<strategy>/seed-<k>/round-<r>.json``: one round of one (strategy, seed).

    metrics: the machine of this round's training set (RoundMetrics).
    """

    strategy: str
    seed: int
    round: int
    n_pushes: int
    train: list[int]
    held_out: list[int]
    metrics: RoundMetrics
    picks: list[int]
    pick_actions: list[list[int]]
    pick_uncertainty: list[float]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RoundRecord:
        return cls(**{**d, "metrics": RoundMetrics.from_dict(d["metrics"])})


def _train_key(train) -> str:
    return hashlib.sha256(np.asarray(sorted(train), dtype=np.int64).tobytes()).hexdigest()[:20]


def _fit_and_score(
    config: ExperimentConfig,
    pool: ActivePool,
    train: np.ndarray,
    held: np.ndarray,
    rd: RunDir,
    baselines: bool,
) -> tuple[cx.Machine, RoundMetrics]:
    """Extract a machine from the pool pushes ``train``, score it on ``held`` (cached by train set).

    The events come from ``pipeline.fold_data`` (the one place they are built): the ``[events]``
    normaliser is fitted on the training pushes only. The returned machine carries it, so its
    methods take the raw ``pool.starts``; fresh and cached rounds both return it from JSON.
    ``baselines``: also score the Markov / persistence / nearest-neighbour baselines (NaN
    otherwise): ~3 s a round on the loaded 2-core machine, so the loop asks for them in the last
    round only, where the report quotes them.
    """
    name = f"active/cache/{_train_key(train)}{'-b' if baselines else ''}.json"
    if rd.exists(name):
        rec = rd.read_json(name)
        return cx.Machine.from_json(rec["machine"]), RoundMetrics.from_dict(rec["metrics"])
    fd, norm = fold_data(pool.dataset, config, np.sort(train), np.asarray(held, np.int64))
    events = cx.Events.from_sequences(
        list(fd.train.states), list(fd.train.inputs), list(fd.train.outputs)
    )
    t0 = time.perf_counter()
    result = cx.extract(events, config.extract)
    seconds = time.perf_counter() - t0
    scoring = cx.Machine.from_json(result.machine.to_json())  # as its JSON holds it
    h = config.active.horizon
    preds = machine_predictions(
        scoring, fd, horizons=(h,), filter_outputs=config.evaluation.filter_outputs
    )
    if baselines:
        preds += baseline_predictions(fd, horizons=(h,))
    by = {(s.method, s.mode, s.horizon): s for s in fold_scores(preds)}
    missing = FoldScore("", "", None, math.nan, math.nan, math.nan, math.nan, math.nan, 0, 0, 0)

    def get(method, mode, horizon=None):
        key = (method, mode, horizon)
        return by[key] if method == METHOD_MACHINE else by.get(key, missing)

    one, fc, out = (
        get(METHOD_MACHINE, MODE_ONE_STEP),
        get(METHOD_MACHINE, MODE_FORECAST, h),
        get(METHOD_MACHINE, MODE_OUTCOME),
    )
    mk1, ps1, mkf = (
        get(BASE_MARKOV, MODE_ONE_STEP),
        get(BASE_PERSISTENCE, MODE_ONE_STEP),
        get(BASE_MARKOV, MODE_FORECAST, h),
    )
    metrics = RoundMetrics(
        one_step_accuracy=one.accuracy,
        one_step_log_likelihood=one.log_likelihood,
        one_step_no_mass=one.no_mass_fraction,
        forecast_accuracy=fc.accuracy,
        forecast_log_likelihood=fc.log_likelihood,
        forecast_no_mass=fc.no_mass_fraction,
        outcome_accuracy=out.accuracy,
        outcome_log_likelihood=out.log_likelihood,
        outcome_no_mass=out.no_mass_fraction,
        markov_one_step_accuracy=mk1.accuracy,
        markov_one_step_log_likelihood=mk1.log_likelihood,
        persistence_one_step_accuracy=ps1.accuracy,
        persistence_one_step_log_likelihood=ps1.log_likelihood,
        markov_forecast_accuracy=mkf.accuracy,
        markov_forecast_log_likelihood=mkf.log_likelihood,
        nearest_outcome_accuracy=get(BASE_NEAREST, MODE_OUTCOME).accuracy,
        n_states=int(result.machine.n_states),
        iterations=result.iterations,
        converged=bool(result.converged),
        stop_reason=str(result.stop_reason),
        extract_seconds=seconds,
    )
    machine_json = result.machine.with_normalizer(norm).to_json()
    rd.write_json(
        name,
        {
            "train": sorted(int(i) for i in train),
            "metrics": dataclasses.asdict(metrics),
            "machine": machine_json,
        },
    )
    return cx.Machine.from_json(machine_json), metrics


def _uncertainty(machine: cx.Machine, pool: ActivePool, train, cand) -> np.ndarray:
    """``acquire.action_uncertainty`` of the candidates ``cand`` under the round's machine, the
    outcome table counted on the training pushes' final frames (raw units, as the machine takes)."""
    train = np.asarray(train, np.int64)
    finals = np.stack([pool.seqs.states[int(i)][-1] for i in train])
    outcomes = np.asarray(pool.dataset.outcome, np.int64)[train]
    table = outcome_table(machine, finals, outcomes, len(mp.OUTCOMES))
    return action_uncertainty(machine, pool.starts[cand], pool.inputs[cand], table)


def _run_one(
    config: ExperimentConfig,
    pool: ActivePool,
    strategy: str,
    seed: int,
    rd: RunDir,
    bar: tqdm | None,
) -> list[RoundRecord]:
    """All rounds of one (strategy, seed), resuming from the round records on disk."""
    a = config.active
    strata = np.asarray(pool.dataset.actions, np.int64)[:, :2]  # (start position, speed)
    held, init = split_pool(len(pool), config, seed, strata[:, 1] if a.balance_speeds else None)
    d = f"active/{strategy}/seed-{seed}"
    (rd / d).mkdir(parents=True, exist_ok=True)
    records: list[RoundRecord] = []
    train = [int(i) for i in init]
    for r in range(a.rounds + 1):
        name = f"{d}/round-{r}.json"
        if rd.exists(name):
            rec = RoundRecord.from_dict(rd.read_json(name))
            if rec.train != train:
                raise ValueError(f"{rd / name}: stored training set differs from the replayed one")
        else:
            machine, metrics = _fit_and_score(
                config, pool, np.asarray(train), held, rd, baselines=r == a.rounds
            )
            picks: list[int] = []
            pick_u: list[float] = []
            if r < a.rounds:
                cand = np.setdiff1d(np.setdiff1d(np.arange(len(pool)), held), train)
                u = _uncertainty(machine, pool, train, cand) if strategy == "uncertainty" else None
                sel = select_batch(
                    strategy,
                    u,
                    cand,
                    a.batch_size,
                    rng(config.seed, seed, _TAGS[strategy], r),
                    strata=strata[cand],
                    taken=strata[np.asarray(train, np.int64)],
                    balance=a.balance_speeds,
                )
                picks = [int(i) for i in sel]
                if u is not None:
                    pos = {int(c): k for k, c in enumerate(cand)}
                    pick_u = [float(u[pos[i]]) for i in picks]
            rec = RoundRecord(
                strategy=strategy,
                seed=int(seed),
                round=r,
                n_pushes=len(train),
                train=train,
                held_out=[int(i) for i in held],
                metrics=metrics,
                picks=picks,
                pick_actions=[[int(v) for v in pool.dataset.actions[i]] for i in picks],
                pick_uncertainty=pick_u,
            )
            rd.write_json(name, rec.to_dict())
        records.append(rec)
        train = train + [int(i) for i in rec.picks]
        if bar is not None:
            bar.update(1)
    return records


def _extract_seconds(rd: RunDir) -> float:
    """Extraction seconds summed over the distinct training sets (the cache), all processes."""
    paths = sorted((rd / "active" / "cache").glob("*.json"))
    return float(
        sum(rd.read_json(f"active/cache/{p.name}")["metrics"]["extract_seconds"] for p in paths)
    )


def run_active(config: ExperimentConfig, rd: RunDir, *, progress: bool = True) -> ActiveSummary:
    """Run the active-learning experiment of ``config.active`` in the prepared, locked ``rd``
    (package docstring). Writes summary.json, report.md and learning_curves.png."""
    a = config.active
    if a is None:
        raise ValueError("run_active: the config has no [active] table")
    t0 = time.perf_counter()
    pool = build_pool(config, rd, progress=progress)
    speeds = np.asarray(pool.dataset.actions, np.int64)[:, 1] if a.balance_speeds else None
    split_pool(len(pool), config, a.seeds[0], speeds)  # validate sizes before any extraction
    (rd / "active" / "cache").mkdir(parents=True, exist_ok=True)
    bar = (
        tqdm(total=len(a.seeds) * len(a.strategies) * (a.rounds + 1), desc="active rounds")
        if progress
        else None
    )
    records: dict[str, list[list[dict]]] = {s: [] for s in a.strategies}
    try:
        for seed in a.seeds:
            for strategy in a.strategies:
                recs = _run_one(config, pool, strategy, seed, rd, bar)
                records[strategy].append([r.to_dict() for r in recs])
    finally:
        if bar is not None:
            bar.close()
    curves = {k: curves_of(records, k) for k in CURVE_KEYS}
    tests = {
        f"{s} vs {b}": {k: paired_tests(curves[k], s, b) for k in CURVE_METRICS}
        for s, b in (("uncertainty", "random"), ("uncertainty", "stratified"))
        if s in a.strategies and b in a.strategies
    }
    reached = {k: reach(curves[k]) for k in CURVE_METRICS}
    summary = ActiveSummary(
        out_dir=rd.path,
        name=config.name,
        n_pool=len(pool),
        n_held_out=len(records[a.strategies[0]][0][0]["held_out"]),
        initial_pushes=a.initial_pushes,
        batch_size=a.batch_size,
        rounds=a.rounds,
        strategies=tuple(a.strategies),
        seeds=tuple(a.seeds),
        curves=curves,
        comparison=tests,
        verdict=target(curves, tests, reached),
        picks={
            s: {
                str(seed): [rec["picks"] for rec in recs]
                for seed, recs in zip(a.seeds, per, strict=True)
            }
            for s, per in records.items()
        },
        seconds=time.perf_counter() - t0,
        extract_seconds_total=_extract_seconds(rd),
        reach=reached,
    )
    plot_curves(curves, a.horizon, rd, "learning_curves.png", config.report.dpi)
    rd.write_text("report.md", report_markdown(config, pool, summary))
    rd.write_json("summary.json", summary.to_dict())
    return summary
