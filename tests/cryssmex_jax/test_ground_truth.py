"""Ground truth: random minimal Mealy machines embedded in R^d are recovered exactly, and the
compiled extractor agrees with the plain reference on every case (docs/cryssmex.md §6)."""

import numpy as np
import pytest
from _cx_util import (
    assert_matches_reference,
    assert_recovers,
    assert_recovers_noisy,
    make_case,
    make_noisy_case,
)

import cryssmex_jax as cx

CFG = cx.ExtractConfig()


@pytest.mark.parametrize("seed", range(12))
def test_recovers_minimal_machine_d2(seed):
    gt, events, rng = make_case(seed, 2)
    result = cx.extract(events, CFG)
    assert_matches_reference(events, CFG, result)
    assert_recovers(gt, result, rng)


@pytest.mark.parametrize(
    ("dim", "seed"),
    [
        (6, 100),
        (100, 200),
        pytest.param(6, 101, marks=pytest.mark.slow),
        pytest.param(100, 201, marks=pytest.mark.slow),
        pytest.param(1000, 300, marks=pytest.mark.slow),
    ],
)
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
    """Seeds 12..31 at d=2: the known limit (a stray vector seen only as a successor, docs/cryssmex.md §4)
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
    """The paper's support-only merge undoes the first output split on this case; the roll-back
    detects it and stops with a reason instead of looping to the iteration cap."""
    cfg = cx.ExtractConfig(merge="support", max_iterations=50)
    _, events, _ = make_case(3, 2)
    result = cx.extract(events, cfg)
    assert result.stop_reason == "split undone by merge"
    assert result.iterations < 50
    assert_matches_reference(events, cfg, result)


def test_no_partition_repeats_in_history():
    """Every accepted iteration gives a new event partition, so the loop cannot cycle: the
    partitions of the accepted iterations, stepped one by one, are pairwise distinct, and the
    loop is the one ``extract`` runs."""
    from cryssmex_jax import _extract

    gt, events, _ = make_case(8, 2)
    seen = []
    result = cx.extract(events, CFG, progress=seen.append)
    assert [r.iteration for r in seen] == list(range(result.iterations + 1))
    assert seen == list(result.history)
    assert result.history[-1].n_states == gt.n_states
    ctx, st = _extract.init(events, CFG)
    partitions = [st.host.fingerprint]
    while True:
        st, stop = _extract.step(ctx, st)
        if stop is not None:
            break
        partitions.append(st.host.fingerprint)
    assert len(partitions) == result.iterations + 1 >= 3
    assert len(set(partitions)) == len(partitions)
    assert st.seen == tuple(partitions)


def test_pose_scale_clusters_1e5_apart_quantize_exactly():
    """Two states 1e-5 apart around the rest pose (0.2, 0.2, 0, 0, 0, 0), noise
    1e-7: the compiled nearest-vector test (Σ(v − m)² in float32) agrees with the float64
    reference and the true 2-state machine comes out (‖m‖² − 2v·m in float32 gave 3 states)."""
    from _cx_util import GroundTruth, sample

    rest = np.array([0.2, 0.2, 0.0, 0.0, 0.0, 0.0])
    step = np.array([1.0, -1.0, 1.0, 0.5, -0.5, 1.0])
    centers = np.stack([rest, rest + 1e-5 * step / np.linalg.norm(step)])
    gt = GroundTruth(np.array([[1, 0], [0, 1]]), np.array([[0, 1], [1, 0]]), centers, 1e-7)
    rng = np.random.default_rng(11)
    states, inputs, outputs, _ = sample(gt, rng, 40, 20)
    events = cx.Events.from_sequences(states, inputs, outputs)
    result = cx.extract(events, CFG)
    assert_matches_reference(events, CFG, result)
    assert_recovers(gt, result, rng)


@pytest.mark.parametrize(
    ("kind", "seed"),
    [
        ("stray", 2),
        ("label", 1),
        pytest.param("stray", 7, marks=pytest.mark.slow),
        pytest.param("label", 9, marks=pytest.mark.slow),
    ],
)
def test_stray_vectors_are_noise_not_states(kind, seed):
    """Three vectors inside another state's cell, or 0.1 % of the outputs
    flipped, come out as noise under the default rule: the true state count, a run that ends
    on "deterministic", >= 99.9 % of the fresh steps right; the same as the reference."""
    gt, events, rng = make_noisy_case(seed, 2, kind)
    result = cx.extract(events, CFG)
    assert_matches_reference(events, CFG, result)
    assert_recovers_noisy(gt, result, rng)
    assert result.history[-1].n_noise > 0


def test_min_split_events_1_is_the_spec_rule():
    """The paper's rule is two settings away: with ``min_split_events=1`` and no relative floor
    (``min_split_fraction=0``) nothing is noise and a stray vector forces splits, as in the reference."""
    cfg = cx.ExtractConfig(min_split_events=1, min_split_fraction=0.0, max_states=60)
    gt, events, _ = make_noisy_case(2, 2, "stray")
    result = cx.extract(events, cfg)
    assert_matches_reference(events, cfg, result)
    assert all(h.n_noise == 0 for h in result.history)
    # the stray vector is a state of its own, or keeps the run from converging
    assert result.machine.n_states > gt.n_states or not result.converged


@pytest.mark.parametrize("seed", [1, 2])
def test_identical_rest_vectors_tie_like_the_reference(seed):
    """Every sequence starts from one resting vector, where the first output is
    random. The split groups of that pair are identical vectors; their means must be exactly
    equal so the tie goes to the lowest index, as in the float64 reference. Before the fix
    (means as offset + mean(v - offset) in float32) these seeds parted from the reference
    ("split undone by merge" vs "no split possible"), as the paper's events did."""
    from _cx_util import rest_pose_case

    events = rest_pose_case(seed)
    result = cx.extract(events, CFG)
    assert_matches_reference(events, CFG, result)
    assert result.stop_reason == "no split possible"  # the random first output stays stochastic


def test_padding_to_the_bucket_is_bit_identical():
    """The event rows are padded to a bucket (780 -> 1024 events, symbol tables
    to 8) so a new N does not recompile; the padded run equals the unpadded one bit for bit
    (history with its entropies, stop reason, machine JSON: model vectors and counts)."""
    from _cx_util import rest_pose_case, run_steps

    from cryssmex_jax._extract import bucket

    events = rest_pose_case(1)
    assert bucket(events.n_events) == 1024 != events.n_events
    padded, unpadded = run_steps(events, CFG, pad=True), run_steps(events, CFG, pad=False)
    assert padded[1].node.shape[0] == 2 * 1024 and unpadded[1].node.shape[0] == 2 * 780
    assert padded[0] == unpadded[0]
    assert padded[1].history == unpadded[1].history and padded[1].seen == unpadded[1].seen
    assert padded[2].to_json() == unpadded[2].to_json()


def test_study_ground_truth_counts_the_cases_it_recovers():
    """``benchmarks/study_ground_truth.py`` (the rates in docs/cryssmex.md §4) on seeds 0..3."""
    from benchmarks.study_ground_truth import main

    assert main(["--seeds", "0", "4"]) == {"cases": 4, "failed": []}
