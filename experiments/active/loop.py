"""The active-learning loop: per (strategy, seed) rounds of extract -> score -> pick (resumable)."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import shutil
import time
from typing import Any

import numpy as np
from tqdm.auto import tqdm

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.active.acquire import (
    action_uncertainty,
    committee_of,
    information_gain_batch,
    select_batch,
)
from experiments.active.pool import (
    TAG_COMMITTEE,
    TAG_HELD,
    TAG_RANDOM,
    TAG_STRATA,
    TAG_TIES,
    ActivePool,
    build_pool,
    rng,
    split_pool,
)
from experiments.active.stats import (
    CURVE_METRICS,
    RARE_OUTCOMES,
    REFERENCE,
    curves_of,
    paired_tests,
    reach,
    target,
)
from experiments.cluster import map_units
from experiments.cluster.units import active_seed
from experiments.config import ExperimentConfig
from experiments.evaluate import (
    BASE_MARKOV,
    BASE_NEAREST,
    BASE_PER_SYMBOL,
    METHOD_MACHINE,
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OUTCOME,
    PROB_FLOOR,
    FoldScore,
    fold_data,
    machine_predictions,
    score_fold,
)
from experiments.evaluate.outcome import machine_outcome_readout
from experiments.evaluate.scoring import smoothed
from experiments.report.active import plot_curves, report_markdown
from experiments.rundir import RunDir
from experiments.summary import ActiveSummary

__all__ = [
    "RARE_OUTCOMES",
    "RoundMetrics",
    "RoundRecord",
    "rare_outcome_log_likelihood",
    "run_active",
    "run_seed",
    "summarise",
]

# Every number of a round record (the curves' keys; extract_seconds is timing, not a result).
CURVE_KEYS = (
    *CURVE_METRICS,
    "one_step_log_likelihood_raw",
    "one_step_zero_probability",
    "one_step_no_mass",
    "forecast_log_likelihood_raw",
    "outcome_log_likelihood_raw",
    "markov_one_step_log_likelihood",
    "per_symbol_one_step_log_likelihood",
    "markov_forecast_log_likelihood",
    "nearest_outcome_accuracy",
    "n_states",
)
_TAGS = {
    "information_gain": TAG_TIES,
    "uncertainty": TAG_TIES,
    "random": TAG_RANDOM,
    "stratified": TAG_STRATA,
    "farthest": TAG_TIES,
}


@dataclasses.dataclass(frozen=True)
class RoundMetrics:
    """A round's machine on the seed's held-out pushes, every number from the evaluation's one
    scorer (``experiments.evaluate.score_fold`` with the ``[evaluation]`` back-off and smoothing).

    ``*_log_likelihood`` is the smoothed log-likelihood per scored step (λ chosen on the round's
    inner split), ``*_raw`` the unsmoothed one (floor ``PROB_FLOOR``); ``one_step_zero_probability``
    the share of held-out steps whose true output got probability 0 before the floor;
    ``*_no_mass`` the share without mass after the back-off. ``forecast_*`` is open loop
    ``[active] horizon`` steps ahead from every observed state. ``rare_outcome_log_likelihood``:
    the smoothed outcome log-likelihood over the held-out pushes of the :data:`RARE_OUTCOMES`
    classes (NaN without one). Markov / per-symbol / nearest neighbour: baselines of the scorer.
    """

    one_step_accuracy: float
    one_step_log_likelihood: float
    one_step_log_likelihood_raw: float
    one_step_zero_probability: float
    one_step_no_mass: float
    forecast_accuracy: float
    forecast_log_likelihood: float
    forecast_log_likelihood_raw: float
    outcome_accuracy: float
    outcome_log_likelihood: float
    outcome_log_likelihood_raw: float
    rare_outcome_log_likelihood: float
    n_rare_outcomes: int
    markov_one_step_log_likelihood: float
    per_symbol_one_step_log_likelihood: float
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

    held_out: the seed's held-out pushes (never candidates); scored: those the metrics are
    measured on (``[active] score_pushes``); metrics: the machine of this round's training set
    (RoundMetrics); pick_score: each pick's
    information gain / uncertainty / distance when the strategy has one (else empty).
    """

    strategy: str
    seed: int
    round: int
    n_pushes: int
    train: list[int]
    held_out: list[int]
    scored: list[int]
    metrics: RoundMetrics
    picks: list[int]
    pick_actions: list[list[int]]
    pick_score: list[float]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RoundRecord:
        return cls(**{**d, "metrics": RoundMetrics.from_dict(d["metrics"])})


def _train_key(train, scored) -> str:
    """The cache key of a round: its training and its scored pushes."""
    h = hashlib.sha256(np.asarray(sorted(train), dtype=np.int64).tobytes())
    h.update(np.asarray(sorted(scored), dtype=np.int64).tobytes())
    return h.hexdigest()[:20]


def rare_outcome_log_likelihood(pred, weight: float, rare: np.ndarray) -> tuple[float, int]:
    """(mean ln max(p_λ(o), PROB_FLOOR) over the pushes whose true outcome is in ``rare``
    int[K], their number): ``pred`` the outcome Prediction, ``weight`` its λ (NaN -> 0, the
    fallback at the pushes without mass only)."""
    lam = weight if math.isfinite(weight) else 0.0
    p = smoothed(pred, lam)[:, 0, :]  # [B, C]
    o = pred.targets[:, 0]
    sel = np.flatnonzero(np.isin(o, rare))
    if not len(sel):
        return math.nan, 0
    return float(np.mean(np.log(np.maximum(p[sel, o[sel]], PROB_FLOOR)))), len(sel)


def _zero_share(pred) -> float:
    """Share of scored steps whose true label has probability 0 (before the floor)."""
    p = smoothed(pred, 0.0)
    valid = pred.targets >= 0
    b, t = np.nonzero(valid)
    return float(np.mean(p[b, t, pred.targets[b, t]] <= 0.0)) if len(b) else math.nan


def _fit_and_score(
    config: ExperimentConfig,
    pool: ActivePool,
    train: np.ndarray,
    held: np.ndarray,
    rd: RunDir,
) -> tuple[cx.Machine, RoundMetrics]:
    """Extract a machine from the pool pushes ``train``, score it on ``held`` through
    ``score_fold`` (cached by both sets; its inner extraction's checkpoints are removed after).

    The events come from ``evaluate.fold_data`` (the one place they are built): the ``[events]``
    normaliser is fitted on the training pushes only. The returned machine carries it, so its
    methods take the raw ``pool.starts``; fresh and cached rounds both return it from JSON.
    """
    key = _train_key(train, held)
    name = f"active/cache/{key}.json"
    if rd.exists(name):
        rec = rd.read_json(name)
        return cx.Machine.from_json(rec["machine"]), RoundMetrics.from_dict(rec["metrics"])
    ev, h = config.evaluation, config.active.horizon
    fd, norm = fold_data(
        pool.dataset, config, np.sort(train), np.asarray(held, np.int64), config.active.split
    )
    events = cx.Events.from_sequences(
        list(fd.train.states), list(fd.train.inputs), list(fd.train.outputs)
    )
    t0 = time.perf_counter()
    result = cx.extract(events, config.extract)
    seconds = time.perf_counter() - t0
    scoring = cx.Machine.from_json(result.machine.to_json())  # as its JSON holds it
    # no forecast to the end: the curves use one horizon, and the rows to the end cost most
    scores = score_fold(config, rd, f"active/cache/{key}", scoring, fd, to_end=False)
    shutil.rmtree(rd / "active" / "cache" / key, ignore_errors=True)
    by = {s.key: s for s in scores}
    missing = FoldScore("", "", None, *([math.nan] * 5), 0, 0, 0)

    def get(method, mode, horizon=None):
        return by.get((method, mode, horizon), missing)

    one, fc, out = (
        get(METHOD_MACHINE, MODE_ONE_STEP),
        get(METHOD_MACHINE, MODE_FORECAST, h),
        get(METHOD_MACHINE, MODE_OUTCOME),
    )
    p_one, p_out = machine_predictions(
        scoring,
        fd,
        horizons=(),
        filter_outputs=ev.filter_outputs,
        backoff=ev.backoff,
        modes=(MODE_ONE_STEP, MODE_OUTCOME),
        outcome=ev.outcome,
    )
    rare = np.asarray([mp.OUTCOMES.index(o) for o in RARE_OUTCOMES], np.int64)
    rare_ll, n_rare = rare_outcome_log_likelihood(p_out, out.smoothing_weight, rare)
    metrics = RoundMetrics(
        one_step_accuracy=one.accuracy,
        one_step_log_likelihood=one.log_likelihood_smoothed,
        one_step_log_likelihood_raw=one.log_likelihood,
        one_step_zero_probability=_zero_share(p_one),
        one_step_no_mass=one.no_mass_fraction,
        forecast_accuracy=fc.accuracy,
        forecast_log_likelihood=fc.log_likelihood_smoothed,
        forecast_log_likelihood_raw=fc.log_likelihood,
        outcome_accuracy=out.accuracy,
        outcome_log_likelihood=out.log_likelihood_smoothed,
        outcome_log_likelihood_raw=out.log_likelihood,
        rare_outcome_log_likelihood=rare_ll,
        n_rare_outcomes=n_rare,
        markov_one_step_log_likelihood=get(BASE_MARKOV, MODE_ONE_STEP).log_likelihood_smoothed,
        per_symbol_one_step_log_likelihood=get(
            BASE_PER_SYMBOL, MODE_ONE_STEP
        ).log_likelihood_smoothed,
        markov_forecast_log_likelihood=get(BASE_MARKOV, MODE_FORECAST, h).log_likelihood_smoothed,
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


def _pick(
    config: ExperimentConfig,
    pool: ActivePool,
    strategy: str,
    seed: int,
    r: int,
    machine: cx.Machine,
    train: list[int],
    held: np.ndarray,
) -> tuple[list[int], list[float]]:
    """One batch of ``strategy`` (acquire) from the candidates left: (picks, their scores)."""
    a = config.active
    strata = np.asarray(pool.dataset.actions, np.int64)[:, :2]  # (start position, speed)
    tr = np.asarray(train, np.int64)
    cand = np.setdiff1d(np.setdiff1d(np.arange(len(pool)), held), tr)
    gen = rng(config.seed, seed, _TAGS[strategy], r)
    outcomes = np.asarray(pool.dataset.outcome, np.int64)
    if strategy == "information_gain":
        com = committee_of(
            machine,
            pool.subset(tr),
            pool.starts[cand],
            pool.inputs[cand],
            outcomes[tr],
            len(mp.OUTCOMES),
            len(mp.LABELS),
            members=a.committee,
            alpha0=a.prior_strength,
            gen=rng(config.seed, seed, TAG_COMMITTEE, r),
        )
        sel, gain = information_gain_batch(
            com,
            cand,
            a.batch_size,
            gen,
            strata=strata[cand],
            taken=strata[tr],
            balance=a.balance_speeds,
        )
        return [int(i) for i in sel], [float(g) for g in gain]
    u = None
    if strategy == "uncertainty":
        finals = np.stack([pool.seqs.states[int(i)][-1] for i in tr])
        p_o, sets = machine_outcome_readout(
            machine,
            finals,
            [pool.seqs.outputs[int(i)] for i in tr],
            outcomes[tr],
            len(mp.OUTCOMES),
            config.evaluation.outcome,
        )
        u = action_uncertainty(machine, pool.starts[cand], pool.inputs[cand], p_o, sets)
    feats = np.asarray(pool.dataset.motor_features, np.float64)
    sel = select_batch(
        strategy,
        u,
        cand,
        a.batch_size,
        gen,
        strata=strata[cand],
        taken=strata[tr],
        balance=a.balance_speeds,
        features=feats[cand],
        taken_features=feats[tr],
    )
    score: list[float] = []
    if u is not None:
        pos = {int(c): k for k, c in enumerate(cand)}
        score = [float(u[pos[int(i)]]) for i in sel]
    return [int(i) for i in sel], score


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
    held, init = split_pool(
        pool.dataset.actions, config, seed, strata[:, 1] if a.balance_speeds else None
    )
    scored = held
    if 0 < a.score_pushes < len(held):
        scored = np.sort(rng(config.seed, seed, TAG_HELD, 1).choice(held, a.score_pushes, False))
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
            machine, metrics = _fit_and_score(config, pool, np.asarray(train), scored, rd)
            picks: list[int] = []
            score: list[float] = []
            if r < a.rounds:
                picks, score = _pick(config, pool, strategy, seed, r, machine, train, held)
            rec = RoundRecord(
                strategy=strategy,
                seed=int(seed),
                round=r,
                n_pushes=len(train),
                train=train,
                held_out=[int(i) for i in held],
                scored=[int(i) for i in scored],
                metrics=metrics,
                picks=picks,
                pick_actions=[[int(v) for v in pool.dataset.actions[i]] for i in picks],
                pick_score=score,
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


def run_seed(
    config: ExperimentConfig, rd: RunDir, pool: ActivePool, seed: int, bar: tqdm | None = None
) -> dict[str, list[dict]]:
    """Every strategy of one seed, resuming from its round records: {strategy: [round dicts]}
    (the active loop's unit: ``experiments.cluster.units.active_seed``)."""
    return {
        s: [r.to_dict() for r in _run_one(config, pool, s, seed, rd, bar)]
        for s in config.active.strategies
    }


def run_active(
    config: ExperimentConfig, rd: RunDir, *, progress: bool = True, executor: Any = None
) -> ActiveSummary:
    """Run the active-learning experiment of ``config.active`` in the prepared, locked ``rd``
    (package docstring). Writes summary.json, report.md and learning_curves.png.

    executor: None (every seed in this process, a progress bar over the rounds) or a
    ``distributed.Client``: each seed one task (``experiments.cluster``), the bar over the seeds.
    """
    a = config.active
    if a is None:
        raise ValueError("run_active: the config has no [active] table")
    t0 = time.perf_counter()
    pool = build_pool(config, rd, progress=progress)
    speeds = np.asarray(pool.dataset.actions, np.int64)[:, 1] if a.balance_speeds else None
    if a.horizon not in config.evaluation.horizons:
        raise ValueError(
            f"active.horizon={a.horizon}: must be one of evaluation.horizons "
            f"{list(config.evaluation.horizons)} (the scorer's forecast rows)"
        )
    split_pool(pool.dataset.actions, config, a.seeds[0], speeds)  # sizes, before any extraction
    (rd / "active" / "cache").mkdir(parents=True, exist_ok=True)
    bar = (
        tqdm(total=len(a.seeds) * len(a.strategies) * (a.rounds + 1), desc="active rounds")
        if progress and executor is None
        else None
    )
    try:
        per_seed = map_units(
            active_seed,
            config,
            rd.path,
            a.seeds,
            executor=executor,
            desc="active seeds",
            pool=pool,
            bar=bar,
        )
    finally:
        if bar is not None:
            bar.close()
    records = {s: [seed_records[s] for seed_records in per_seed] for s in a.strategies}
    return summarise(config, pool, records, rd, time.perf_counter() - t0, _extract_seconds(rd))


def summarise(
    config: ExperimentConfig,
    pool: ActivePool,
    records: dict[str, list[list[dict]]],
    rd: RunDir,
    seconds: float,
    extract_seconds: float,
) -> ActiveSummary:
    """Curves, corrected tests, figures, report.md and summary.json of the round records
    ``records`` {strategy: [per seed of ``config.active.seeds``: [round record dicts]]}, written
    into the locked ``rd``."""
    a = config.active
    curves = {k: curves_of(records, k) for k in CURVE_KEYS}
    others = [s for s in a.strategies if s != REFERENCE]
    tests = (
        {k: paired_tests(curves[k], others, REFERENCE) for k in CURVE_METRICS}
        if REFERENCE in a.strategies and others
        else {}
    )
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
        seconds=seconds,
        extract_seconds_total=extract_seconds,
        reach=reached,
        files=("summary.json", "report.md", "learning_curves.png", "curves/", "active/"),
    )
    plot_curves(curves, tests, a.horizon, rd, "learning_curves.png", config.report.dpi)
    rd.write_text("report.md", report_markdown(config, summary, pool.dataset))
    rd.write_json("summary.json", summary.to_dict())
    return summary
