"""Active learning without simulation: information gain, uncertainty, batch selection, splits,
the corrected paired tests."""

import math
import types

import numpy as np
import pytest
from support.machines import HandMachine

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.active import action_uncertainty, select_batch, split_pool
from experiments.active.acquire import (
    committee_of,
    dirichlet_information,
    information_gain_batch,
)
from experiments.active.pool import held_out
from experiments.active.stats import holm, paired_tests, reach, target
from experiments.evaluate.outcome import machine_outcome_readout, outcome_table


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
    with pytest.raises(ValueError, match="unknown strategy 'entropy'"):
        select_batch("entropy", np.zeros(3), np.arange(3), 1, np.random.default_rng(0))


def _cfg(initial=2, batch=2, rounds=2, frac=0.25, seed=0, split="pushes"):
    return types.SimpleNamespace(
        seed=seed,
        active=types.SimpleNamespace(
            initial_pushes=initial, batch_size=batch, rounds=rounds, split=split
        ),
        evaluation=types.SimpleNamespace(held_out_fraction=frac),
    )


def _actions(n, positions=(0, 1, 9, 10), speeds=1) -> mp.Actions:
    """A made-up pool of n actions over ``positions`` (front < 9 <= back) and ``speeds``."""
    return mp.Actions.from_list(
        [(positions[k % len(positions)], (k // len(positions)) % speeds, 60 + k) for k in range(n)]
    )


def test_split_is_fixed_per_seed_and_disjoint():
    acts = _actions(20)
    held, init = split_pool(acts, _cfg(), seed=3)
    held2, init2 = split_pool(acts, _cfg(), seed=3)
    np.testing.assert_array_equal(held, held2)
    np.testing.assert_array_equal(init, init2)
    assert len(held) == 5 and len(init) == 2 and not set(held) & set(init)
    assert not np.array_equal(split_pool(acts, _cfg(), seed=4)[0], held)
    with pytest.raises(
        ValueError, match=r"active.initial_pushes \+ active.rounds \* active.batch_size"
    ):
        split_pool(_actions(8), _cfg(initial=4, batch=2, rounds=2), seed=0)


def test_start_position_split_holds_out_every_push_of_its_positions():
    acts = _actions(40, positions=(0, 1, 2, 3, 4, 9, 10, 11, 12, 13))
    start = np.asarray(acts.start_position)
    cfg = _cfg(frac=0.2, split="start_positions")
    held = held_out(acts, cfg, seed=1)
    pos = set(start[held].tolist())
    assert len(pos) == 2  # a fifth of the 10 start positions
    rest = np.setdiff1d(np.arange(40), held)
    assert not pos & set(start[rest].tolist())  # unseen starts: no training push has them
    others = {frozenset(start[held_out(acts, cfg, seed=s)].tolist()) for s in range(6)}
    assert len(others) > 1  # the held-out positions change with the seed
    with pytest.raises(ValueError, match="unknown kind 'angles'"):
        held_out(acts, _cfg(split="angles"), seed=0)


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
    q = machine.quantize(finals)
    table = outcome_table(np.eye(3)[q], np.array([2, 2, 2, 0, 1]), 4)
    np.testing.assert_array_equal(table, [[0, 0, 1, 0], [0.5, 0.5, 0, 0], [0, 0, 0, 0]])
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
    given = cx.predict(machine, starts, inputs, pose=False, unseen="no_mass")
    np.testing.assert_array_equal(
        action_uncertainty(machine, starts, inputs, table, None, given), u
    )


def test_action_uncertainty_over_the_labels_shown():
    """Under the "label_set" readout the outcome term reads (final state, labels shown): two
    courses that end in one state part by the labels they showed."""
    machine = HandMachine(
        rows=[(0, 0, 1, 0, 4), (1, 0, 1, 1, 2), (1, 0, 3, 1, 2)],
        vectors={0: [[-1.0, 0.0]], 1: [[1.0, 0.0]]},
        n_outputs=5,
        n_inputs=2,
    )
    finals = np.array([[-1.0, 0.0]] * 3 + [[1.0, 0.0]] * 2)
    outputs = [np.array([1, 1])] * 3 + [np.array([1, 1, 1]), np.array([1, 3, 1])]
    outcomes = np.array([2, 2, 2, 0, 1])
    p_o, sets = machine_outcome_readout(machine, finals, outputs, outcomes, 4, "label_set")
    assert sets.masks == (0, 1 << 1, 1 << 3, (1 << 1) | (1 << 3)) and p_o.shape == (2 * sets.n, 4)
    starts = np.array([[-1.0, 0.0], [1.0, 0.0]])
    inputs = np.array([[0, 0, -1], [0, 0, 0]])
    u = action_uncertainty(machine, starts, inputs, p_o, sets)
    given = cx.predict(machine, starts, inputs, pose=False, unseen="no_mass")
    np.testing.assert_array_equal(action_uncertainty(machine, starts, inputs, p_o, sets, given), u)
    # q0: y1 twice, labels {1}, outcome 2 surely. q1, three steps of y1 or y3: {1} 1/8 -> outcome
    # 0, {1, 3} 3/4 -> outcome 1, {3} 1/8 (no training push ends with it: counted as unknown).
    h = -(1 / 7) * math.log(1 / 7) - (6 / 7) * math.log(6 / 7)
    assert u[0] == 0.0
    assert u[1] == pytest.approx(math.log(2) + 7 / 8 * h + 1 / 8 * math.log(4))
    p_f, none = machine_outcome_readout(machine, finals, outputs, outcomes, 4, "final_state")
    assert none is None
    u_f = action_uncertainty(machine, starts, inputs, p_f)
    assert u_f[1] == pytest.approx(2 * math.log(2))  # the final state alone: two outcomes


def _curves(per_seed: dict[str, list[list[float]]], n_pushes=(2, 4, 6)) -> dict:
    return {
        s: {"n_pushes": list(n_pushes), "mean": np.mean(v, axis=0).tolist(), "per_seed": v}
        for s, v in per_seed.items()
    }


def test_holm_adjusts_step_down_and_keeps_order():
    adj = holm([0.01, 0.04, 0.03, math.nan, 0.5])
    # 4 tests: 0.01 * 4, then max(0.04, 0.03 * 3) = 0.09, max(0.09, 0.04 * 2), 0.5 * 1
    assert adj[0] == pytest.approx(0.04) and adj[2] == pytest.approx(0.09)
    assert adj[1] == pytest.approx(0.09) and adj[4] == pytest.approx(0.5)
    assert math.isnan(adj[3])


def test_paired_tests_beat_only_at_corrected_p_below_005():
    rng = np.random.default_rng(0)
    base = rng.normal(0.5, 0.05, size=(10, 3))
    noise = rng.normal(0.0, 0.01, size=(10, 3))
    better = base + np.array([0.0, 0.05, 0.1]) + noise * np.array([0, 1, 1])
    c = _curves({"uncertainty": better.tolist(), "stratified": base.tolist()})
    rows = paired_tests(c, ["uncertainty"], "stratified")["uncertainty"]
    assert [r["n_pushes"] for r in rows] == [2, 4, 6]
    assert math.isnan(rows[0]["p"]) and not rows[0]["beats"]  # the shared first budget
    assert rows[2]["beats"] and rows[2]["p_holm"] < 1e-5 and rows[2]["better"] == 10
    assert rows[2]["p_holm"] >= rows[2]["p"]
    # 5 seeds, mean difference 3 standard errors: p ~ 0.04 alone, not after Holm over 4 tests
    d = np.array([1.0, -0.6, 1.4, 0.2, 1.5])
    d = (d - d.mean()) / d.std(ddof=1) + 3.0 / math.sqrt(5)
    u = (0.5 + 0.01 * d)[:, None] * np.ones((1, 3))
    r = 0.5 * np.ones((5, 3))
    c2 = _curves({"u": u.tolist(), "v": u.tolist(), "r": r.tolist()})
    out = paired_tests(c2, ["u", "v"], "r")
    assert out["u"][1]["p"] < 0.05 and out["u"][1]["p_holm"] > 0.05 and not out["u"][1]["beats"]
    worse = paired_tests(c, ["stratified"], "uncertainty")["stratified"][2]
    assert worse["loses"] and not worse["beats"]


def test_reach_and_the_target_are_worded_by_the_numbers():
    seeds = 6
    n = (6, 12, 18, 24)
    ramp = np.array([-3.0, -2.0, -1.5, -1.2])
    jitter = np.linspace(-0.01, 0.01, seeds)[:, None]
    gain = ramp + np.array([0, 1.0, 1.2, 1.3]) + jitter
    one = _curves(
        {"information_gain": gain.tolist(), "stratified": (ramp + 0 * jitter).tolist()}, n
    )
    r = reach(one)
    assert r["target"] == pytest.approx(-1.2) and r["final_pushes"] == 24
    assert r["strategies"]["information_gain"]["n_pushes"] == 12  # -1.0 >= -1.2 already at 12
    assert r["strategies"]["stratified"]["n_pushes"] == 24
    rare_up = _curves(
        {"information_gain": gain.tolist(), "stratified": (ramp + 0 * jitter).tolist()}, n
    )
    rare_flat = _curves(
        {"information_gain": (ramp + jitter).tolist(), "stratified": (ramp + jitter).tolist()}, n
    )
    ig = ["information_gain"]
    tests = {
        "one_step_log_likelihood": paired_tests(one, ig, "stratified"),
        "rare_outcome_log_likelihood": paired_tests(rare_up, ig, "stratified"),
    }
    words = target(one, tests, {"one_step_log_likelihood": r})
    assert "**met**" in words["target"] and "50% fewer" in words["target"]
    assert (
        "beats at 12, 18, 24 pushes"
        in words["information_gain vs stratified: one_step_log_likelihood"]
    )
    # without a corrected win on the rare outcomes the target is not met
    tests["rare_outcome_log_likelihood"] = paired_tests(rare_flat, ig, "stratified")
    words = target(one, tests, {"one_step_log_likelihood": r})["target"]
    assert "**not met**" in words and "does not beat it on the rare-outcome" in words
    # the reference's final no better than the shared start: reached "at once" is no saving
    down = {
        s: {**c, "mean": c["mean"][::-1], "per_seed": [v[::-1] for v in c["per_seed"]]}
        for s, c in one.items()
    }
    tests["rare_outcome_log_likelihood"] = paired_tests(rare_up, ig, "stratified")
    words = target(down, tests, {"one_step_log_likelihood": reach(down)})["target"]
    assert "**not met**" in words and "no saving" in words


def _two_state_machine():
    """q0 at x < 0: x0 -> y1 (7 times) or y2 (once); q1 at x > 0: x0 -> y1 or y3 (1 + 1)."""
    return HandMachine(
        rows=[(0, 0, 1, 0, 7), (0, 0, 2, 0, 1), (1, 0, 1, 1, 1), (1, 0, 3, 1, 1)],
        vectors={0: [[-1.0, 0.0]], 1: [[1.0, 0.0]]},
        n_outputs=5,
        n_inputs=3,
    )


class _Seqs:
    """The Sequences fields the committee reads (states [T + 1, D], inputs [T], outputs [T])."""

    def __init__(self, states, inputs, outputs):
        self.states, self.inputs, self.outputs = states, inputs, outputs

    def __len__(self):
        return len(self.states)


def _train(machine, starts, inputs) -> _Seqs:
    """Training pushes that stay in their start state and reproduce the machine's counts."""
    states, ins, outs = [], [], []
    rows = machine.transitions
    for s, xs in zip(starts, inputs, strict=True):
        q = int(machine.quantize(np.asarray([s]))[0])
        at = np.flatnonzero((rows.q == q) & (rows.x == xs[0]))
        states.append(np.asarray([s] * (len(xs) + 1), np.float64))
        ins.append(np.asarray(xs, np.int64))
        outs.append(np.repeat(rows.y[at], rows.count[at])[: len(xs)])
    return _Seqs(states, ins, outs)


def test_dirichlet_information_is_the_one_draw_mutual_information():
    # Dirichlet(1, 1): I = ln 2 - psi(3) + psi(2) = ln 2 - 1/2
    i = dirichlet_information(np.array([0.5, 0.5]), np.array([0, 0]), np.array([2.0]))
    assert i[0] == pytest.approx(math.log(2) - 0.5)
    # more pseudo-counts -> less to learn; a point mass -> nothing
    m = np.array([0.5, 0.5, 0.5, 0.5, 1.0])
    g = dirichlet_information(m, np.array([0, 0, 1, 1, 2]), np.array([2.0, 20.0, 3.0]))
    assert g[0] > g[1] > 0 and g[2] == pytest.approx(0.0)


def test_information_gain_ranks_unseen_pairs_by_their_backoff_prior():
    """An unseen pair of a deterministic state gains less than one of a noisy state (the prior
    is the state's back-off distribution, not "maximal"), and a batch spreads its picks."""
    machine = _two_state_machine()
    # training: 8 steps of q0 with x0, 2 steps of q1 with x0 (as the machine's rows)
    train = _train(machine, [[-1.0, 0.0], [1.0, 0.0]], [[0] * 8, [0, 0]])
    starts = np.array([[-1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]])
    inputs = np.array([[1, -1], [1, -1], [0, -1], [1, -1]])  # unseen x1 at q0 / q1, seen x0 at q0
    com = committee_of(
        machine,
        train,
        starts,
        inputs,
        np.array([2, 2]),
        4,
        5,
        members=1,
        alpha0=1.0,
        gen=np.random.default_rng(0),
    )
    g = com.gains()
    assert g[1] > g[0] > 0  # noisy q1's unseen pair above nearly deterministic q0's
    assert g[0] > g[2]  # q0's seen pair (8 draws) below its unseen one
    assert g[1] == pytest.approx(g[3])  # candidates 1 and 3: the same action
    strata = np.array([[0, 0], [1, 0], [0, 0], [1, 0]])
    picks, gains = information_gain_batch(
        com,
        np.array([10, 11, 12, 13]),
        2,
        np.random.default_rng(0),
        strata=strata,
        taken=np.zeros((0, 2), np.int64),
    )
    assert picks[0] in (11, 13) and gains[0] == pytest.approx(g[1])
    # the copy of the first pick lost its lead: the second pick is another action
    assert picks[1] not in (11, 13), picks
    with pytest.raises(ValueError, match="select_batch: unknown strategy 'information_gain'"):
        select_batch("information_gain", None, np.arange(3), 1, np.random.default_rng(0))


def test_farthest_point_picks_the_emptiest_action_region_first():
    feats = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0], [5.1, 5.0], [2.0, 2.0]])
    cand = np.arange(20, 25)
    picks = select_batch(
        "farthest",
        None,
        cand,
        2,
        np.random.default_rng(0),
        features=feats,
        taken_features=np.array([[0.0, 0.1]]),
    )
    assert picks[0] in (22, 23)  # the far pair
    assert picks[1] == 24  # then the middle, not the far pair's twin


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
    acts = _actions(30, positions=(0, 1, 2, 9, 10), speeds=3)
    speeds = np.asarray(acts.speed)
    held, init = split_pool(acts, _cfg(initial=3, batch=3, rounds=2, frac=0.2), 1, speeds)
    assert sorted(speeds[init].tolist()) == [0, 1, 2] and not set(held) & set(init)
    with pytest.raises(ValueError, match=r"active.initial_pushes=2: .* multiple of the pool's 3"):
        split_pool(acts, _cfg(initial=2, batch=3, rounds=2), 1, speeds)


def test_rare_outcome_log_likelihood_scores_only_the_rare_pushes_smoothed():
    from experiments.active.loop import rare_outcome_log_likelihood
    from experiments.evaluate import Prediction

    probs = np.array([[[0.5, 0.5, 0.0, 0.0]], [[0.0, 0.0, 0.8, 0.2]], [[0.0, 0.0, 0.0, 0.0]]])
    fallback = np.full((3, 1, 4), 0.25)
    targets = np.array([[0], [2], [3]])  # a common outcome, then two rare ones
    pred = Prediction("m", "outcome", None, probs, fallback, targets, 2)
    ll, n = rare_outcome_log_likelihood(pred, 0.5, np.array([2, 3]))
    # push 1: 0.5 * 0.8 + 0.5 * 0.25; push 2 has no mass: the fallback 0.25
    assert n == 2 and ll == pytest.approx((math.log(0.525) + math.log(0.25)) / 2)
    raw, _ = rare_outcome_log_likelihood(pred, math.nan, np.array([2, 3]))
    assert raw == pytest.approx((math.log(0.8) + math.log(0.25)) / 2)
    assert math.isnan(rare_outcome_log_likelihood(pred, 0.5, np.array([1]))[0])


def test_the_band_is_the_t_interval_of_the_mean_over_the_seeds_with_a_value():
    from scipy import stats

    from experiments.active.stats import curves_of
    from experiments.report.active import band_halfwidth, metric_label

    vals = [[0.1, 1.0], [0.2, math.nan], [0.6, 3.0]]  # 3 seeds, 2 budgets; one seed lacks one
    recs = [
        [{"n_pushes": n, "metrics": {"m": v}} for n, v in zip((4, 8), seed, strict=True)]
        for seed in vals
    ]
    c = curves_of({"random": recs}, "m")["random"]
    sd0 = np.std([0.1, 0.2, 0.6], ddof=1)
    assert band_halfwidth(c) == pytest.approx(
        [
            stats.t.ppf(0.975, 2) * sd0 / math.sqrt(3),
            stats.t.ppf(0.975, 1) * math.sqrt(2) / math.sqrt(2),
        ]
    )
    one = curves_of({"random": recs[:1]}, "m")["random"]
    assert band_halfwidth(one).tolist() == [0.0, 0.0]  # one seed: no interval
    assert metric_label("rare_outcome_log_likelihood", 5).endswith("(nats/push)")
    assert metric_label("outcome_log_likelihood", 5).endswith("(nats/push)")
