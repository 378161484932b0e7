"""ExtractConfig: the frozen, validated settings of one CrySSMEx extraction.

Choice of the default split mode (``"all"``), decided by the ground-truth tests
(``tests/test_cx_ground_truth.py``): both modes recover the minimal machine on
the same cases when the split/merge roll-back of §4 of the project spec is in
place, but ``"weakest"`` refines one (state, input) pair per iteration, so it
needs roughly |Q| times more iterations (and compiled steps) to get there;
``"all"`` splits every nondeterministic state once per iteration, from its own
weakest pair, and falls back to single-pair splits in ``"weakest"`` order only
when the all-state split is undone by the following merge.
"""

from __future__ import annotations

import dataclasses

SPLIT_MODES = ("all", "weakest")
MERGE_MODES = ("output", "deterministic", "support")


@dataclasses.dataclass(frozen=True)
class ExtractConfig:
    """Settings of :func:`cryssmex_jax.extract` (Jacobsson 2006, §4 of the project spec).

    Every field has a default; ``__post_init__`` raises ``ValueError`` naming the
    field, the bad value and the allowed range.
    """

    split: str = (
        "all"  # "all": split every nondeterministic state per iteration; "weakest": one pair
    )
    merge: str = "output"  # compatibility rule (see module docstring): "support" compares output
    # and successor supports only (spec §4); "output" also makes a shared input with several
    # outputs at either state a conflict; "deterministic" any nondeterministic shared input
    patience: int = 20  # iterations without a new maximum of |Q| before stopping ("patience"), >= 1
    max_iterations: int = 200  # iterations (split + merge) before stopping ("max_iterations"), >= 0
    max_states: int = 500  # |Q| above this stops the run ("exploded"), >= 1
    max_split_tries: int = 64  # candidate splits tried per iteration before "split undone by merge"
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
        limits = {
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
