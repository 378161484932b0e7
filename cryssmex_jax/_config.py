"""ExtractConfig: the frozen, validated settings of one CrySSMEx extraction.

Where the spec (``docs/cryssmex.md`` §4) leaves the rule open, the variants are
fields here and the defaults were chosen by the ground-truth tests
(``tests/test_cx_ground_truth.py``; random minimal Mealy machines, 2,000 events):

* ``split="all"`` (default) splits every nondeterministic state once per
  iteration, each on its own weakest (state, input) pair, and falls back to
  single pairs in weakest order when that split is undone by the merge.
  ``"weakest"`` splits one pair per iteration. Both recover the minimal machine
  on the seeds run with both (0, 3, 5); ``"weakest"`` needs about 3x the
  iterations (seed 5: 21 vs 7), so ``"all"`` is the default.
* ``merge="output"`` (default): support-based greatest-fixpoint compatibility
  (spec §4), plus: a shared input at which either state still has several
  outputs is a conflict. The spec's plain support rule (``"support"``) merges
  the two halves of the first output split back whenever the split cuts
  through clusters (both halves keep outputs {0, 1}): 3 of the first 8 seeds
  stopped at one state with "split undone by merge". ``"deterministic"`` (any
  nondeterministic shared input conflicts) keeps true twins apart after one
  stray event and the noise splits cascade (seed 4: 187 states for a 23-state
  truth). ``"output"`` recovers seeds 0-11 exactly and 26 of seeds 12-39
  (d = 2); the two failures are the spec's known limit (a stray vector of one
  cluster inside another state's cell).
* Output-phase candidates are tried before next-state candidates; if none of
  them changes the partition (identical vectors with different outputs:
  genuinely stochastic data), next-state candidates are tried before stopping
  with "no split possible".
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Literal

SplitMode = Literal["all", "weakest"]
MergeMode = Literal["output", "deterministic", "support"]
SPLIT_MODES = typing.get_args(SplitMode)
MERGE_MODES = typing.get_args(MergeMode)


@dataclasses.dataclass(frozen=True)
class ExtractConfig:
    """Settings of :func:`cryssmex_jax.extract` (Jacobsson 2006, §4 of the project spec).

    Every field has a default; ``__post_init__`` raises ``ValueError`` naming the
    field, the bad value and the allowed range.
    """

    split: SplitMode = (
        "all"  # "all": split every nondeterministic state per iteration; "weakest": one pair
    )
    merge: MergeMode = (
        "output"  # compatibility rule (see module docstring): "support" compares output
    )
    # and successor supports only (spec §4); "output" also makes a shared input with several
    # outputs at either state a conflict; "deterministic" any nondeterministic shared input
    patience: int = 20  # iterations without a new maximum of |Q| before stopping ("patience"), >= 1
    max_iterations: int = 200  # iterations (split + merge) before stopping ("max_iterations"), >= 0
    max_states: int = 500  # |Q| above this stops the run ("exploded"), >= 1
    max_split_tries: int = 64  # candidate splits tried per iteration before "split undone by merge"
    min_split_events: int = 2  # noise rule: a split group needs >= this many events (1 = spec)
    next_state_fallback: bool = True  # try next-state splits when every output split fails
    initial_capacity: int = 16  # quantizer nodes allocated at start (power of 2, grows by doubling)
    chunk_size: int = 16384  # vectors per quantization chunk (memory ~ chunk_size * nodes floats)

    def __post_init__(self) -> None:
        if self.split not in SPLIT_MODES:
            raise ValueError(
                f"ExtractConfig.split={self.split!r}: allowed values are {SPLIT_MODES}"
            )
        if self.merge not in MERGE_MODES:
            raise ValueError(
                f"ExtractConfig.merge={self.merge!r}: allowed values are {MERGE_MODES}"
            )
        if not isinstance(self.next_state_fallback, bool):
            raise ValueError(
                f"ExtractConfig.next_state_fallback={self.next_state_fallback!r}: must be a bool"
            )
        limits = {
            "min_split_events": 1,
            "patience": 1,
            "max_iterations": 0,
            "max_states": 1,
            "max_split_tries": 1,
            "initial_capacity": 2,
            "chunk_size": 1,
        }
        for name, low in limits.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"ExtractConfig.{name}={value!r}: must be an integer >= {low}")
        if self.initial_capacity & (self.initial_capacity - 1):
            raise ValueError(
                f"ExtractConfig.initial_capacity={self.initial_capacity}: must be a power of 2 >= 2"
            )

    def to_dict(self) -> dict:
        """Plain dict of the fields (JSON-ready)."""
        return dataclasses.asdict(self)

    def result_fields(self) -> dict:
        """Fields that change the extracted machine (capacity/chunking only change memory)."""
        d = self.to_dict()
        d.pop("initial_capacity")
        d.pop("chunk_size")
        return d
