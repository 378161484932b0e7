"""Evaluation: one scorer, one probability floor, the k-fold table of every method.

The **k-fold table** of every experiment (issue 9; from ``kfold_split`` on): modes one step /
next state / filtered / forecast / open loop / outcome / training, the baselines majority,
per-symbol, persistence, Markov and nearest neighbour, one fallback, common-mass scores and a
paired test over folds -> one ``EvalRecord`` per (method, mode, horizon) in ``evaluation.json``.
Readers (report, sweep, active loop, peers) find a record by its keys with :func:`find_record`,
never by a display label; the rules of every mode are in the comment above ``MODE_ONE_STEP``.

Every prediction except the nearest-neighbour outcome baseline is a :func:`cryssmex_jax.forward`
pass (the one forward kernel) over a sparse transition table -- the machine's, a baseline's
label machine, or the AALpy IOAlergia model's (``experiments.peers``) -- scored by :func:`score`.

The scoring rule (:func:`score`), per step:

* **no mass**: the machine has no observed transition for the current belief and input
  (substochastic rows, cryssmex.md §2) -- also every step at or after an input symbol the machine
  has never seen. Such a step counts as a wrong prediction and its probability of the true
  output is the floor :data:`PROB_FLOOR`.
* **accuracy**: the prediction is the most probable output (ties -> the lowest label index);
  correct when it equals the true output. ``accuracy_with_mass`` is the same over the steps
  with mass only.
* **log-likelihood per step** (raw): mean over all held-out steps of ln max(p(true y),
  PROB_FLOOR), with p the step's output distribution normalised over its mass (a true output of
  probability 0 under a distribution that has mass is floored the same way).
* **smoothed log-likelihood** (:func:`fold_scores`, ``log_likelihood_smoothed``): the same mean
  of the back-off mixture p_λ = (1 − λ) p + λ p_fallback at the steps with mass (p_fallback = the
  per-symbol / majority distribution the no-mass steps get, module rules below), p_fallback
  where there is none. One rule for every method (machine, baselines, peers): a method's
  maximum-likelihood counts give an unseen transition probability 0, and the floor then
  dominates the mean (ln 1e-6 = −13.8 nats); the mixture is the standard back-off
  (Jelinek–Mercer interpolation) of that estimate towards the fallback. The mixture form was
  chosen over the count-aware Dirichlet form (n p + α p_fb) / (n + α) because the recurrent
  peer and the forecasts (beliefs propagated over several steps) have no per-step count n.
  λ is chosen per (method, mode, horizon) by :func:`smoothing_weight` on the method's
  prediction of an inner split of the fold's TRAINING pushes (:func:`selection_split`: the
  method refitted on the fit part, scored on the selection part; ``Prediction.inner``), never on
  the test pushes. Accuracy is always that of the unsmoothed distribution: mixing can move the
  argmax (p = (.6, .4), p_fallback = (0, 1), λ = .3 -> (.42, .58)), and the accuracy column
  stays what the method itself predicts.

``unseen_input_fraction`` (the open-loop record's details): the fraction of test steps whose
input symbol never occurs in the training pushes -- steps every symbol-keyed method must guess.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Collection, Sequence
from typing import Any

import numpy as np

import cryssmex_jax as cx
from experiments.events import Sequences

__all__ = [
    "BACKOFFS",
    "BASELINES",
    "BASE_MAJORITY",
    "BASE_MARKOV",
    "BASE_NEAREST",
    "BASE_PERSISTENCE",
    "BASE_PER_SYMBOL",
    "METHOD_AALPY",
    "METHOD_MACHINE",
    "MODES",
    "MODE_FILTERED",
    "MODE_FORECAST",
    "MODE_NEXT_STATE",
    "MODE_ONE_STEP",
    "MODE_OPEN_LOOP",
    "MODE_OUTCOME",
    "MODE_TRAINING",
    "PAIRED_TEST",
    "PROB_FLOOR",
    "EvalRecord",
    "FoldData",
    "FoldScore",
    "Prediction",
    "Scores",
    "Stat",
    "aggregate",
    "attach_inner",
    "baseline_predictions",
    "find_record",
    "fold_scores",
    "inner_fold",
    "kfold_split",
    "machine_predictions",
    "machine_table",
    "next_state_baselines",
    "no_mass_causes",
    "paired_p",
    "score",
    "selection_split",
    "smoothed",
    "smoothing_weight",
    "state_backoff",
]

# Probability floor of the log-likelihood: a step without mass scores ln 1e-6 = -13.8 nats, about
# ten times the worst per-step loss of a real prediction on the paper run (min p ~ 1e-2 -> -4.6),
# so a missing prediction is clearly worse than any made one but does not swamp the mean.
PROB_FLOOR = 1e-6

# Method names of the table rows (the display labels; code keys rows on these constants).
METHOD_MACHINE = "CrySSMEx"
METHOD_AALPY = "AALpy IOAlergia"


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


def _normalised(out_p: np.ndarray) -> np.ndarray:
    """Rows with mass scaled to sum exactly 1 (forward's rows do up to rounding)."""
    mass = out_p.sum(axis=2, keepdims=True)  # [B, T, 1]
    return np.divide(out_p, mass, out=np.zeros_like(out_p), where=mass > 0)


def _output_distribution(outputs: np.ndarray, n_outputs: int) -> np.ndarray:
    counts = np.bincount(outputs, minlength=n_outputs).astype(np.float64)[:n_outputs]
    return counts / max(counts.sum(), 1.0)


# =========================================================================== k-fold evaluation
#
# The evaluation of issue 9 (cryssmex.md §5): every method of every mode is a distribution over
# the next target per step ([B, T, L], all zero = no mass), produced by one cx.forward pass
# (the nearest-neighbour outcome baseline excepted: it is not a machine), filled by the ONE
# fallback and scored by the ONE scorer (:func:`score`). Modes:
#
# * ``one_step``: at step t+1 the belief is reset to the observed state Λ(s_t)
#   (``observed_states``); target y_{t+1}. Baselines whose state is an output (persistence,
#   Markov) are reset to the observed y_t; y_0 = the "at rest" label 0.0 (the polyflap rests
#   before every push), so persistence predicts "no motion" for the first step.
# * ``next_state``: the same pass's belief over q' against Λ(s_{t+1}); baselines over the
#   quantized states (majority, per-symbol p(q' | x), persistence q' = Λ(s_t)).
# * ``filtered``: a belief carried through the push. Before step t+1 the machine's predicted
#   belief π (forward from the last belief, conditioned on y_t when ``filter_outputs``) is
#   updated with the observed pose: b ∝ π · 1[q = Λ(s_t)]. With the hard quantizer this is the
#   point mass on Λ(s_t) whenever π(Λ(s_t)) > 0; where π gives Λ(s_t) no mass the observation
#   is kept out and b = π (the ε -> 0 limit of an ε-noisy quantizer, b ∝ π · ((1-ε)1[q = Λ(s_t)]
#   + ε/|Q|)); an empty π (no mass at all) restarts at the point mass on Λ(s_t). So filtered
#   differs from one_step exactly where the machine's own dynamics exclude the observed state
#   (``prior_kept_fraction`` in the fold details). Output-state baselines see the observed
#   outputs as in one_step; AALpy's belief is conditioned on the observed outputs.
# * ``forecast`` (horizon h): from the observed state at every step k of a push (Λ(s_k) for
#   the machine, y_k for the output-state baselines), open loop over the inputs x_{k+1..};
#   target y_{k+h}, over every k with k + h <= T_i. Horizon ``None`` = to the end of the push:
#   every (k, k + j) pair, j = 1..T_i - k, pooled.
# * ``open_loop``: the forecast from k = 0 to the end (the pre-issue-9 "CrySSMEx" row).
# * ``outcome``: one target per push, its outcome class (mp.OUTCOMES). The machine runs open
#   loop from Λ(s_0) with the push's symbols; its belief over the final state is mapped through
#   a per-final-state outcome table p(o | Λ(s_T)) counted on the training pushes. Chosen over
#   mapping the forecast labels by the dataset's rule because that rule reads θ and the
#   displacement (mp's outcome_classes), which the thresholded rate labels do not determine.
#   Baselines: majority, per-symbol = p(o | the push's whole input sequence), and the nearest
#   training push in the action parameters (the dataset's z-scored motor features: start x, y,
#   z, speed, angle; ties averaged).
# * ``training``: the machine open loop on its own training pushes (a lookup table scores 1).
#
# Back-off (``[evaluation] backoff``, every state-based method alike: the machine, the label
# machines of the baselines, IOAlergia; :func:`state_backoff`): before any pass, a method's
# table gets rows for every (state, symbol) pair it never saw, from the state's own rows over
# all inputs ("state": p(y, q' | q)), optionally weighted by the symbol's p(y | x) / p(y)
# ("product", the default: the naive-Bayes combination of the two shorter contexts, measured in
# ``EvaluationConfig``). The one-step record's details keep why the machine's raw table had no
# row (``unseen_symbol`` / ``unseen_state`` / ``unseen_pair``: fractions of the queries), so the
# gap stays visible when the back-off fills it.
#
# Fallback (every method, every mode): a step without mass gets the per-symbol distribution of
# its target step's input symbol counted on the training pushes, else (symbol never seen) the
# training majority; for outcomes the per-sequence then the majority outcome distribution. The
# no-mass fraction is measured before the fallback (after the back-off). Each method is also scored on the steps
# where every method of its mode has mass (``*_common``).
#
# Smoothing (every method, every mode; module docstring): the same fallback distribution is
# mixed in with the weight λ at the steps with mass; λ comes from the method's prediction of the
# inner split (``Prediction.inner``: the machine extracted again from the fit part of the
# training pushes, the baselines counted on it, IOAlergia's chosen setting, the network fitted
# on it), so no test label chooses it. The raw and the smoothed log-likelihood are both kept.

MODE_ONE_STEP = "one_step"
MODE_NEXT_STATE = "next_state"
MODE_FILTERED = "filtered"
MODE_FORECAST = "forecast"
MODE_OPEN_LOOP = "open_loop"
MODE_OUTCOME = "outcome"
MODE_TRAINING = "training"
MODES = (
    MODE_ONE_STEP,
    MODE_NEXT_STATE,
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    MODE_TRAINING,
)

BASE_MAJORITY = "majority"
BASE_PER_SYMBOL = "per-symbol"
BASE_PERSISTENCE = "persistence"
BASE_MARKOV = "Markov"
BASE_NEAREST = "nearest neighbour"
BASELINES = (BASE_MAJORITY, BASE_PER_SYMBOL, BASE_PERSISTENCE, BASE_MARKOV, BASE_NEAREST)
PAIRED_TEST = "scipy.stats.ttest_rel (paired over folds, two-sided)"

# Elements of one forward pass's state-probability block: forecasts run B·T rows of T steps;
# chunking the rows keeps forward's [rows, T, Q] float64 block near 80 MB.
_FORWARD_BLOCK = 10_000_000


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
_NO_STAT = Stat(math.nan, math.nan, ())  # a metric an older evaluation.json does not hold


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


def kfold_split(n: int, folds: int, seed: int) -> tuple[np.ndarray, ...]:
    """Seeded k-fold partition of pushes 0..n-1: the held-out pushes of each fold, sorted.

    A permutation by ``numpy.random.default_rng(seed)`` cut into ``folds`` parts of sizes
    differing by at most one (``numpy.array_split``); every push is held out exactly once.
    """
    if folds < 2 or folds > n:
        raise ValueError(f"kfold_split: need 2 <= folds <= n pushes, got folds={folds}, n={n}")
    perm = np.random.default_rng(seed).permutation(n)
    return tuple(np.sort(p).astype(np.int64) for p in np.array_split(perm, folds))


def selection_split(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded (fit, selection) positions of a fold's n training pushes, sorted; >= 1 in each.

    The inner split every method's settings are chosen on (IOAlergia's (encoding, eps) in
    ``experiments.peers``, the smoothing weight λ of every method): ``round(fraction * n)``
    pushes, drawn by ``numpy.random.default_rng([seed, 11])``, are scored, the rest fit.
    """
    if n < 2:
        raise ValueError(f"selection_split: need at least 2 training pushes, got {n}")
    n_sel = min(max(round(fraction * n), 1), n - 1)
    perm = np.random.default_rng([seed, 11]).permutation(n)
    return np.sort(perm[n_sel:]), np.sort(perm[:n_sel])


def inner_fold(fd: FoldData, fit: np.ndarray, sel: np.ndarray) -> FoldData:
    """A fold made of ``fd``'s training pushes only: positions ``fit`` train, ``sel`` are
    scored (no test push enters it). Its sequences keep ``fd``'s normalisation (fitted on all
    of ``fd``'s training pushes, selection pushes included: their poses, never their labels)."""
    return dataclasses.replace(
        fd,
        train=fd.train.subset(fit),
        test=fd.train.subset(sel),
        outcome_train=fd.outcome_train[fit],
        outcome_test=fd.outcome_train[sel],
        actions_train=fd.actions_train[fit],
        actions_test=fd.actions_train[sel],
    )


def paired_p(a, b) -> float:
    """Two-sided p of :data:`PAIRED_TEST` of per-fold values ``a`` vs ``b`` (EvalRecord rules)."""
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    d = (x - y)[ok]
    if len(d) < 2:
        return math.nan
    # Zero variance (up to rounding: fold means of equal counts differ in the last bits), where
    # scipy warns of catastrophic cancellation and returns NaN: t is 0 or ±inf.
    scale = max(1.0, float(np.abs(d).max()))
    if float(np.ptp(d)) <= 1e-12 * scale:
        return 1.0 if abs(float(d.mean())) <= 1e-12 * scale else 0.0
    from scipy.stats import ttest_rel  # lazy: only the k-fold table needs scipy

    return float(ttest_rel(x[ok], y[ok]).pvalue)


# --------------------------------------------------------------------------- fold predictions


def _point(q: np.ndarray, n: int) -> np.ndarray:
    """float [R, n] point masses on q int[R] (rows with q < 0 stay empty)."""
    b = np.zeros((len(q), n))
    ok = q >= 0
    b[np.flatnonzero(ok), q[ok]] = 1.0
    return b


def _forward_out(table, b0, inputs, n_out, **kw) -> tuple[np.ndarray, np.ndarray]:
    """(output_probs normalised [R, T, Y], state_probs [R, T, Q]) of cx.forward."""
    out_p, st_p, _ = cx.forward(table, b0, inputs, n_outputs=n_out, **kw)
    return _normalised(out_p), st_p


def _forward_chunked(table, b0, inputs, n_out) -> np.ndarray:
    """Normalised open-loop output distributions [R, T, Y], forward run over row chunks."""
    n_r, n_t = inputs.shape
    step = max(1, _FORWARD_BLOCK // max(1, n_t * max(b0.shape[1], n_out)))
    out = np.zeros((n_r, n_t, n_out))
    for lo in range(0, n_r, step):
        out[lo : lo + step] = _forward_out(
            table, b0[lo : lo + step], inputs[lo : lo + step], n_out
        )[0]
    return out


def _quantized(quantize, seqs: Sequences) -> np.ndarray:
    """int64 [B, T_max + 1]: Λ(s_0..s_T) of every push (one quantize call), -1 after its end."""
    n_t = max((len(x) for x in seqs.inputs), default=0)
    out = np.full((len(seqs), n_t + 1), -1, np.int64)
    if not len(seqs):
        return out
    q = np.asarray(quantize(np.concatenate(seqs.states)), dtype=np.int64)
    k = 0
    for i, s in enumerate(seqs.states):  # one slice per push, not per step
        out[i, : len(s)] = q[k : k + len(s)]
        k += len(s)
    return out


class _Lookup:
    """The per-symbol distribution of a label, the training majority as its fallback."""

    def __init__(self, x: np.ndarray, y: np.ndarray, n_labels: int):
        self.n = n_labels
        self.majority = _output_distribution(y, n_labels)
        self.seen = np.unique(x)
        counts = np.zeros((len(self.seen) + 1, n_labels))
        np.add.at(counts, (np.searchsorted(self.seen, x), y), 1.0)
        counts[-1] = self.majority
        self.table = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1e-300)

    def known(self, x: np.ndarray) -> np.ndarray:
        pos = np.minimum(np.searchsorted(self.seen, x), max(len(self.seen) - 1, 0))
        return (self.seen[pos] == x) if len(self.seen) else np.zeros(x.shape, bool)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """[..., L] distribution of each symbol in x (majority for unseen or padding)."""
        pos = np.where(self.known(x), np.searchsorted(self.seen, x), len(self.seen))
        return self.table[pos]


BACKOFFS = ("none", "state", "product")


def state_backoff(
    table: cx.Transitions,
    alphabet: np.ndarray,
    symbol_ratio: _Lookup | None = None,
) -> cx.Transitions:
    """``table`` completed by a back-off at its unseen (state, symbol) pairs: every (q, x) with
    q a source state of the table and x in ``alphabet`` that has no row gets the rows of q
    summed over its inputs, n(q, ·, y, q') (the method's own p(y, q' | q): the back-off of an
    n-gram model to its shorter context), each weighted by p(y | x) / p(y) of ``symbol_ratio``
    (the per-symbol distribution of the label y on the training pushes over its training
    marginal; 1 for an unseen symbol) when given: the naive-Bayes product p(y | q) p(y | x) /
    p(y) of the two shorter contexts, normalised by the forward pass. Observed (q, x) rows are
    unchanged.
    """
    if not len(table):
        return table
    alphabet = np.unique(np.asarray(alphabet, np.int64))
    # n(q, ·, y, q'): the rows of each state over its inputs
    marg = cx.Transitions.from_rows(
        table.q, np.zeros(len(table), np.int64), table.y, table.next_q, table.count
    )
    states = np.unique(table.q)
    seen = np.zeros((len(states), len(alphabet)), bool)  # [S, A]
    at = np.searchsorted(alphabet, table.x)
    known = (at < len(alphabet)) & (alphabet[np.minimum(at, len(alphabet) - 1)] == table.x)
    seen[np.searchsorted(states, table.q[known]), at[known]] = True
    si, ai = np.nonzero(~seen)  # the missing (state, symbol) pairs
    if not len(si):
        return table
    start = np.searchsorted(marg.q, states)  # marg rows of each state: [start, stop)
    stop = np.searchsorted(marg.q, states, side="right")
    n_rows = (stop - start)[si]
    pair = np.repeat(np.arange(len(si)), n_rows)
    row = start[si][pair] + (np.arange(len(pair)) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows))
    sym, count = alphabet[ai][pair], marg.count[row]
    if symbol_ratio is not None:
        prior = symbol_ratio.majority  # [L]
        ratio = np.divide(
            symbol_ratio(sym),
            prior[None, :],
            out=np.zeros((len(sym), len(prior))),
            where=prior[None, :] > 0,
        )  # [R, L]
        count = count * ratio[np.arange(len(sym)), marg.y[row]]
        base = table.count.astype(np.float64)
    else:
        base = table.count
    return cx.Transitions.from_rows(
        np.concatenate([table.q, marg.q[row]]),
        np.concatenate([table.x, sym]),
        np.concatenate([table.y, marg.y[row]]),
        np.concatenate([table.next_q, marg.next_q[row]]),
        np.concatenate([base, count]),
    )


def _backed_off(
    table: cx.Transitions,
    backoff: str,
    alphabet: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    n_labels: int,
) -> cx.Transitions:
    """``table`` through the ``backoff`` rule (:data:`BACKOFFS`); x, y: the training steps'
    symbols and labels (the per-symbol ratio of ``"product"``)."""
    if backoff not in BACKOFFS:
        raise ValueError(f"evaluation.backoff: unknown {backoff!r}; allowed: {BACKOFFS}")
    if backoff == "none":
        return table
    ratio = _Lookup(x, y, n_labels) if backoff == "product" else None
    return state_backoff(table, alphabet, ratio)


def _label_tables(
    x: np.ndarray, y: np.ndarray, prev: np.ndarray, n_labels: int, alphabet: np.ndarray
) -> dict[str, tuple[cx.Transitions, int]]:
    """The output baselines as machines over labels: {name: (transitions, n_states)}.

    x, y, prev: the training steps' input, label and previous label (the output baselines use
    the resting y_0 before a push's first step). Input-independent baselines get rows for every symbol
    of ``alphabet`` (training and test symbols: no label is read from the test pushes).
    """
    counts = np.bincount(y, minlength=n_labels)[:n_labels]
    ax = np.repeat(alphabet, n_labels)
    ay = np.tile(np.arange(n_labels), len(alphabet))
    zeros_a = np.zeros(len(ax), np.int64)
    majority = cx.Transitions.from_rows(zeros_a, ax, ay, zeros_a, counts[ay].astype(np.int64))
    zeros = np.zeros(len(x), np.int64)
    per_symbol = cx.Transitions.from_rows(zeros, x, y, zeros, np.ones(len(x), np.int64))
    pq = np.repeat(np.arange(n_labels), len(alphabet))
    px = np.tile(alphabet, n_labels)
    persistence = cx.Transitions.from_rows(pq, px, pq, pq, np.ones(len(pq), np.int64))
    markov = cx.Transitions.from_rows(prev, x, y, y, np.ones(len(x), np.int64))
    return {
        BASE_MAJORITY: (majority, 1),
        BASE_PER_SYMBOL: (per_symbol, 1),
        BASE_PERSISTENCE: (persistence, n_labels + 1),
        BASE_MARKOV: (markov, n_labels + 1),
    }


_OUTPUT_STATE = (BASE_PERSISTENCE, BASE_MARKOV)  # baselines whose state is the previous label


def _shift_rows(a: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forecast rows of a [B, T] step array: row (i, k) = a[i, k:] padded with -1, k < T_i.

    Returns (rows [R, T], push index [R], start step k [R]).
    """
    n_t = a.shape[1]
    ii, kk = np.nonzero(np.arange(n_t)[None, :] < length[:, None])
    cols = kk[:, None] + np.arange(n_t)[None, :]
    rows = np.where(cols < n_t, a[ii[:, None], np.minimum(cols, n_t - 1)], -1)
    rows = np.where(cols < length[ii][:, None], rows, -1)
    return rows, ii, kk


@dataclasses.dataclass(frozen=True)
class FoldData:
    """What a fold's predictions are made from (all arrays of the test pushes unless named)."""

    train: Sequences
    test: Sequences
    outcome_train: np.ndarray  # int [B_train] outcome class (mp.OUTCOMES)
    outcome_test: np.ndarray  # int [B]
    actions_train: np.ndarray  # float [B_train, F] action parameters (z-scored motor features)
    actions_test: np.ndarray  # float [B, F]
    n_outputs: int
    n_outcomes: int
    rest_output: int  # the output y_0 "before" a push: the polyflap is at rest (label 0.0)


def _flat(seqs: tuple[np.ndarray, ...]) -> np.ndarray:
    return np.concatenate(seqs) if len(seqs) else np.zeros(0, np.int64)


def _wanted(modes: Collection[str] | None) -> Callable[[str], bool]:
    """mode -> whether to predict it: every mode for ``modes = None``; an unknown name is an
    error (a typo would otherwise predict nothing)."""
    if modes is None:
        return lambda mode: True
    unknown = sorted(set(modes) - set(MODES))
    if unknown:
        raise ValueError(f"unknown evaluation mode(s) {unknown}; known: {list(MODES)}")
    return frozenset(modes).__contains__


def _alphabet(fd: FoldData) -> np.ndarray:
    """The input symbols of the fold's training and test pushes (no label is read)."""
    return np.unique(np.concatenate([_flat(fd.train.inputs), _flat(fd.test.inputs)]))


def no_mass_causes(
    table: cx.Transitions, train_inputs: np.ndarray, q: np.ndarray, x: np.ndarray
) -> dict[str, float]:
    """Why one-step queries (q, x) (int [B, T], -1 = padding) have no row in ``table``, as
    fractions of the queries: ``unseen_symbol`` (x never in ``train_inputs``), ``unseen_state``
    (x seen, q has no row for any input), ``unseen_pair`` (both seen, never together)."""
    ok = (x >= 0) & (q >= 0)
    qv, xv = q[ok], x[ok]
    if not len(qv):
        return {"unseen_symbol": math.nan, "unseen_state": math.nan, "unseen_pair": math.nan}
    sym = ~np.isin(xv, train_inputs)
    state = ~sym & ~np.isin(qv, table.q)
    width = int(max(table.x.max(initial=0), xv.max()) + 1)
    pair = ~sym & ~state & ~np.isin(qv * width + xv, table.q * width + table.x)
    return {
        "unseen_symbol": float(sym.mean()),
        "unseen_state": float(state.mean()),
        "unseen_pair": float(pair.mean()),
    }


def machine_table(machine: cx.Machine, fd: FoldData, backoff: str = "none") -> cx.Transitions:
    """The transition table a machine is scored with on ``fd``: its own, completed by
    :func:`state_backoff` under ``backoff`` (:data:`BACKOFFS`) from ``fd``'s training steps."""
    tr = fd.train
    return _backed_off(
        machine.transitions,
        backoff,
        _alphabet(fd),
        _flat(tr.inputs),
        _flat(tr.outputs),
        fd.n_outputs,
    )


def machine_predictions(
    machine: cx.Machine,
    fd: FoldData,
    *,
    horizons: Sequence[int],
    filter_outputs: bool,
    backoff: str = "none",
    modes: Collection[str] | None = None,
) -> list[Prediction]:
    """Every mode's predictions of an extracted machine on a fold's test pushes (module rules);
    ``backoff`` (:data:`BACKOFFS`): its table completed by :func:`state_backoff`; ``modes``: only
    these (:data:`MODES`, None = all; the report draws three). Open loop without forecast runs
    only the rows from k = 0: the forecast's B·T rows are most of the cost on the full grid."""
    want = _wanted(modes)
    tr, te = fd.train, fd.test
    n_y, n_q = fd.n_outputs, machine.n_states
    table = machine_table(machine, fd, backoff)
    x, y = te.padded_inputs(), te.padded_outputs()
    length = np.asarray([len(v) for v in te.inputs], np.int64)
    q_all = _quantized(machine.quantize, te)  # [B, T+1]
    q_tr = _quantized(machine.quantize, tr)
    out_fb = _Lookup(_flat(tr.inputs), _flat(tr.outputs), n_y)
    preds: list[Prediction] = []
    empty = np.zeros((len(te), n_q))

    def pred(mode, probs, fb, targets, horizon=None, details=()):
        preds.append(
            Prediction(METHOD_MACHINE, mode, horizon, probs, fb, targets, n_q, tuple(details))
        )

    # one step and next state: one pass with the belief reset to Λ(s_t) at every step
    if want(MODE_ONE_STEP) or want(MODE_NEXT_STATE):
        out_p, st_p = _forward_out(table, empty, x, n_y, observed_states=q_all[:, :-1])
    if want(MODE_ONE_STEP):
        causes = no_mass_causes(machine.transitions, _flat(tr.inputs), q_all[:, :-1], x)
        pred(MODE_ONE_STEP, out_p, out_fb(x), y, details=tuple(sorted(causes.items())))
    if want(MODE_NEXT_STATE):
        q_next = np.where(y >= 0, q_all[:, 1:], -1)
        st_fb = _Lookup(
            _flat(tr.inputs),
            _flat(tuple(r[1 : len(s)] for r, s in zip(q_tr, tr.states, strict=True))),
            n_q,
        )
        st_mass = st_p.sum(axis=2, keepdims=True)
        pred(
            MODE_NEXT_STATE,
            np.divide(st_p, st_mass, out=np.zeros_like(st_p), where=st_mass > 0),
            st_fb(x),
            q_next,
        )

    # filtered: a belief carried step by step, updated with the observed pose (module rules)
    n_t = x.shape[1]
    if want(MODE_FILTERED):
        filt = np.zeros((len(te), n_t, n_y))
        b = _point(q_all[:, 0], n_q)
        kept = 0
        for t in range(n_t):
            if t > 0:
                qh = q_all[:, t]
                live = x[:, t] >= 0
                has_prior = b.sum(axis=1) > 0
                at_obs = b[np.arange(len(te)), np.maximum(qh, 0)] > 0
                keep = live & has_prior & ~at_obs
                kept += int(keep.sum())
                b = np.where((live & ~keep)[:, None], _point(np.where(live, qh, -1), n_q), b)
            ys = y[:, t : t + 1] if filter_outputs else None
            o, s = _forward_out(table, b, x[:, t : t + 1], n_y, outputs=ys)
            filt[:, t] = o[:, 0]
            b = np.where((x[:, t] >= 0)[:, None], s[:, 0], b)
        n_steps = max(int((y >= 0).sum()), 1)
        details = (("prior_kept_fraction", kept / n_steps),)
        pred(MODE_FILTERED, filt, out_fb(x), y, details=details)

    # forecasts from every observed state; open loop = the rows starting at k = 0
    if want(MODE_FORECAST) or want(MODE_OPEN_LOOP):
        xs, ii, kk = _shift_rows(x, length)
        ys_rows, _, _ = _shift_rows(y, length)
        if not want(MODE_FORECAST):
            rows = np.flatnonzero(kk == 0)
            xs, ii, kk, ys_rows = xs[rows], ii[rows], kk[rows], ys_rows[rows]
        fc = _forward_chunked(table, _point(q_all[ii, kk], n_q), xs, n_y)
        fb_rows = out_fb(xs)
    if want(MODE_FORECAST):
        for h in (*horizons, None):
            if h is None:
                pred(MODE_FORECAST, fc, fb_rows, ys_rows)
            elif h <= n_t:
                cut = slice(h - 1, h)
                pred(MODE_FORECAST, fc[:, cut], fb_rows[:, cut], ys_rows[:, cut], h)
    if want(MODE_OPEN_LOOP):
        first = kk == 0
        unseen = (("unseen_input_fraction", unseen_input_fraction(tr, te)),)
        pred(MODE_OPEN_LOOP, fc[first], fb_rows[first], ys_rows[first], details=unseen)

    # outcome: the open-loop belief over the final state through p(o | Λ(s_T)) of training
    if want(MODE_OUTCOME):
        final_q_tr = np.asarray(
            [r[len(s) - 1] for r, s in zip(q_tr, tr.states, strict=True)], np.int64
        )
        table_o = np.zeros((n_q, fd.n_outcomes))
        np.add.at(table_o, (final_q_tr, fd.outcome_train), 1.0)
        row_n = table_o.sum(axis=1, keepdims=True)
        p_o = np.divide(table_o, row_n, out=np.zeros_like(table_o), where=row_n > 0)
        _, st_open = _forward_out(table, _point(q_all[:, 0], n_q), x, n_y)
        last = np.maximum(length - 1, 0)
        b_final = st_open[np.arange(len(te)), last] * (length > 0)[:, None]
        b_final = b_final * (row_n[:, 0] > 0)[None, :]  # mass only where the table knows the state
        po = b_final @ p_o
        s_o = po.sum(axis=1, keepdims=True)
        po = np.divide(po, s_o, out=np.zeros_like(po), where=s_o > 0)
        outcome_fb = _outcome_fallback(fd)[:, None, :]
        pred(MODE_OUTCOME, po[:, None, :], outcome_fb, fd.outcome_test[:, None])

    # the fit on the training pushes themselves (open loop from Λ(s_0))
    if want(MODE_TRAINING):
        tx = tr.padded_inputs()
        to, _ = _forward_out(table, _point(q_tr[:, 0], n_q), tx, n_y)
        pred(MODE_TRAINING, to, out_fb(tx), tr.padded_outputs())
    return preds


def _sequence_keys(seqs: Sequences) -> list[bytes]:
    return [np.asarray(x, np.int64).tobytes() for x in seqs.inputs]


def _outcome_fallback(fd: FoldData) -> np.ndarray:
    """[B, C]: p(o | the push's input sequence) on the training pushes, else the majority."""
    majority = _output_distribution(fd.outcome_train, fd.n_outcomes)
    by_seq: dict[bytes, np.ndarray] = {}
    for k, o in zip(_sequence_keys(fd.train), fd.outcome_train, strict=True):
        by_seq.setdefault(k, np.zeros(fd.n_outcomes))[o] += 1.0
    rows = [
        by_seq[k] / by_seq[k].sum() if k in by_seq else majority for k in _sequence_keys(fd.test)
    ]
    return np.stack(rows) if rows else np.zeros((0, fd.n_outcomes))


def baseline_predictions(
    fd: FoldData,
    *,
    horizons: Sequence[int],
    backoff: str = "none",
    modes: Collection[str] | None = None,
) -> list[Prediction]:
    """Every baseline's predictions on a fold's test pushes, each a cx.forward pass over its
    label machine (the nearest neighbour excepted); the same modes as the machine's
    (``modes``: only these, as :func:`machine_predictions`).
    ``backoff``: each label machine through :func:`state_backoff` (only Markov changes: its
    unseen (y_t, x) gets p(y | y_t), times p(y | x) / p(y) with ``"product"``; per-symbol's
    unseen symbol gets the majority, which its fallback gave it already)."""
    want = _wanted(modes)
    tr, te = fd.train, fd.test
    n_y = fd.n_outputs
    x, y = te.padded_inputs(), te.padded_outputs()
    length = np.asarray([len(v) for v in te.inputs], np.int64)
    x_tr, y_tr = _flat(tr.inputs), _flat(tr.outputs)
    y0 = fd.rest_output  # y_0: the polyflap rests before every push, so persistence has a y_0
    prev_tr = _flat(tuple(np.concatenate([[y0], o[:-1]]).astype(np.int64) for o in tr.outputs))
    alphabet = np.unique(np.concatenate([x_tr, _flat(te.inputs)]))
    tables = _label_tables(x_tr, y_tr, prev_tr, n_y, alphabet)
    tables = {
        k: (_backed_off(t, backoff, alphabet, x_tr, y_tr, n_y), n) for k, (t, n) in tables.items()
    }
    out_fb = _Lookup(x_tr, y_tr, n_y)
    # the previous output before each step (the resting y_0 before the first)
    prev = np.where(y >= 0, np.concatenate([np.full((len(te), 1), y0), y[:, :-1]], axis=1), -1)
    xs, ii, kk = _shift_rows(x, length)
    ys_rows, _, _ = _shift_rows(y, length)
    if not want(MODE_FORECAST):  # open loop only: the rows from k = 0
        rows = np.flatnonzero(kk == 0)
        xs, ii, kk, ys_rows = xs[rows], ii[rows], kk[rows], ys_rows[rows]
    fb_rows = out_fb(xs)
    preds: list[Prediction] = []
    for name, (table, n_s) in tables.items():
        state = name in _OUTPUT_STATE
        if want(MODE_ONE_STEP) or want(MODE_FILTERED):
            obs = prev if state else np.where(x >= 0, 0, -1)
            one, _ = _forward_out(table, np.zeros((len(te), n_s)), x, n_y, observed_states=obs)
            for mode in (MODE_ONE_STEP, MODE_FILTERED):
                if want(mode):
                    preds.append(Prediction(name, mode, None, one, out_fb(x), y, n_s))
        if not (want(MODE_FORECAST) or want(MODE_OPEN_LOOP)):
            continue
        start = prev[ii, kk] if state else np.zeros(len(ii), np.int64)
        fc = _forward_chunked(table, _point(start, n_s), xs, n_y)
        for h in (*horizons, None) if want(MODE_FORECAST) else ():
            if h is None:
                preds.append(Prediction(name, MODE_FORECAST, None, fc, fb_rows, ys_rows, n_s))
            elif h <= x.shape[1]:
                cut = slice(h - 1, h)
                preds.append(
                    Prediction(
                        name, MODE_FORECAST, h, fc[:, cut], fb_rows[:, cut], ys_rows[:, cut], n_s
                    )
                )
        if want(MODE_OPEN_LOOP):
            first = kk == 0
            preds.append(
                Prediction(
                    name, MODE_OPEN_LOOP, None, fc[first], fb_rows[first], ys_rows[first], n_s
                )
            )
    if want(MODE_OUTCOME):
        preds += _outcome_baselines(fd)
    return preds


def next_state_baselines(
    machine: cx.Machine, fd: FoldData, *, backoff: str = "none"
) -> list[Prediction]:
    """Next-state baselines over the machine's quantized states: majority, per-symbol
    p(q' | x) and persistence q' = Λ(s_t), each a cx.forward pass over its label machine
    (``backoff``: through :func:`state_backoff`)."""
    tr, te = fd.train, fd.test
    n_q = machine.n_states
    x, y = te.padded_inputs(), te.padded_outputs()
    q_tr, q_te = _quantized(machine.quantize, tr), _quantized(machine.quantize, te)
    x_tr = _flat(tr.inputs)
    nxt = _flat(tuple(r[1 : len(s)] for r, s in zip(q_tr, tr.states, strict=True)))
    cur = _flat(tuple(r[: len(s) - 1] for r, s in zip(q_tr, tr.states, strict=True)))
    alphabet = np.unique(np.concatenate([x_tr, _flat(te.inputs)]))
    tables = _label_tables(x_tr, nxt, cur, n_q, alphabet)
    tables = {
        k: (_backed_off(t, backoff, alphabet, x_tr, nxt, n_q), n) for k, (t, n) in tables.items()
    }
    fb = _Lookup(x_tr, nxt, n_q)(x)
    target = np.where(y >= 0, q_te[:, 1:], -1)
    preds = []
    for name in (BASE_MAJORITY, BASE_PER_SYMBOL, BASE_PERSISTENCE):
        table, n_s = tables[name]
        obs = (
            np.where(x >= 0, q_te[:, :-1], -1)
            if name == BASE_PERSISTENCE
            else np.where(x >= 0, 0, -1)
        )
        out, _ = _forward_out(table, np.zeros((len(te), n_s)), x, n_q, observed_states=obs)
        preds.append(Prediction(name, MODE_NEXT_STATE, None, out, fb, target, n_s))
    return preds


def _outcome_baselines(fd: FoldData) -> list[Prediction]:
    n_c = fd.n_outcomes
    target = fd.outcome_test[:, None]
    fb = _outcome_fallback(fd)[:, None, :]
    majority = np.broadcast_to(_output_distribution(fd.outcome_train, n_c), fb.shape)
    d = ((fd.actions_test[:, None, :] - fd.actions_train[None, :, :]) ** 2).sum(axis=2)  # [B, Bt]
    nearest = (d == d.min(axis=1, keepdims=True)) if d.size else np.zeros(d.shape, bool)
    nn = nearest.astype(np.float64) @ np.eye(n_c)[fd.outcome_train]
    nn /= np.maximum(nn.sum(axis=1, keepdims=True), 1e-300)
    return [
        Prediction(BASE_MAJORITY, MODE_OUTCOME, None, np.array(majority), fb, target, 1),
        Prediction(BASE_PER_SYMBOL, MODE_OUTCOME, None, fb.copy(), fb, target, 1),
        Prediction(BASE_NEAREST, MODE_OUTCOME, None, nn[:, None, :], fb, target, 1),
    ]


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
    records: Sequence[EvalRecord], method: str, mode: str, horizon: int | None = None
) -> EvalRecord | None:
    """The record of (method, mode, horizon), or None."""
    return next(
        (r for r in records if (r.method, r.mode, r.horizon) == (method, mode, horizon)), None
    )
