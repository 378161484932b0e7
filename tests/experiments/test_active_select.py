"""Active learning without simulation: uncertainty, batch selection, splits, the paired tests."""

import math
import types

import numpy as np
import pytest
from support.machines import HandMachine

from experiments.active import action_uncertainty, select_batch, split_pool
from experiments.active.acquire import outcome_table
from experiments.active.stats import paired_tests, reach, target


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


def test_stratified_takes_every_cell_once_before_any_repeat():
    # candidates: 3 start positions x 2 speeds, two of each cell; (0, 0) is already trained on
    strata = np.array([(p, v) for p in range(3) for v in range(2)] * 2)
    cand = np.arange(100, 100 + len(strata))
    taken = np.array([[0, 0]])
    picks = select_batch(
        "stratified", None, cand, 6, np.random.default_rng(1), strata=strata, taken=taken
    )
    cells = [tuple(strata[c - 100]) for c in picks]
    assert set(cells[:5]) == {(0, 1), (1, 0), (1, 1), (2, 0), (2, 1)}  # the 5 untaken cells
    assert len(set(cells[:5])) == 5 and cells[5] == (0, 0)  # only then a repeat
    again = select_batch(
        "stratified", None, cand, 6, np.random.default_rng(1), strata=strata, taken=taken
    )
    np.testing.assert_array_equal(picks, again)
    with pytest.raises(ValueError, match="strata"):
        select_batch("stratified", None, cand, 1, np.random.default_rng(0))


def test_action_uncertainty_rule():
    """U = mean per-step output entropy + outcome entropy, unobserved counted as maximal."""
    # q0 at x<0: x0 -> y1, q0 (deterministic); q1 at x>0: x0 -> y1 or y3 (equal), q1; q2 far away.
    machine = HandMachine(
        rows=[(0, 0, 1, 0, 4), (1, 0, 1, 1, 2), (1, 0, 3, 1, 2), (2, 0, 0, 2, 1)],
        vectors={0: [[-1.0, 0.0]], 1: [[1.0, 0.0]], 2: [[0.0, 9.0]]},
        n_outputs=5,
        n_inputs=2,
    )
    # outcome counts of training pushes ending in q0: 3 x class 2; in q1: class 0 and class 1
    finals = np.array([[-1.0, 0.0]] * 3 + [[1.0, 0.0]] * 2)
    table = outcome_table(machine, finals, np.array([2, 2, 2, 0, 1]), 4)
    np.testing.assert_array_equal(table, [[0, 0, 3, 0], [1, 1, 0, 0], [0, 0, 0, 0]])
    starts = np.array([[-1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, 9.0]])
    inputs = np.array([[0, 0, -1], [1, 1, 1], [0, 0, 0], [0, 0, 0]])
    u = action_uncertainty(machine, starts, inputs, table)
    log_y, log_o = math.log(5), math.log(4)
    assert u[0] == 0.0  # covered and deterministic: outputs and outcome known
    assert u[1] == pytest.approx(log_y + log_o)  # unseen symbol: no mass from the first step
    assert u[2] == pytest.approx(math.log(2) + math.log(2))  # two outputs, two outcomes
    assert u[3] == pytest.approx(0.0 + log_o)  # outputs known, final state not in the table
    with pytest.raises(ValueError, match="no input step"):
        action_uncertainty(machine, starts[:1], np.array([[-1, -1]]), table)


def _curves(per_seed: dict[str, list[list[float]]], n_pushes=(2, 4, 6)) -> dict:
    return {
        s: {"n_pushes": list(n_pushes), "mean": np.mean(v, axis=0).tolist(), "per_seed": v}
        for s, v in per_seed.items()
    }


def test_paired_tests_beat_only_at_p_below_005():
    rng = np.random.default_rng(0)
    base = rng.normal(0.5, 0.05, size=(10, 3))
    noise = rng.normal(0.0, 0.01, size=(10, 3))
    better = base + np.array([0.0, 0.05, 0.1]) + noise * np.array([0, 1, 1])
    c = _curves({"uncertainty": better.tolist(), "random": base.tolist()})
    rows = paired_tests(c, "uncertainty", "random")
    assert [r["n_pushes"] for r in rows] == [2, 4, 6]
    assert rows[0]["p"] == 1.0 and not rows[0]["beats"]  # shared round 0: difference 0
    assert rows[2]["beats"] and rows[2]["p"] < 1e-6 and rows[2]["better"] == 10
    # the case: 5 seeds, mean difference 2.3 standard errors -> p ~ 0.08: no "beats"
    d = np.array([1.0, -0.6, 1.4, 0.2, 1.5])
    d = (d - d.mean()) / d.std(ddof=1)  # sd 1, mean 0
    d = d + 2.3 / math.sqrt(5)  # mean = 2.3 SE
    u = (0.5 + 0.01 * d)[:, None] * np.ones((1, 2))
    r = 0.5 * np.ones((5, 2))
    two_se = paired_tests(_curves({"u": u.tolist(), "r": r.tolist()}, (2, 4)), "u", "r")[1]
    assert 0.05 < two_se["p"] < 0.1 and not two_se["beats"] and two_se["better"] >= 4
    worse = paired_tests(c, "random", "uncertainty")[2]
    assert worse["loses"] and not worse["beats"]


def test_reach_and_the_target_are_worded_by_the_numbers():
    seeds = 6
    ramp = np.array([-3.0, -2.0, -1.5, -1.2])
    jitter = np.linspace(-0.01, 0.01, seeds)[:, None]
    curves = {
        "uncertainty": _curves(
            {"uncertainty": (ramp + np.array([0, 1.0, 1.2, 1.3]) + jitter).tolist()},
            (6, 12, 18, 24),
        )["uncertainty"],
        "random": _curves({"random": (ramp + 0 * jitter).tolist()}, (6, 12, 18, 24))["random"],
        "stratified": _curves({"s": (ramp + 0.4 + 0 * jitter).tolist()}, (6, 12, 18, 24))["s"],
    }
    r = reach(curves)
    assert r["target"] == pytest.approx(-1.2) and r["final_pushes"] == 24
    assert r["strategies"]["uncertainty"]["n_pushes"] == 12  # -1.0 >= -1.2 already at 12
    assert r["strategies"]["random"]["n_pushes"] == 24
    assert r["strategies"]["stratified"]["fewer"] == pytest.approx(0.25)  # 18 of 24
    tests = {
        "uncertainty vs random": {
            "one_step_log_likelihood": paired_tests(curves, "uncertainty", "random")
        },
        "uncertainty vs stratified": {
            "one_step_log_likelihood": paired_tests(curves, "uncertainty", "stratified")
        },
    }
    words = target(curves, tests, {"one_step_log_likelihood": r})
    assert "**met**" in words["target"] and "50% fewer" in words["target"]
    assert "beats at 12, 18, 24 pushes" in words["uncertainty vs random: one_step_log_likelihood"]
    # without a significant win over stratified random the target is not met
    flat = {**curves, "stratified": curves["uncertainty"]}
    tests["uncertainty vs stratified"]["one_step_log_likelihood"] = paired_tests(
        flat, "uncertainty", "stratified"
    )
    assert "**not met**" in target(flat, tests, {"one_step_log_likelihood": r})["target"]
    # random's final no better than the shared start: reached "at once" is no saving
    down = {
        s: {**c, "mean": c["mean"][::-1], "per_seed": [v[::-1] for v in c["per_seed"]]}
        for s, c in curves.items()
    }
    tests["uncertainty vs stratified"]["one_step_log_likelihood"] = paired_tests(
        down, "uncertainty", "stratified"
    )
    words = target(down, tests, {"one_step_log_likelihood": reach(down)})["target"]
    assert "**not met**" in words and "no saving" in words


def test_balanced_speeds_give_every_strategy_the_same_speed_shares():
    """balance_speeds: equal shares of each speed in the initial pushes and in every batch."""
    strata = np.array([(p, v) for p in range(6) for v in range(3)])  # 18 candidates
    cand = np.arange(len(strata))
    u = np.linspace(0.0, 1.0, len(cand))  # the slow speed never has the highest alone
    for strategy in ("uncertainty", "random", "stratified"):
        picks = select_batch(
            strategy,
            u if strategy == "uncertainty" else None,
            cand,
            6,
            np.random.default_rng(2),
            strata=strata,
            taken=np.zeros((0, 2), np.int64),
            balance=True,
        )
        assert sorted(strata[picks, 1].tolist()) == [0, 0, 1, 1, 2, 2], strategy
        if strategy == "uncertainty":  # the top two of each speed
            for v in range(3):
                of_v = cand[strata[:, 1] == v]
                assert set(picks[strata[picks, 1] == v]) == set(of_v[-2:])
    with pytest.raises(ValueError, match="multiple of the 3 speeds"):
        select_batch("random", None, cand, 4, np.random.default_rng(0), strata=strata, balance=True)
    speeds = np.arange(30) % 3
    held, init = split_pool(30, _cfg(initial=3, batch=3, rounds=2, frac=0.2), 1, speeds)
    assert sorted(speeds[init].tolist()) == [0, 1, 2] and not set(held) & set(init)
    with pytest.raises(ValueError, match=r"active.initial_pushes=2: .* multiple of the pool's 3"):
        split_pool(30, _cfg(initial=2, batch=3, rounds=2), 1, speeds)
