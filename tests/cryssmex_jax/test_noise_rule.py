"""The relative noise floor (``ExtractConfig.min_split_fraction``) at scale.

With many events per (state, input) pair, a fixed floor ``min_split_events = 2`` counts any
label flicker seen twice as a genuine second output, so every pair stays "nondeterministic"
and the machine splits on noise (the full grid's runaway). The floor max(m, ρ·n(q, x)) scales
with the pair: the same data come out exact, equal to the reference.
"""

import numpy as np
import pytest
from _cx_util import assert_matches_reference, assert_recovers_noisy, ground_truth, sample

import cryssmex_jax as cx

FLIP = 0.015  # label noise rate of the case, under the default floor, ~4 flips a pair


def heavy_noise_case(seed: int):
    """A 3-state, 2-input, 3-output machine in R^2, 60 sequences of 30 steps (~300 events a
    pair), 1.5 % of the outputs replaced by another symbol: ~4 flips a pair, so under a floor
    of 2 events nearly every pair looks like it has two genuine outputs."""
    rng = np.random.default_rng(seed)
    gt = ground_truth(seed, 3, 2, 3, 2)
    states, inputs, outputs, _ = sample(gt, rng, 60, 30)
    for ys in outputs:
        flip = rng.random(len(ys)) < FLIP
        ys[flip] = (ys[flip] + rng.integers(1, 3, size=int(flip.sum()))) % 3
    return gt, cx.Events.from_sequences(states, inputs, outputs), rng


def test_default_floor_is_above_the_case_noise():
    """The case is only meaningful if its noise rate is under the default relative floor (the
    flips of a pair spread over the 2 wrong outputs, ~FLIP / 2 each)."""
    assert cx.ExtractConfig().min_split_fraction > FLIP


@pytest.mark.parametrize("seed", [5, 6])
def test_relative_floor_recovers_the_stray_heavy_case(seed):
    """Default rule: "deterministic", the true 3 states, >= 99.9 % of fresh steps right, equal
    to the reference; the flicker is counted as noise."""
    gt, events, rng = heavy_noise_case(seed)
    cfg = cx.ExtractConfig()
    result = cx.extract(events, cfg)
    assert_matches_reference(events, cfg, result)
    assert_recovers_noisy(gt, result, rng)
    assert result.history[-1].n_noise >= FLIP * events.n_events  # the flips at least


def test_fixed_floor_explodes_on_the_same_case():
    """``min_split_fraction = 0`` (no relative floor, only the fixed one) splits on
    the flicker: far more states than the truth, as the reference does."""
    gt, events, _ = heavy_noise_case(3)
    cfg = cx.ExtractConfig(min_split_fraction=0.0, max_states=8)  # the cap: a short test
    result = cx.extract(events, cfg)
    assert_matches_reference(events, cfg, result)
    assert result.stop_reason == "exploded"
    assert result.machine.n_states > 2 * gt.n_states


@pytest.mark.parametrize("bad", [-0.1, 0.5, 1.0, "0.1", True])
def test_bad_fraction_names_the_field(bad):
    with pytest.raises(ValueError, match=r"ExtractConfig.min_split_fraction=.*\[0, 0.5\)"):
        cx.ExtractConfig(min_split_fraction=bad)
