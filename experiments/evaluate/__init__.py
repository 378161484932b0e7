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

The scoring rule (:func:`score`), per step: a step without mass (no observed transition for the
belief and input: substochastic rows, docs/cryssmex.md §2) is wrong and scores the floor
:data:`PROB_FLOOR`; accuracy is the argmax (ties -> the lowest label), ``accuracy_with_mass``
the same over the steps with mass; the log-likelihood is the mean of ln max(p(true y),
PROB_FLOOR), raw and (:func:`fold_scores`, ``log_likelihood_smoothed``) of the back-off mixture
(1 − λ) p + λ p_fallback, λ chosen per (method, mode, horizon) by :func:`smoothing_weight` on an
inner split of the fold's training pushes (``Prediction.inner``), never on the test pushes.
Accuracy stays that of the unsmoothed distribution. The rules and why:
docs/design/backoff-and-smoothing.md.

``unseen_input_fraction`` (the open-loop record's details): the fraction of test steps whose
input symbol never occurs in the training pushes -- steps every symbol-keyed method must guess."""

from __future__ import annotations

from experiments.evaluate.aggregate import EvalRecord, Stat, aggregate, find_record, paired_p
from experiments.evaluate.backoff import state_backoff
from experiments.evaluate.baselines import baseline_predictions, next_state_baselines
from experiments.evaluate.engine import (
    aggregate_tables,
    compare_predictions,
    evaluation_json,
    evaluation_units,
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
from experiments.evaluate.keys import (
    BASE_MAJORITY,
    BASE_MARKOV,
    BASE_NEAREST,
    BASE_PER_SYMBOL,
    BASE_PERSISTENCE,
    BASELINES,
    LOOKUP_ACTION_TABLE,
    LOOKUP_PUSH_K1,
    LOOKUP_PUSH_K5,
    LOOKUP_STATE_K1,
    LOOKUP_STATE_K5,
    LOOKUPS,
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
from experiments.evaluate.scoring import (
    PROB_FLOOR,
    FoldScore,
    Prediction,
    fold_scores,
    score,
    smoothing_weight,
    unseen_input_fraction,
)
from experiments.evaluate.splits import (
    SPLIT_TABLES,
    kfold_split,
    outer_folds,
    selection_split,
    unit_name,
)

__all__ = [
    "BASELINES",
    "BASE_MAJORITY",
    "BASE_MARKOV",
    "BASE_NEAREST",
    "BASE_PERSISTENCE",
    "BASE_PER_SYMBOL",
    "LOOKUPS",
    "LOOKUP_ACTION_TABLE",
    "LOOKUP_PUSH_K1",
    "LOOKUP_PUSH_K5",
    "LOOKUP_STATE_K1",
    "LOOKUP_STATE_K5",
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
    "SPLIT_TABLES",
    "EvalRecord",
    "FoldData",
    "FoldScore",
    "Prediction",
    "Stat",
    "aggregate",
    "aggregate_tables",
    "baseline_predictions",
    "compare_predictions",
    "evaluation_json",
    "evaluation_units",
    "find_record",
    "fold_data",
    "fold_scores",
    "inner_fold",
    "inner_positions",
    "kfold_split",
    "label",
    "lookup_predictions",
    "machine_predictions",
    "machine_table",
    "next_state_baselines",
    "outer_folds",
    "paired_p",
    "records_of",
    "rescore_peers",
    "run_fold",
    "score",
    "score_fold",
    "selection_split",
    "smoothing_weight",
    "state_backoff",
    "training_predictions",
    "unit_name",
    "unseen_input_fraction",
]
