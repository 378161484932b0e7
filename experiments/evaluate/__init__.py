"""Evaluation: one scorer, one probability floor, the k-fold table of every method.

Modules, one concept each: ``keys`` (method / mode names), ``scoring`` (the scorer, the
smoothing rule), ``backoff``, ``forward`` (the forward-pass helpers), ``folds`` (fold data and
partitions), ``modes`` (the machine in every mode), ``outcome`` (p(outcome | final state)),
``baselines``, ``lookups`` (the memorising baselines), ``splits`` (outer folds over pushes or
unseen actions, the inner split), ``aggregate`` (over folds, paired tests), ``engine``
(``score_fold``, the per-fold driver).

The **k-fold table** of every experiment (folds from ``splits``): modes one step /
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
input symbol never occurs in the training pushes -- steps every symbol-keyed method must guess."""

from __future__ import annotations

from experiments.evaluate.aggregate import EvalRecord, Stat, aggregate, find_record, paired_p
from experiments.evaluate.backoff import (
    BACKOFFS,
    no_mass_causes,
    state_backoff,
)
from experiments.evaluate.backoff import _backed_off as _backed_off
from experiments.evaluate.backoff import _Lookup as _Lookup
from experiments.evaluate.baselines import baseline_predictions, next_state_baselines
from experiments.evaluate.engine import (
    aggregate_tables,
    compare_predictions,
    evaluation_json,
    evaluation_units,
    fold_predictions,
    records_of,
    rescore_peers,
    run_fold,
    score_fold,
    training_predictions,
)
from experiments.evaluate.folds import (
    FoldData,
    fold_data,
    inner_fold,
    inner_positions,
)
from experiments.evaluate.folds import _flat as _flat
from experiments.evaluate.forward import _forward_chunked as _forward_chunked
from experiments.evaluate.forward import _forward_out as _forward_out
from experiments.evaluate.forward import _point as _point
from experiments.evaluate.forward import _shift_rows as _shift_rows
from experiments.evaluate.keys import (
    BASE_MAJORITY,
    BASE_MARKOV,
    BASE_NEAREST,
    BASE_PER_SYMBOL,
    BASE_PERSISTENCE,
    BASELINES,
    LABELS,
    LOOKUP_ACTION_TABLE,
    LOOKUP_PUSH_K1,
    LOOKUP_PUSH_K5,
    LOOKUP_STATE_K1,
    LOOKUP_STATE_K5,
    LOOKUPS,
    METHOD_AALPY,
    METHOD_MACHINE,
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_NEXT_STATE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    MODE_TRAINING,
    MODES,
    PAIRED_TEST,
    label,
)
from experiments.evaluate.lookups import lookup_predictions
from experiments.evaluate.modes import machine_predictions, machine_table
from experiments.evaluate.outcome import _outcome_fallback as _outcome_fallback
from experiments.evaluate.outcome import outcome_table, outcome_through
from experiments.evaluate.scoring import (
    PROB_FLOOR,
    FoldScore,
    Prediction,
    Scores,
    attach_inner,
    fold_scores,
    score,
    smoothed,
    smoothing_weight,
    unseen_input_fraction,
)
from experiments.evaluate.splits import (
    SPLIT_KINDS,
    SPLIT_TABLES,
    Fold,
    inner_split,
    kfold_split,
    outer_folds,
    selection_split,
    unit_name,
)

__all__ = [
    "BACKOFFS",
    "BASELINES",
    "BASE_MAJORITY",
    "BASE_MARKOV",
    "BASE_NEAREST",
    "BASE_PERSISTENCE",
    "BASE_PER_SYMBOL",
    "LABELS",
    "LOOKUPS",
    "LOOKUP_ACTION_TABLE",
    "LOOKUP_PUSH_K1",
    "LOOKUP_PUSH_K5",
    "LOOKUP_STATE_K1",
    "LOOKUP_STATE_K5",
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
    "SPLIT_KINDS",
    "SPLIT_TABLES",
    "EvalRecord",
    "Fold",
    "FoldData",
    "FoldScore",
    "Prediction",
    "Scores",
    "Stat",
    "aggregate",
    "aggregate_tables",
    "attach_inner",
    "baseline_predictions",
    "compare_predictions",
    "evaluation_json",
    "evaluation_units",
    "find_record",
    "fold_data",
    "fold_predictions",
    "fold_scores",
    "inner_fold",
    "inner_positions",
    "inner_split",
    "kfold_split",
    "label",
    "lookup_predictions",
    "machine_predictions",
    "machine_table",
    "next_state_baselines",
    "no_mass_causes",
    "outcome_table",
    "outcome_through",
    "outer_folds",
    "paired_p",
    "records_of",
    "rescore_peers",
    "run_fold",
    "score",
    "score_fold",
    "selection_split",
    "smoothed",
    "smoothing_weight",
    "state_backoff",
    "training_predictions",
    "unit_name",
    "unseen_input_fraction",
]
