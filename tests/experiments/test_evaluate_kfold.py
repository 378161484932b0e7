"""experiments.evaluate's k-fold table: every mode and baseline on a hand-made machine with known
answers, the fallback, the common-mass steps, the fold partition and the paired test."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.stats import ttest_rel
from support.machines import TwoStateMachine

import cryssmex_jax as cx
from experiments.evaluate import (
    BASE_MAJORITY,
    BASE_MARKOV,
    BASE_NEAREST,
    BASE_PER_SYMBOL,
    BASE_PERSISTENCE,
    METHOD_MACHINE,
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_NEXT_STATE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    PROB_FLOOR,
    EvalRecord,
    FoldData,
    FoldScore,
    Prediction,
    aggregate,
    baseline_predictions,
    fold_scores,
    kfold_split,
    machine_predictions,
    next_state_baselines,
    paired_p,
    selection_split,
    smoothing_weight,
    state_backoff,
)
from experiments.events import Sequences

N_OUT = 5
REST = 2  # the resting label's index, y_0


def _seqs(states, inputs, outputs):
    return Sequences(
        tuple(np.asarray(s, np.float64) for s in states),
        tuple(np.asarray(x, np.int64) for x in inputs),
        tuple(np.asarray(y, np.int64) for y in outputs),
        np.arange(len(inputs)),
    )


# Training pushes: every state quantizes to q0; x0 -> y2 always, x1 -> y4 always.
TRAIN = _seqs([np.zeros((4, 2)), np.zeros((3, 2))], [[0, 0, 1], [0, 1]], [[2, 2, 4], [2, 4]])
# Test push 0: Λ(s) = q0, q1, q1, q0; push 1 (for the outcome): inputs x0, x0.
TEST = _seqs(
    [[[-1.0, 0], [1.0, 0], [1.0, 0], [-1.0, 0]], [[-1.0, 0], [-1.0, 0], [-1.0, 0]]],
    [[0, 0, 1], [0, 0]],
    [[2, 1, 4], [2, 2]],
)


def _fold(test=TEST):
    return FoldData(
        train=TRAIN,
        test=test,
        outcome_train=np.array([1, 3]),
        outcome_test=np.array([3, 3])[: len(test)],
        actions_train=np.array([[0.0, 0.0], [1.0, 1.0]]),
        actions_test=np.array([[0.9, 1.0], [0.1, 0.0]])[: len(test)],
        n_outputs=N_OUT,
        n_outcomes=4,
        rest_output=REST,
    )


def _only_push0():
    return _fold(_seqs(TEST.states[:1], TEST.inputs[:1], TEST.outputs[:1]))


def _scores(preds):
    return {(s.method, s.mode, s.horizon): s for s in fold_scores(preds)}


def _all(filter_outputs=True, fd=None, backoff="none"):
    fd = _only_push0() if fd is None else fd
    m = TwoStateMachine()
    preds = machine_predictions(
        m, fd, horizons=(1, 2), filter_outputs=filter_outputs, backoff=backoff
    )
    preds += baseline_predictions(fd, horizons=(1, 2), backoff=backoff)
    preds += next_state_baselines(m, fd, backoff=backoff)
    return _scores(preds)


def test_one_step_and_next_state_known_answer():
    s = _all()
    one = s[METHOD_MACHINE, MODE_ONE_STEP, None]
    # step 1 (q0, x0): p(y2) = .75, right; step 2 (q1, x0): y1 surely, right; step 3 (q1, x1):
    # no mass -> per-symbol fallback of x1 (y4 in training), right.
    assert one.accuracy == 1.0 and one.no_mass_fraction == pytest.approx(1 / 3)
    assert one.log_likelihood == pytest.approx(math.log(0.75) / 3)
    nxt = s[METHOD_MACHINE, MODE_NEXT_STATE, None]
    # step 1: q' = q0 (.75) vs observed q1: wrong; step 2: q1 right; step 3: fallback
    # p(q' | x1) of the quantized training states = q0, observed q0: right.
    assert nxt.accuracy == pytest.approx(2 / 3)
    assert nxt.log_likelihood == pytest.approx(math.log(0.25) / 3)
    # persistence q' = Λ(s_t): q0, q1, q1 against q1, q1, q0
    assert s[BASE_PERSISTENCE, MODE_NEXT_STATE, None].accuracy == pytest.approx(1 / 3)


def test_output_baselines_known_answer_and_common_steps():
    s = _all()
    # persistence from y_0 = rest (y2): predicts 2, 2, 1 for 2, 1, 4
    per = s[BASE_PERSISTENCE, MODE_ONE_STEP, None]
    assert per.accuracy == pytest.approx(1 / 3) and per.no_mass_fraction == 0.0
    assert per.log_likelihood == pytest.approx(2 * math.log(PROB_FLOOR) / 3)
    # Markov p(y | x, y_prev) of training: (2, x0) -> 2 twice; (1, x1) unseen -> fallback y4
    mk = s[BASE_MARKOV, MODE_ONE_STEP, None]
    assert mk.accuracy == pytest.approx(2 / 3) and mk.no_mass_fraction == pytest.approx(1 / 3)
    assert s[BASE_PER_SYMBOL, MODE_ONE_STEP, None].accuracy == pytest.approx(2 / 3)
    maj = s[BASE_MAJORITY, MODE_ONE_STEP, None]  # training: y2 x3, y4 x2
    assert maj.log_likelihood == pytest.approx(
        (math.log(0.6) + math.log(PROB_FLOOR) + math.log(0.4)) / 3
    )
    # every method has mass on steps 1 and 2 only (the machine and Markov lack step 3)
    assert {v.n_common_steps for k, v in s.items() if k[1] == MODE_ONE_STEP} == {2}
    assert s[METHOD_MACHINE, MODE_ONE_STEP, None].accuracy_common == 1.0
    assert s[BASE_MARKOV, MODE_ONE_STEP, None].accuracy_common == pytest.approx(1 / 2)


def test_filtered_keeps_the_prior_where_it_excludes_the_observed_state():
    s = _all(filter_outputs=True)
    f = s[METHOD_MACHINE, MODE_FILTERED, None]
    # step 1 from q0, conditioned on y2 -> belief q0 only; before step 2 Λ(s_1) = q1 has no
    # prior mass -> the prior (q0) is kept: predicts y2 for y1 (p = 0, floor); conditioning on
    # y1 empties the belief; before step 3 it restarts at Λ(s_2) = q1: no mass -> fallback y4.
    assert f.accuracy == pytest.approx(2 / 3)
    assert f.log_likelihood == pytest.approx((math.log(0.75) + math.log(PROB_FLOOR)) / 3)
    assert f.details["prior_kept_fraction"] == pytest.approx(1 / 3)
    # without the outputs the prior after step 1 is (.75 q0, .25 q1): Λ(s_1) = q1 has mass ->
    # the belief collapses onto it, exactly the one-step prediction
    g = _all(filter_outputs=False)
    one = g[METHOD_MACHINE, MODE_ONE_STEP, None]
    gf = g[METHOD_MACHINE, MODE_FILTERED, None]
    assert (gf.accuracy, gf.log_likelihood) == (one.accuracy, one.log_likelihood)
    assert gf.details["prior_kept_fraction"] == 0.0


def test_forecast_and_open_loop_known_answer():
    s = _all()
    h1 = s[METHOD_MACHINE, MODE_FORECAST, 1]
    one = s[METHOD_MACHINE, MODE_ONE_STEP, None]
    assert (h1.accuracy, h1.log_likelihood, h1.n_steps) == (
        one.accuracy,
        one.log_likelihood,
        one.n_steps,
    )
    h2 = s[METHOD_MACHINE, MODE_FORECAST, 2]
    # from k = 0 (q0): y_2 ~ .5625 y2 + .25 y1 + .1875 y4 -> predicts y2 for y1, p(y1) = .25;
    # from k = 1 (q1): x0 then x1 -> no mass -> fallback y4 = y_3, right.
    assert h2.n_steps == 2 and h2.accuracy == pytest.approx(1 / 2)
    assert h2.log_likelihood == pytest.approx(math.log(0.25) / 2)
    assert h2.no_mass_fraction == pytest.approx(1 / 2)
    ol = s[METHOD_MACHINE, MODE_OPEN_LOOP, None]
    assert ol.accuracy == pytest.approx(2 / 3)
    assert ol.log_likelihood == pytest.approx((math.log(0.75) + math.log(0.25)) / 3)
    end = s[METHOD_MACHINE, MODE_FORECAST, None]
    assert end.n_steps == 3 + 2 + 1  # every (k, k + j) pair of the 3-step push
    # Markov rolled out: from k = 0 (rest y2) y_2 predicted y2 (is y1); from k = 1 (y2) y_3 = y4
    assert s[BASE_MARKOV, MODE_FORECAST, 2].accuracy == pytest.approx(1 / 2)


def test_outcome_known_answer():
    s = _all(fd=_fold())
    o = s[METHOD_MACHINE, MODE_OUTCOME, None]
    # push 0: the open loop loses its mass at step 3 -> fallback p(o | same input sequence as
    # training push 0) = outcome 1, wrong; push 1: final belief (.5625 q0, .4375 q1), only q0
    # ends a training push: p(o) = (0, .5, 0, .5) -> predicts 1 (tie), wrong, p(3) = .5.
    assert o.accuracy == 0.0 and o.no_mass_fraction == pytest.approx(1 / 2)
    assert o.log_likelihood == pytest.approx((math.log(PROB_FLOOR) + math.log(0.5)) / 2)
    nn = s[BASE_NEAREST, MODE_OUTCOME, None]  # push 0 nearest training push 1 (outcome 3) right
    assert nn.accuracy == pytest.approx(1 / 2)
    assert s[BASE_PER_SYMBOL, MODE_OUTCOME, None].accuracy == 0.0


def test_kfold_split_partitions_seeded():
    folds = kfold_split(11, 3, seed=4)
    assert sorted(np.concatenate(folds).tolist()) == list(range(11))
    assert sorted(len(f) for f in folds) == [3, 4, 4]
    assert all(np.all(np.diff(f) > 0) for f in folds)
    again = kfold_split(11, 3, seed=4)
    assert all(np.array_equal(a, b) for a, b in zip(folds, again, strict=True))
    assert not all(
        np.array_equal(a, b) for a, b in zip(folds, kfold_split(11, 3, seed=5), strict=True)
    )
    with pytest.raises(ValueError, match="folds"):
        kfold_split(3, 4, seed=0)


def _fs(method, acc, ll=-1.0):
    nan = math.nan
    return FoldScore(method, MODE_ONE_STEP, None, acc, ll, nan, nan, 0.0, 10, 0, 1)


def test_aggregate_tests_against_the_best_baseline():
    ours, maj, mk = [0.70, 0.80, 0.75, 0.90], [0.5, 0.6, 0.55, 0.5], [0.72, 0.70, 0.80, 0.81]
    folds = [
        [_fs(METHOD_MACHINE, a), _fs(BASE_MAJORITY, b), _fs(BASE_MARKOV, c)]
        for a, b, c in zip(ours, maj, mk, strict=True)
    ]
    rec = {r.method: r for r in aggregate(folds)}
    r = rec[METHOD_MACHINE]
    assert r.versus_accuracy == BASE_MARKOV  # the best baseline by mean accuracy
    assert r.p_accuracy == pytest.approx(ttest_rel(ours, mk).pvalue)
    assert r.accuracy.mean == pytest.approx(np.mean(ours))
    assert r.accuracy.sd == pytest.approx(np.std(ours, ddof=1))
    assert r.accuracy.folds == tuple(ours) and r.n_steps == 40
    assert rec[BASE_MARKOV].baseline and math.isnan(rec[BASE_MARKOV].p_accuracy)
    assert EvalRecord.from_dict(r.to_dict()) == r
    # a constant nonzero difference has no variance to test by: no p (not p = 0, "significant")
    assert math.isnan(paired_p([1.0, 2.0], [0.5, 1.5])) and paired_p([1.0, 2.0], [1.0, 2.0]) == 1.0
    assert math.isnan(paired_p([1.0], [0.0]))
    # equal up to rounding (fold means of equal counts): no scipy precision warning, p = 1
    assert paired_p([0.1 + 0.2, 0.3, 0.7], [0.3, 0.1 + 0.2, 0.7]) == 1.0


def test_evaluation_config_errors_name_the_key(tmp_path):
    from experiments.config import ConfigError, load_config

    p = tmp_path / "c.toml"
    for body, key in (
        ("folds = 1", "folds"),
        ("horizons = [5, 1]", "horizons"),
        ("horizons = [0]", "horizons"),
    ):
        p.write_text(f"[evaluation]\n{body}\n")
        with pytest.raises(ConfigError, match=rf"\[evaluation\].*{key}"):
            load_config(p)


def _pred(probs, fallback, targets, inner=None):
    """A one-push one-step Prediction [1, T, 2] of a method "m"."""
    return Prediction(
        "m",
        MODE_ONE_STEP,
        None,
        np.asarray(probs, np.float64)[None],
        np.asarray(fallback, np.float64)[None],
        np.asarray(targets, np.int64)[None],
        1,
        inner=inner,
    )


def test_smoothing_gives_a_zero_probability_output_a_finite_log_likelihood():
    # inner split: the method says y0 surely at 3 steps, truth y0, y0, y1; fallback (.5, .5):
    # mean ln(1 - λ/2) twice + ln(λ/2) -> slope -2/(2 - λ) + 1/λ = 0 at λ = 2/3
    inner = _pred([[1.0, 0.0]] * 3, [[0.5, 0.5]] * 3, [0, 0, 1])
    lam = smoothing_weight(inner)
    assert lam == pytest.approx(2 / 3, abs=1e-12)
    # test: step 0 has p(true y1) = 0 under the method; step 1 no mass (fallback); step 2
    # p = (.6, .4), fallback (0, 1): smoothing would move the argmax to the true y1
    test = _pred(
        [[1.0, 0.0], [0.0, 0.0], [0.6, 0.4]],
        [[0.5, 0.5], [0.25, 0.75], [0.0, 1.0]],
        [1, 1, 1],
        inner=inner,
    )
    (s,) = fold_scores([test])
    assert s.smoothing_weight == lam
    assert s.log_likelihood == pytest.approx(
        (math.log(PROB_FLOOR) + math.log(0.75) + math.log(0.4)) / 3
    )
    smoothed = (math.log(lam * 0.5) + math.log(0.75) + math.log((1 - lam) * 0.4 + lam)) / 3
    assert s.log_likelihood_smoothed == pytest.approx(smoothed)
    assert s.log_likelihood_smoothed > math.log(PROB_FLOOR) / 3 + 1.0  # the floor is gone
    assert s.accuracy == pytest.approx(1 / 3)  # of the unsmoothed distribution: step 1 only
    # without an inner split there is nothing to choose λ on: NaN, the raw score unchanged
    (raw,) = fold_scores([dataclasses.replace(test, inner=None)])
    assert math.isnan(raw.smoothing_weight) and math.isnan(raw.log_likelihood_smoothed)
    assert raw.log_likelihood == s.log_likelihood and raw.accuracy == s.accuracy


def test_smoothing_weight_at_the_ends():
    # every true output has p > 0 and the fallback is worse at each: no smoothing
    assert smoothing_weight(_pred([[0.9, 0.1]] * 2, [[0.5, 0.5]] * 2, [0, 0])) == 0.0
    # the method is always wrong and the fallback always right: λ = 1
    assert smoothing_weight(_pred([[1.0, 0.0]] * 2, [[0.2, 0.8]] * 2, [1, 1])) == 1.0
    # no step with mass, or method == fallback: λ does not matter -> 0
    assert smoothing_weight(_pred([[0.0, 0.0]], [[0.5, 0.5]], [0])) == 0.0
    assert smoothing_weight(_pred([[0.3, 0.7]], [[0.3, 0.7]], [1])) == 0.0


def test_selection_split_is_an_inner_partition():
    fit, sel = selection_split(20, 0.25, seed=3)
    assert len(sel) == 5 and sorted(np.concatenate([fit, sel]).tolist()) == list(range(20))
    again = selection_split(20, 0.25, seed=3)
    assert np.array_equal(fit, again[0]) and np.array_equal(sel, again[1])
    with pytest.raises(ValueError, match="at least 2"):
        selection_split(1, 0.25, seed=0)


def test_smoothing_weights_come_from_the_training_pushes_only(smoke, tmp_path):
    """Fold 0 of the smoke run rescored with its test pushes' labels scrambled: the scores move,
    not one smoothing weight λ does (each comes from the inner split of the training pushes;
    the inner machine is resumed from the run's checkpoints)."""
    import shutil

    import cryssmex_jax as cx
    import mjx_polyflap as mp
    from experiments.evaluate import fold_data, score_fold
    from experiments.events import Sequences
    from experiments.rundir import RunDir

    config, out, _ = smoke
    run = tmp_path / "run"
    shutil.copytree(out, run)
    ds = mp.load_dataset(run / "dataset.npz")
    held = np.asarray(json.loads((run / "events.json").read_text())["folds"][0], np.int64)
    fd, _ = fold_data(ds, config, np.setdiff1d(np.arange(len(ds.actions)), held), held)
    machine = cx.Machine.from_json((run / "folds" / "0" / "machine.json").read_text())
    stored = {
        FoldScore.from_dict(d).key: FoldScore.from_dict(d)
        for d in json.loads((run / "folds" / "0" / "scores.json").read_text())
    }
    rng = np.random.default_rng(0)
    labels = rng.permutation(np.concatenate(fd.test.outputs))
    cuts = np.cumsum([len(y) for y in fd.test.outputs])[:-1]
    scrambled = dataclasses.replace(
        fd,
        test=Sequences(
            fd.test.states, fd.test.inputs, tuple(np.split(labels, cuts)), fd.test.index
        ),
    )
    rescored = {s.key: s for s in score_fold(config, RunDir(run), "folds/0", machine, scrambled)}
    assert rescored.keys() == stored.keys()
    lam = {k: s.smoothing_weight for k, s in rescored.items()}
    assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in lam.values())
    assert any(0.0 < v < 1.0 for v in lam.values())  # interior optima: they depend on the data
    assert lam == {k: s.smoothing_weight for k, s in stored.items()}
    assert any(rescored[k].accuracy != stored[k].accuracy for k in stored)


def test_state_backoff_completes_unseen_pairs_from_the_state_rows():
    t = cx.Transitions.from_rows(
        [0, 0, 0, 1], [5, 5, 7, 5], [1, 2, 1, 0], [0, 1, 1, 1], [3, 1, 2, 4]
    )
    c = state_backoff(t, np.array([5, 7, 9]))
    rows = set(zip(*(a.tolist() for a in (c.q, c.x, c.y, c.next_q, c.count)), strict=True))
    # q0 on the unseen x9: its rows over x5 and x7 summed; q1 on x7 and x9: its one row
    new = {(0, 9, 1, 0, 3), (0, 9, 1, 1, 2), (0, 9, 2, 1, 1), (1, 7, 0, 1, 4), (1, 9, 0, 1, 4)}
    old = set(zip(*(a.tolist() for a in (t.q, t.x, t.y, t.next_q, t.count)), strict=True))
    assert rows == old | new
    # "product": the q0 rows on x9 weighted by p(y | x9) / p(y) of the training steps below
    # (x9 -> y2 once, y1 once; y1 3/4 and y2 1/4 overall: ratios 2/3 and 2)
    from experiments.evaluate.backoff import Lookup

    ratio = Lookup(np.array([5, 5, 9, 9]), np.array([1, 1, 1, 2]), 3)
    p = state_backoff(t, np.array([5, 7, 9]), ratio)
    at = (p.q == 0) & (p.x == 9)
    got = dict(
        zip(zip(p.y[at].tolist(), p.next_q[at].tolist(), strict=True), p.count[at], strict=True)
    )
    assert got == pytest.approx({(1, 0): 3 * 2 / 3, (1, 1): 2 * 2 / 3, (2, 1): 1 * 2.0})
    assert np.array_equal(p.count[(p.q == 0) & (p.x == 5)], [3, 1])  # seen rows unchanged


def test_backoff_known_answer():
    """The one-step query (q1, x1) of push 0 is an unseen pair (x1 and q1 are both seen)."""
    raw, st, pr = _all(), _all(backoff="state"), _all(backoff="product")
    one = (METHOD_MACHINE, MODE_ONE_STEP, None)
    assert raw[one].details == {"unseen_pair": 1 / 3, "unseen_state": 0.0, "unseen_symbol": 0.0}
    assert st[one].details == raw[one].details  # the cause is measured on the raw table
    # "state": q1's own rows say y1 surely; the truth is y4 -> wrong, floored, but with mass
    assert st[one].accuracy == pytest.approx(2 / 3) and st[one].no_mass_fraction == 0.0
    assert st[one].log_likelihood == pytest.approx((math.log(0.75) + math.log(PROB_FLOOR)) / 3)
    # "product": y1 weighted by p(y1 | x1) / p(y1) = 0 (training never has y1) -> no row left,
    # the shared per-symbol fallback predicts y4 (right)
    assert pr[one].accuracy == 1.0 and pr[one].no_mass_fraction == pytest.approx(1 / 3)
    # Markov's unseen (y1, x1) backs off to p(y | y_prev = y1): never a previous label in
    # training -> no state rows, no mass either way
    mk = (BASE_MARKOV, MODE_ONE_STEP, None)
    assert st[mk].no_mass_fraction == pytest.approx(1 / 3) == raw[mk].no_mass_fraction


def test_modes_filter_predicts_only_those_modes_with_the_same_values():
    """The report asks for three modes; what it gets must be what the evaluation scores (open loop
    from the k = 0 rows alone equals the forecast's k = 0 rows), and a typo must not pass."""
    fd, m = _fold(), TwoStateMachine()
    kw = {"horizons": (1, 2), "filter_outputs": True, "backoff": "product"}
    full = {
        (p.method, p.mode, p.horizon): p
        for p in machine_predictions(m, fd, **kw) + baseline_predictions(fd, horizons=(1, 2))
    }
    modes = (MODE_ONE_STEP, MODE_NEXT_STATE, MODE_OPEN_LOOP)
    some = machine_predictions(m, fd, modes=modes, **kw) + baseline_predictions(
        fd, horizons=(1, 2), modes=(MODE_ONE_STEP, MODE_OPEN_LOOP)
    )
    assert {p.mode for p in some} == set(modes)
    assert {(p.method, p.mode) for p in some if p.mode == MODE_NEXT_STATE} == {
        (METHOD_MACHINE, MODE_NEXT_STATE)
    }
    for p in some:
        ref = full[p.method, p.mode, p.horizon]
        np.testing.assert_array_equal(p.probs, ref.probs)
        np.testing.assert_array_equal(p.targets, ref.targets)
        np.testing.assert_array_equal(p.fallback, ref.fallback)
    with pytest.raises(ValueError, match="forcast"):
        machine_predictions(m, fd, modes=("forcast",), **kw)


def test_outcome_readout_reaches_the_machine_predictions():
    fd = _fold()
    kw = {"horizons": (), "filter_outputs": True, "modes": (MODE_OUTCOME,)}
    (pred,) = machine_predictions(TwoStateMachine(), fd, outcome="label_set", **kw)
    # Both training pushes end having shown the labels {2, 4}; the test pushes' open loops never
    # show label 4 (push 1: inputs x0 only) or lose their mass (push 0): no outcome row, no mass
    # (the final-state readout gives push 1 mass: test_outcome_known_answer).
    np.testing.assert_array_equal(pred.probs, 0.0)
    with pytest.raises(ValueError, match="readout 'bogus'"):
        machine_predictions(TwoStateMachine(), fd, outcome="bogus", **kw)
