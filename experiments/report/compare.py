"""The comparison table: CrySSMEx beside its peers (IOAlergia, the recurrent network)
and the baselines, per mode, on the same folds (``evaluation.json``'s records).

One table, :func:`compare_markdown`, used by the report (``report.md``'s "Peers" section) and,
through :func:`compare_run`, by ``python -m experiments compare RUN_DIR``. The rows' method of a peer is its registry key; the
table shows its label (``experiments.peers.PEERS``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from experiments.config import CompareConfig
from experiments.evaluate import (
    BASE_NEAREST,
    LOOKUPS,
    METHOD_MACHINE,
    MODE_NEXT_STATE,
    MODE_TRAINING,
    PAIRED_TEST,
    EvalRecord,
    aggregate,
    paired_p,
    rescore_peers,
)
from experiments.peers import ENCODINGS, PEERS
from experiments.rundir import RunDir, RunDirError

__all__ = ["PEER_METHODS", "compare_markdown", "compare_run", "has_peers", "size_note", "size_text"]

PEER_METHODS = tuple(PEERS)  # the peers' rows' method: their registry keys
_ALPHA = 0.05  # the verdict's significance level (two-sided paired test over the folds)


def has_peers(records: Sequence[EvalRecord]) -> bool:
    """Whether the records hold a peer's rows (a run with [compare])."""
    return any(r.method in PEER_METHODS for r in records)


def _pm(mean: float, sd: float, digits: int = 3) -> str:
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" if not math.isfinite(sd) else f"{mean:.{digits}f} ± {sd:.{digits}f}"


# Methods that keep the training pushes themselves: no machine, no size.
_NO_SIZE = (*LOOKUPS, BASE_NEAREST)


# What the size cells (:func:`size_text`) count, per method.
def size_note(records: Sequence[EvalRecord]) -> str:
    """What the size cells (:func:`size_text`) of ``records`` count, for the methods present."""
    methods = {r.method for r in records}
    machines = (
        "CrySSMEx's and IOAlergia's machines" if "ioalergia" in methods else "CrySSMEx's machine"
    )
    networks = any("n_parameters" in r.details for r in records)
    return (
        f"*Size*: the states of {machines} and of a baseline's machine over its targets "
        "(majority and per-symbol: one; persistence and Markov, whose state is the previous "
        "target: the number of targets plus one)"
        + (", the parameters and hidden units of a recurrent network" if networks else "")
        + "; fold means. – for the lookups and the nearest neighbour, which keep the training "
        "pushes and have no size."
    )


def size_text(r: EvalRecord) -> str:
    """A record's size cell (:func:`size_note`): "n params (h units)" for a network, "n states"
    for a machine, "–" for a method without a size."""
    if r.method in _NO_SIZE or not math.isfinite(r.n_states.mean):
        return "–"
    if "n_parameters" in r.details:
        return f"{r.details['n_parameters']:,.0f} params ({r.n_states.mean:.0f} units)"
    return f"{r.n_states.mean:.1f} states"


def _seconds(r: EvalRecord, timings: Mapping[str, float]) -> str:
    if r.method == METHOD_MACHINE and "extract" in timings:
        return f"{timings['extract']:.1f} (all pushes)"
    if "train_seconds" in r.details:
        return f"{r.details['train_seconds']:.1f}"
    if "learn_seconds" in r.details:
        return f"{r.details['learn_seconds']:.2f} (+ {r.details['selection_seconds']:.1f} sweep)"
    return "–"


def _setting(r: EvalRecord) -> str:
    """IOAlergia's chosen setting (fold means of the details: one value when every fold agrees)."""
    if r.method != PEERS["ioalergia"].key or "encoding" not in r.details:
        return ""
    e = r.details["encoding"]
    enc = ENCODINGS[round(e)] if abs(e - round(e)) < 1e-9 else "mixed"
    return f"{enc}, eps {r.details['eps']:.3g}"


def _versus(r: EvalRecord, ref: EvalRecord | None, metric: str) -> tuple[str, float]:
    """(verdict, p) of CrySSMEx against row r in ``metric``, paired over the folds."""
    if ref is None or r.method == METHOD_MACHINE:
        return "", math.nan
    a, b = getattr(ref, metric), getattr(r, metric)
    p = paired_p(a.folds, b.folds)
    if not math.isfinite(p):
        return "–", p
    diff = a.mean - b.mean
    if p >= _ALPHA or diff == 0:
        return "tie", p
    return ("**wins**" if diff > 0 else "loses"), p


def _p(p: float) -> str:
    return "" if not math.isfinite(p) else (f"{p:.3f}" if p >= 1e-3 else f"{p:.1e}")


def compare_markdown(
    records: Sequence[EvalRecord], *, timings: Mapping[str, float] | None = None
) -> str:
    """Markdown: one table, per mode (and per results table, when there are several: the mode
    is then prefixed with its split) every method with accuracy, log-likelihood per step,
    no-mass fraction (mean ± sd over folds), size (:func:`size_text`), learning time, and
    CrySSMEx's paired test against it (:data:`experiments.evaluate.PAIRED_TEST`): "wins" /
    "loses" at p < 0.05, else "tie". Then one line per mode saying where CrySSMEx wins and loses.
    Next state and training are left out (no peer has them)."""
    timings = dict(timings or {})
    by_mode: dict[tuple[str, str, int | None], list[EvalRecord]] = {}
    for r in records:
        if r.mode in (MODE_NEXT_STATE, MODE_TRAINING):
            continue
        by_mode.setdefault((r.split, r.mode, r.horizon), []).append(r)
    several = len({split for split, _, _ in by_mode}) > 1  # the mode names its results table
    lines = [
        "CrySSMEx against the peers a user would pick instead and the baselines, on the same "
        f"folds, same fallback, same scorer; mean ± sd over the folds. *Smoothed*: the "
        "log-likelihood of (1 − λ) p + λ p_fallback, λ chosen per method and mode on an inner "
        "split of each fold's training pushes (experiments.evaluate). *vs CrySSMEx*: "
        f"{PAIRED_TEST} of CrySSMEx against the row (accuracy / log-likelihood per step): "
        f"**wins** / loses at p < {_ALPHA}, else tie. IOAlergia never sees the poses (symbols "
        "only: *setting* is its encoding and eps, chosen per mode on an inner split of each fold's "
        'training pushes; fold means, "mixed" when the folds chose differently); its one step is its filtered belief (it has no '
        "observed state to reset to). The recurrent network reads the same normalised state "
        "vector, the motor features and its previous label; forecast, open loop and outcome feed "
        "its own predictions back. Learning time: seconds per fold (CrySSMEx: the extraction "
        "from all pushes, timings.json). " + size_note(records),
        "",
        "| mode | method | setting | accuracy | log-lik./step | smoothed log-lik. | no-mass "
        "| size | learning s | vs CrySSMEx acc. (p) | vs CrySSMEx log-lik. (p) "
        "| vs CrySSMEx smoothed (p) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    verdicts: list[str] = []
    for group in by_mode.values():
        ref = next((r for r in group if r.method == METHOD_MACHINE), None)
        label = f"{group[0].split}: {group[0].label}" if several else group[0].label
        wins, losses = [], []
        for r in group:
            va, pa = _versus(r, ref, "accuracy")
            vl, pl = _versus(r, ref, "log_likelihood")
            vs, ps = _versus(r, ref, "log_likelihood_smoothed")
            name = f"**{r.method}**" if r.method == METHOD_MACHINE else PEERS.label(r.method)
            lines.append(
                f"| {label} | {name} | {_setting(r)} | {_pm(r.accuracy.mean, r.accuracy.sd)} "
                f"| {_pm(r.log_likelihood.mean, r.log_likelihood.sd, 2)} "
                f"| {_pm(r.log_likelihood_smoothed.mean, r.log_likelihood_smoothed.sd, 2)} "
                f"| {_pm(r.no_mass_fraction.mean, math.nan)} | {size_text(r)} "
                f"| {_seconds(r, timings)} "
                f"| {va} {f'({_p(pa)})' if _p(pa) else ''} | {vl} {f'({_p(pl)})' if _p(pl) else ''} "
                f"| {vs} {f'({_p(ps)})' if _p(ps) else ''} |"
            )
            if va == "**wins**":
                wins.append(PEERS.label(r.method))
            elif va == "loses":
                losses.append(PEERS.label(r.method))
        if ref is None:  # no CrySSMEx row in this mode (a run directory without fold scores)
            continue
        said = [f"better than {', '.join(wins)}"] if wins else []
        said += [f"worse than {', '.join(losses)}"] if losses else []
        verdicts.append(
            f"- {label}: accuracy {'; '.join(said)} (p < {_ALPHA}; the rest ties)."
            if said
            else f"- {label}: no significant win or loss in accuracy (p < {_ALPHA})."
        )
    return "\n".join([*lines, "", "Where CrySSMEx wins and loses (accuracy):", "", *verdicts])


def compare_run(
    run_dir: str | Path, *, eps: Sequence[float] | None = None, recurrent: bool = False
) -> str:
    """The peers' table of a finished run: from its evaluation.json when the run had [compare]
    (and neither `eps` nor `recurrent` asks for other peers), else the peers computed now on the
    run's folds beside the fold scores the run stored (``evaluate.rescore_peers``; IOAlergia
    always, with the `eps` values to sweep if given, the recurrent peer if `recurrent`).
    Common-mass columns of peers computed here are over the peers and the baselines. Writes
    nothing; raises RunDirError for a run without folds."""
    from experiments.stages import load_run  # lazy: the stages' report imports this module

    run = load_run(run_dir)
    path = Path(run_dir) / "timings.json"
    timings = dict(json.loads(path.read_text())) if path.is_file() else {}
    if has_peers(run.rows) and eps is None and not recurrent:
        return compare_markdown(run.rows, timings=timings)
    if not run.events.folds:
        raise RunDirError("the run has no folds ([evaluation] folds = 0)")
    base = run.config.compare or CompareConfig()
    cfg = dataclasses.replace(
        base,
        aalpy=True,
        eps=base.eps if eps is None else tuple(eps),
        recurrent=base.recurrent or recurrent,
    )
    config = dataclasses.replace(run.config, compare=cfg)
    per_fold = rescore_peers(config, RunDir(run_dir), run.dataset, run.events.folds)
    return compare_markdown(aggregate(per_fold), timings=timings)
