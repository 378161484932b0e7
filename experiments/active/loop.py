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
from experiments.active.pool import (
    TAG_RANDOM,
    TAG_TIES,
    ActivePool,
    build_pool,
    rng,
    split_pool,
)
from experiments.active.report import plot_curves, report_markdown
from experiments.active.stats import curves_of, paired, verdict
from experiments.config import ExperimentConfig
from experiments.evaluate import evaluate_machine, evaluate_per_input
from experiments.rundir import RunDir
from experiments.summary import ActiveSummary

__all__ = ["TIE_DECIMALS", "RoundMetrics", "RoundRecord", "run_active", "select_batch"]

TIE_DECIMALS = 9  # uncertainties equal to 1e-9 nats count as ties (broken by the seed)
CURVE_KEYS = (
    "accuracy",
    "log_likelihood_per_step",
    "no_mass_fraction",
    "n_states",
    "per_input_accuracy",
)


def select_batch(
    strategy: str,
    uncertainty: np.ndarray | None,
    candidates: np.ndarray,
    batch_size: int,
    gen: np.random.Generator,
) -> np.ndarray:
    """Pick ``batch_size`` of ``candidates`` (int[C] pool indices).

    ``"uncertainty"``: highest ``uncertainty`` (float[C]) first, ties (to ``TIE_DECIMALS``)
    by a random priority drawn from ``gen``; ``"random"``: uniform without replacement.
    Returns int64[batch_size] in pick order.
    """
    candidates = np.asarray(candidates, dtype=np.int64)
    if batch_size > len(candidates):
        raise ValueError(f"active.batch_size={batch_size}: only {len(candidates)} candidates left")
    if strategy == "random":
        return gen.choice(candidates, batch_size, replace=False).astype(np.int64)
    if strategy != "uncertainty":
        raise ValueError(
            f"active.strategies: unknown {strategy!r}; allowed: ('uncertainty', 'random')"
        )
    u = np.round(np.asarray(uncertainty, dtype=np.float64), TIE_DECIMALS)
    if u.shape != candidates.shape:
        raise ValueError(f"uncertainty: expected shape {candidates.shape}, got {u.shape}")
    priority = gen.permutation(len(candidates))
    order = np.lexsort((priority, -u))  # by -u, then the seeded priority
    return candidates[order[:batch_size]]


@dataclasses.dataclass(frozen=True)
class RoundMetrics:
    """A round's machine on the seed's held-out pushes, with the per-input baseline beside it."""

    accuracy: float
    log_likelihood_per_step: float
    no_mass_fraction: float
    per_input_accuracy: float
    per_input_log_likelihood_per_step: float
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
    config: ExperimentConfig, pool: ActivePool, train: np.ndarray, held: np.ndarray, rd: RunDir
) -> tuple[cx.Machine, RoundMetrics]:
    """Extract a machine from the pool pushes ``train``, score it on ``held`` (cached by train set)."""
    name = f"active/cache/{_train_key(train)}.json"
    if rd.exists(name):
        rec = rd.read_json(name)
        return cx.Machine.from_json(rec["machine"]), RoundMetrics.from_dict(rec["metrics"])
    tr, ho = pool.subset(np.sort(train)), pool.subset(held)
    # The pool's states are raw; the [events] normaliser is fitted on this round's training
    # pushes only and stored with the machine (its methods then take the raw pool.starts).
    ev_cfg = config.events
    norm = cx.Normalizer.fit(
        np.concatenate(tr.states), ev_cfg.components, ev_cfg.normalize, ev_cfg.scales
    )
    tr, ho = tr.normalized(norm), ho.normalized(norm)
    events = cx.Events.from_sequences(list(tr.states), list(tr.inputs), list(tr.outputs))
    t0 = time.perf_counter()
    result = cx.extract(events, config.extract)
    seconds = time.perf_counter() - t0
    m = result.machine
    ev = evaluate_machine(m, tr, ho)
    base = evaluate_per_input(tr, ho, m.n_outputs)
    metrics = RoundMetrics(
        accuracy=ev.accuracy,
        log_likelihood_per_step=ev.log_likelihood_per_step,
        no_mass_fraction=ev.no_mass_fraction,
        per_input_accuracy=base.accuracy,
        per_input_log_likelihood_per_step=base.log_likelihood_per_step,
        n_states=int(m.n_states),
        iterations=result.iterations,
        converged=bool(result.converged),
        stop_reason=str(result.stop_reason),
        extract_seconds=seconds,
    )
    rd.write_json(
        name,
        {
            "train": sorted(int(i) for i in train),
            "metrics": dataclasses.asdict(metrics),
            "machine": m.with_normalizer(norm).to_json(),
        },
    )
    return m.with_normalizer(norm), metrics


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
    held, init = split_pool(len(pool), config, seed)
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
            machine, metrics = _fit_and_score(config, pool, np.asarray(train), held, rd)
            picks: list[int] = []
            pick_u: list[float] = []
            if r < a.rounds:
                cand = np.setdiff1d(np.setdiff1d(np.arange(len(pool)), held), train)
                u = None
                if strategy == "uncertainty":
                    u = cx.action_uncertainty_batch(machine, pool.starts[cand], pool.inputs[cand])
                tag = TAG_TIES if strategy == "uncertainty" else TAG_RANDOM
                sel = select_batch(strategy, u, cand, a.batch_size, rng(config.seed, seed, tag, r))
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
    split_pool(len(pool), config, a.seeds[0])  # validate sizes before any extraction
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
    comparison = {
        "accuracy": paired(curves["accuracy"]),
        "log_likelihood_per_step": paired(curves["log_likelihood_per_step"]),
    }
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
        comparison=comparison,
        verdict={
            "accuracy": verdict("accuracy", comparison["accuracy"], ""),
            "log_likelihood_per_step": verdict(
                "log-likelihood per step", comparison["log_likelihood_per_step"], " nats"
            ),
        },
        picks={
            s: {
                str(seed): [rec["picks"] for rec in recs]
                for seed, recs in zip(a.seeds, per, strict=True)
            }
            for s, per in records.items()
        },
        seconds=time.perf_counter() - t0,
        extract_seconds_total=_extract_seconds(rd),
    )
    plot_curves(
        curves["accuracy"],
        curves["log_likelihood_per_step"],
        rd,
        "learning_curves.png",
        config.report.dpi,
    )
    rd.write_text("report.md", report_markdown(config, pool, summary))
    rd.write_json("summary.json", summary.to_dict())
    return summary
