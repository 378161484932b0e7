"""ExtractConfig: the frozen, validated settings of one CrySSMEx extraction.

Where docs/cryssmex.md §4 leaves a rule open, the variants are fields here (``split``,
``merge``, ``next_state_fallback``) and the defaults are the ones that recovered the
ground-truth machines of ``tests/cryssmex_jax/test_ground_truth.py``. The noise rule
(``min_split_events`` m, ``min_split_fraction`` ρ): in a (state, input) pair with several
transitions, a group (output or next state) of fewer than max(m, ρ·n(q, x)) events is noise;
noise rows are counted and left out of the equivalence, and noise-level candidates may move
vectors between states but never add one. m = 1, ρ = 0 is the paper's rule. Why these
defaults, with the measurements: docs/design/noise-and-stopping.md.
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
    """Settings of :func:`cryssmex_jax.extract` (Jacobsson 2006; docs/cryssmex.md §4).

    Every field has a default; ``__post_init__`` raises ``ValueError`` naming the
    field, the bad value and the allowed range.
    """

    split: SplitMode = (
        "all"  # "all": split every nondeterministic state per iteration; "weakest": one pair
    )
    merge: MergeMode = (
        "output"  # compatibility rule (see module docstring): "support" compares output
    )
    # and successor supports only (docs/cryssmex.md §4); "output" also makes a shared input with several
    # outputs at either state a conflict; "deterministic" any nondeterministic shared input
    patience: int = 20  # iterations without a new maximum of |Q| before stopping ("patience"), >= 1
    max_iterations: int = 200  # iterations (split + merge) before stopping ("max_iterations"), >= 0
    max_states: int = 500  # |Q| above this stops the run ("exploded"), >= 1
    max_split_tries: int = 64  # candidate splits tried per phase before "split undone by merge"
    min_split_events: int = 2  # noise rule (module docstring): >= 1; 1 = the paper's rule, no noise
    min_split_fraction: float = 0.02  # relative noise floor ρ (module docstring): in [0, 0.5)
    next_state_fallback: bool = True  # try next-state splits when every output split fails
    # The machine's node capacity doubles from this (power of 2; Machine.capacity, its own
    # quantizer's arrays). The extractor's working arrays start at max(this, 1024) and grow x8
    # (_extract.NODE_MIN / NODE_GROWTH: fewer compiled programs, docs/design/capacities.md).
    initial_capacity: int = 128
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
        frac = self.min_split_fraction
        if isinstance(frac, bool) or not isinstance(frac, (int, float)) or not 0.0 <= frac < 0.5:
            raise ValueError(
                f"ExtractConfig.min_split_fraction={frac!r}: must be a number in [0, 0.5)"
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
