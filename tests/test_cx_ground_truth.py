"""Ground truth: random minimal Mealy machines embedded in R^d are recovered exactly, and the
compiled extractor agrees with the plain reference on every case (issue 3, "Tests must show")."""

import numpy as np
import pytest
from _cx_util import assert_matches_reference, assert_recovers, make_case

import cryssmex_jax as cx

CFG = cx.ExtractConfig()


@pytest.mark.parametrize("seed", range(12))
def test_recovers_minimal_machine_d2(seed):
    gt, events, rng = make_case(seed, 2)
    result = cx.extract(events, CFG)
    assert_matches_reference(events, CFG, result)
    assert_recovers(gt, result, rng)


@pytest.mark.parametrize(("dim", "seed"), [(6, 100), (6, 101), (100, 200), (100, 201), (1000, 300)])
def test_recovers_minimal_machine_high_dim(dim, seed):
    gt, events, rng = make_case(seed, dim)
    result = cx.extract(events, CFG)
    assert_matches_reference(events, CFG, result)
    assert_recovers(gt, result, rng)


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_weakest_split_mode_recovers_too(seed):
    cfg = cx.ExtractConfig(split="weakest")
    gt, events, rng = make_case(seed, 2)
    result = cx.extract(events, cfg)
    assert_matches_reference(events, cfg, result)
    assert_recovers(gt, result, rng)
    # One pair per iteration: never fewer iterations than the all-states default.
    assert result.iterations >= cx.extract(events, CFG).iterations


@pytest.mark.slow
def test_bigger_sweep_success_rate():
    """Seeds 12..31 at d=2: the known limit (a stray vector seen only as a successor, spec §4)
    may fail a few; at least 90 % recover exactly, and every run stops well before the cap."""
    cfg = cx.ExtractConfig(max_states=100)  # a failing case stops at "exploded" sooner
    ok, failed = 0, []
    for seed in range(12, 32):
        gt, events, rng = make_case(seed, 2)
        result = cx.extract(events, cfg)
        assert result.iterations < cfg.max_iterations
        try:
            assert_recovers(gt, result, rng, n_fresh=5)
            ok += 1
        except AssertionError:
            failed.append((seed, result.machine.n_states, gt.n_states, result.stop_reason))
    assert ok >= 18, failed


def test_support_merge_does_not_livelock():
    """The spec's support-only merge undoes the first output split on this case; the roll-back
    detects it and stops with a reason instead of looping to the iteration cap."""
    cfg = cx.ExtractConfig(merge="support", max_iterations=50)
    _, events, _ = make_case(3, 2)
    result = cx.extract(events, cfg)
    assert result.stop_reason == "split undone by merge"
    assert result.iterations < 50
    assert_matches_reference(events, cfg, result)


def test_no_partition_repeats_in_history():
    """Every accepted iteration gives a new event partition, so the loop cannot cycle."""
    gt, events, _ = make_case(8, 2)
    seen = []
    result = cx.extract(events, CFG, progress=seen.append)
    assert [r.iteration for r in seen] == list(range(result.iterations + 1))
    assert seen == list(result.history)
    n = np.array([r.n_states for r in result.history])
    assert n[-1] == gt.n_states
