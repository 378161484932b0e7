"""The table's stable keys: method, mode and baseline names (JSON keys and display labels)."""

from __future__ import annotations

__all__ = [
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
    "label",
]

# Method names of the table rows (the display labels; code keys rows on these constants).
METHOD_MACHINE = "CrySSMEx"
METHOD_AALPY = "AALpy IOAlergia"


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

# The lookup baselines (experiments.evaluate.lookups): stable JSON keys, display labels apart.
LOOKUP_PUSH_K1 = "nearest_push_k1"
LOOKUP_PUSH_K5 = "nearest_push_k5"
LOOKUP_STATE_K1 = "nearest_state_k1"
LOOKUP_STATE_K5 = "nearest_state_k5"
LOOKUP_ACTION_TABLE = "action_table"
LOOKUPS = (LOOKUP_PUSH_K1, LOOKUP_PUSH_K5, LOOKUP_STATE_K1, LOOKUP_STATE_K5, LOOKUP_ACTION_TABLE)
LABELS = {
    LOOKUP_PUSH_K1: "nearest push in action parameters (k = 1, ties voted)",
    LOOKUP_PUSH_K5: "nearest pushes in action parameters (k = 5, vote fractions)",
    LOOKUP_STATE_K1: "nearest training state at the same step (k = 1, ties voted)",
    LOOKUP_STATE_K5: "nearest training states at the same step (k = 5, vote fractions)",
    LOOKUP_ACTION_TABLE: "(speed, start, angle // 5, step) table",
}


def label(method: str) -> str:
    """The display label of a method key: the evaluation's own, a peer's (``experiments.peers``
    registry), else the key itself."""
    from experiments.peers.registry import PEERS  # the registry imports nothing of ours

    return LABELS.get(method) or PEERS.label(method)
