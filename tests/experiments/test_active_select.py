"""Active learning without simulation: batch selection, splits, the paired verdict."""

import types

import numpy as np
import pytest

from experiments.active import select_batch, split_pool
from experiments.active.stats import paired, verdict


def test_uncertainty_selection_highest_first_ties_by_seed():
    cand = np.array([10, 11, 12, 13, 14, 15])
    u = np.array([1.0, 3.0, 2.0, 3.0, 3.0 + 1e-12, 0.5])  # 11, 13, 14 tie (to 1e-9)
    picks = [
        tuple(select_batch("uncertainty", u, cand, 2, np.random.default_rng(s))) for s in range(20)
    ]
    for p in picks:
        assert set(p) <= {11, 13, 14}
    assert len(set(picks)) > 1  # the seed breaks the tie differently
    # the same seed -> the same picks
    assert picks[3] == tuple(select_batch("uncertainty", u, cand, 2, np.random.default_rng(3)))
    # once the tied block is exhausted, the next highest comes
    p4 = select_batch("uncertainty", u, cand, 4, np.random.default_rng(0))
    assert set(p4[:3]) == {11, 13, 14} and p4[3] == 12


def test_random_selection_is_seeded_and_without_replacement():
    cand = np.arange(100, 130)
    a = select_batch("random", None, cand, 10, np.random.default_rng(5))
    b = select_batch("random", None, cand, 10, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert len(set(a.tolist())) == 10 and set(a.tolist()) <= set(cand.tolist())


def test_selection_errors_name_the_problem():
    with pytest.raises(ValueError, match="batch_size"):
        select_batch("random", None, np.arange(3), 4, np.random.default_rng(0))
    with pytest.raises(ValueError, match="strategies"):
        select_batch("entropy", np.zeros(3), np.arange(3), 1, np.random.default_rng(0))


def _cfg(initial=2, batch=2, rounds=2, frac=0.25, seed=0):
    return types.SimpleNamespace(
        seed=seed,
        active=types.SimpleNamespace(initial_pushes=initial, batch_size=batch, rounds=rounds),
        evaluation=types.SimpleNamespace(held_out_fraction=frac),
    )


def test_split_is_fixed_per_seed_and_disjoint():
    held, init = split_pool(20, _cfg(), seed=3)
    held2, init2 = split_pool(20, _cfg(), seed=3)
    np.testing.assert_array_equal(held, held2)
    np.testing.assert_array_equal(init, init2)
    assert len(held) == 5 and len(init) == 2 and not set(held) & set(init)
    assert not np.array_equal(split_pool(20, _cfg(), seed=4)[0], held)
    with pytest.raises(
        ValueError, match=r"active.initial_pushes \+ active.rounds \* active.batch_size"
    ):
        split_pool(8, _cfg(initial=4, batch=2, rounds=2), seed=0)


def test_verdict_is_worded_by_the_numbers():
    def curves(u_rows, r_rows):
        return {"uncertainty": {"per_seed": u_rows}, "random": {"per_seed": r_rows}}

    better = paired(curves([[0.5, 0.8, 0.9]] * 3 + [[0.5, 0.82, 0.92]], [[0.5, 0.6, 0.7]] * 4))
    assert better["final"]["mean"] == pytest.approx(0.205)
    assert better["final"]["seeds_better"] == 4
    assert "uncertainty beats random" in verdict("accuracy", better, "")
    noisy = paired(curves([[0.5, 0.6, 0.7], [0.5, 0.6, 0.5]], [[0.5, 0.6, 0.6], [0.5, 0.6, 0.6]]))
    assert "no clear difference" in verdict("accuracy", noisy, "")
    worse = paired(curves([[0.5, 0.5, 0.5]] * 2 + [[0.5, 0.5, 0.52]], [[0.5, 0.7, 0.8]] * 3))
    assert "random beats uncertainty" in verdict("accuracy", worse, "")
    one = paired(curves([[0.5, 0.9]], [[0.5, 0.6]]))
    assert "no claim" in verdict("accuracy", one, "")
