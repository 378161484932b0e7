"""ExtractConfig: the frozen, validated settings of one CrySSMEx extraction.

Where the spec (``docs/cryssmex.md`` §4) leaves the rule open, the variants are
fields here and the defaults were chosen by the ground-truth tests
(``tests/cryssmex_jax/test_ground_truth.py``; random minimal Mealy machines, 2,000 events):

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
* Output-phase candidates are tried before next-state candidates; with
  ``next_state_fallback=True`` (default), if none of them changes the partition
  (identical vectors with different outputs: genuinely stochastic data),
  next-state candidates are tried before stopping with "no split possible".
  ``False`` is the spec's reading (next-state phase only once no pair has two
  outputs).
* Re-measured under the noise rule (m = 2) with the reference on 13 seeds in
  44–58 (52 and 55 have no valid centre placement), none used by the tests,
  each clean / 3 stray vectors / 0.1 % label noise, exact as defined below
  (log: ``benchmarks/out/tune_merge_44.log``): ``merge="output"`` 39/39 with
  and without the fallback; ``merge="support"`` (the spec's rule) 37/39 with
  and without it. So ``"output"`` stays the default; the fallback made no
  difference on ground truth and stays on, because genuinely stochastic
  outputs on identical vectors (``tests/cryssmex_jax/test_machine.py``) otherwise stop
  the run before the next-state phase can separate the rest.
* ``min_split_events=2`` (default), the noise rule (issue 10 item 4). With m =
  ``min_split_events``: in a (state, input) pair with several transitions, a
  transition (y, q') is *noise* when n(q, x, y) < m or n(q, x, ·, q') < m; noise
  rows are counted (``IterationRecord.n_noise``, events) and left out of the
  equivalence. A pair is a *strong* candidate with two outputs (output phase)
  or two next states (next-state phase) of >= m events each, a *weak* one with
  two groups otherwise. The run is deterministic (``converged``, stop reason
  "deterministic") when no strong candidate is left: what remains is noise.
  Each iteration tries the weak candidates first and accepts one only if,
  after the merge, it adds no state (noise-level evidence may move vectors
  between states — a cut cluster's last vector goes home — but never creates
  one), then the strong ones. Every split makes a model vector of every group
  of its pair. m = 1: nothing is noise, no pair is weak: exactly the spec's
  rule (and this package's behaviour before the rule).
  Measured with the vectorised reference (``tests/reference/cryssmex_np.py``,
  equal to the compiled extractor) on ground-truth seeds 44–51 at d = 2, none
  of which the tests use, each clean, with 3 stray vectors and with 0.1 % label
  noise (``tests/cryssmex_jax/_cx_util.make_noisy_case``), ``max_states=50``; exact = stop
  "deterministic", true state count, centres one-to-one, every pair's majority
  transition the true one (log: ``benchmarks/out/tune_noise_44.log``):
  m = 1: clean 8/8, stray 0/8, label 0/8 (the stray events force splits that
  cascade); m = 2: 8/8, 8/8, 8/8; m = 3: 8/8, 8/8, 8/8. m = 2 is the smallest
  threshold that works, and the least likely to hold back a genuine split of a
  sparsely observed pair. Drafts that failed: dropping groups < m from the
  split (and not trying weak pairs) recovered 9 of the 12 clean test seeds
  (seeds 0 and 1 exploded: a genuine one-event group was never split and the
  cascade started there); without the weak-first order 10 of 12; keeping noise
  rows in the equivalence made 4 of 5 noisy cases explode.
* ``min_split_fraction=0.02`` (default), ρ: the floor scales with the data,
  f(q, x) = max(m, ρ·n(q, x)) (ρ·n as a float32 product, the same in the
  reference): a group (output or next state) of fewer than f events of its
  pair is noise and counts as above. Why: a fixed m lets label flicker through
  once a pair holds hundreds of events (the full grid, ~1000 a pair early on:
  every pair kept a second output of >= 2 events and split forever). ρ = 0 is
  the rule before, exactly. Measured with the reference on seeds 44–51 as
  above (log: ``/work/runs-grid/tune_fraction_gt.log`` of the wt-grid session;
  script ``tune_fraction_gt.py`` beside it), exact / 8, for clean, 3 stray
  vectors, 0.1 % label noise and a "heavy" case (3 states, ~300 events a pair,
  1.5 % label flicker: ``tests/cryssmex_jax/test_noise_rule.py``'s generator):
  ρ = 0: 8, 8, 8, 0 (the heavy case explodes or stops on "patience"); ρ = 0.02:
  8, 8, 8, 6; ρ = 0.05: 7, 8, 8, 6; ρ = 0.1: 7, 7, 7, 6. ρ = 0.05 already loses
  a genuine rare transition (clean seed 44: 20 of 21 states, two true states
  told apart only by an output in < 5 % of their merged pair's events), so
  0.02, the smallest floor that fixes the heavy case as well as 0.05 does, is
  the default. The two heavy misses (seeds 45: 2 states, 49: 4 states for a
  3-state truth) are flicker that is not uniform across the pairs. On the
  full grid the floor alone does not stop the growth (fold 0, ρ = 0.05: |Q| =
  4, 14, 40, 88, 152, 211, 269, 319, 345, 360, 370, 373 after iterations 1–12
  vs 4 … 317 after 8 with ρ = 0): once |Q| passes ~100 its pairs hold ~10
  events, where ρ·n < m; what keeps growing is next-state splitting of the
  continuous dynamics (``configs/full_grid.toml`` caps it).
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
    min_split_events: int = 2  # noise rule (module docstring): >= 1; 1 = the spec, no noise
    min_split_fraction: float = 0.02  # relative noise floor ρ (module docstring): in [0, 0.5)
    next_state_fallback: bool = True  # try next-state splits when every output split fails
    # The machine's node capacity doubles from this (power of 2; Machine.capacity, its own
    # quantizer's arrays). The extractor's working arrays start at max(this, 1024) and grow x8
    # (_extract.NODE_MIN / NODE_GROWTH: fewer compiled programs, issue 10).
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
