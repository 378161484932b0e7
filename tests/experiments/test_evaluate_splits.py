"""experiments.evaluate's splits over unseen actions, the lookup baselines on a hand-made grid,
the inner split's independence of the test labels, the one score_fold every caller uses, and
study_fold.py's joint output symbols."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

import mjx_polyflap as mp
from experiments.config import ExperimentConfig
from experiments.evaluate import (
    BASE_NEAREST,
    LOOKUP_ACTION_TABLE,
    LOOKUP_PUSH_K1,
    LOOKUP_PUSH_K5,
    LOOKUP_STATE_K1,
    LOOKUP_STATE_K5,
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OUTCOME,
    FoldData,
    baseline_predictions,
    engine,
    lookup_predictions,
)
from experiments.evaluate.splits import (
    SPLIT_KINDS,
    fold_groups,
    inner_split,
    outer_folds,
    selection_split,
)
from experiments.events import Sequences
from experiments.rundir import RunDir

GRID = mp.Actions.from_list(itertools.product(range(18), range(3), range(60, 121, 6)))


@pytest.mark.parametrize("kind", SPLIT_KINDS)
@pytest.mark.parametrize("folds", [2, 3, 5])
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_no_held_out_push_or_group_reaches_training_or_the_inner_split(kind, folds, seed):
    n = len(GRID.angle)
    group = fold_groups(GRID, kind)
    parts = outer_folds(GRID, kind, folds, seed)
    held_all = np.concatenate([f.test for f in parts])
    if kind != "speeds":  # every push held out exactly once
        assert np.array_equal(np.sort(held_all), np.arange(n))
    for f in parts:
        train = np.setdiff1d(np.arange(n), f.test)
        assert not np.intersect1d(train, f.test).size
        if kind != "pushes":
            assert not np.intersect1d(group[train], group[f.test]).size
        if kind == "start_positions":
            held_pos = np.unique(GRID.start_position[f.test])
            assert (held_pos < 9).any() and (held_pos >= 9).any()
        fit, sel = inner_split(GRID, train, kind, 0.25, seed)
        assert len(fit) and len(sel)
        assert np.array_equal(np.sort(np.concatenate([fit, sel])), np.arange(len(train)))
        assert not np.intersect1d(train[fit], f.test).size
        assert not np.intersect1d(train[sel], f.test).size
        if kind == "pushes":
            expect = selection_split(len(train), 0.25, seed)
            assert all(np.array_equal(a, b) for a, b in zip((fit, sel), expect, strict=True))
        else:  # whole groups on each side
            assert not np.intersect1d(group[train[fit]], group[train[sel]]).size


def test_angle_bands_report_the_outer_bands_apart_and_speeds_hold_out_the_middle():
    bands = outer_folds(GRID, "angle_bands", 5, 0)
    tables = [f.table for f in bands]
    assert tables[0] == tables[-1] == "angle_extrapolation"
    assert set(tables[1:-1]) == {"angle_bands"}
    assert GRID.angle[bands[0].test].max() < GRID.angle[bands[1].test].min()
    (speed,) = outer_folds(GRID, "speeds", 5, 0)
    assert set(GRID.speed[speed.test]) == {1}


def test_start_positions_refuse_folds_that_cannot_mix_front_and_back():
    with pytest.raises(ValueError, match=r"evaluation\.folds"):
        outer_folds(GRID, "start_positions", 10, 0)


# --------------------------------------------------------------------------- lookups by hand


def _seqs(states, outputs):
    return Sequences(
        tuple(np.asarray(s, np.float64).reshape(-1, 1) for s in states),
        tuple(np.zeros(len(y), np.int64) for y in outputs),
        tuple(np.asarray(y, np.int64) for y in outputs),
        np.arange(len(outputs)),
    )


# Training pushes A, B, C, D; one test push T (3 labels over L = 3, outcomes over 2).
TRAIN = _seqs(
    [[0, 0, 0, 0], [1, 1, 1], [3, 3, 3, 3], [9, 9]],
    [[0, 1, 1], [1, 1], [2, 2, 2], [0]],
)
TEST = _seqs([[0.5, 3, 3, 3]], [[1, 0, 2]])
HAND = FoldData(
    train=TRAIN,
    test=TEST,
    outcome_train=np.array([0, 1, 1, 0]),
    outcome_test=np.array([0]),
    # T sits at 1 from A and at 1 + 4e-16 from B (a tie only within the tolerance)
    actions_train=np.array([[0.0, 0.0], [2.0000000000000004, 0.0], [5.0, 0.0], [10.0, 0.0]]),
    actions_test=np.array([[1.0, 0.0]]),
    n_outputs=3,
    n_outcomes=2,
    rest_output=0,
    # cells (position, speed, angle // 5): A, B, C share T's cell (60, 64, 63 -> 12), D does not
    grid_train=np.array([[0, 1, 60], [0, 1, 64], [0, 1, 63], [1, 1, 60]]),
    grid_test=np.array([[0, 1, 62]]),
)


def _rows(preds, method, mode, horizon=None):
    (p,) = [p for p in preds if (p.method, p.mode, p.horizon) == (method, mode, horizon)]
    return p.probs


def test_lookups_equal_the_hand_computed_votes():
    preds = lookup_predictions(HAND, horizons=(2,))
    third = 1 / 3
    # nearest push k = 1: A and B tied (B shorter: step 2 only A votes)
    np.testing.assert_allclose(
        _rows(preds, LOOKUP_PUSH_K1, MODE_ONE_STEP)[0], [[0.5, 0.5, 0], [0, 1, 0], [0, 1, 0]]
    )
    # k = 5 (all four): vote fractions, D votes at step 0 only
    np.testing.assert_allclose(
        _rows(preds, LOOKUP_PUSH_K5, MODE_ONE_STEP)[0],
        [[0.5, 0.25, 0.25], [0, 2 * third, third], [0, 0.5, 0.5]],
    )
    # the action table: A, B, C
    np.testing.assert_allclose(
        _rows(preds, LOOKUP_ACTION_TABLE, MODE_ONE_STEP)[0],
        [[third, third, third], [0, 2 * third, third], [0, 0.5, 0.5]],
    )
    # nearest state at the same step: s_0 = 0.5 ties A (0) and B (1); s_1 = s_2 = 3 is C's
    np.testing.assert_allclose(
        _rows(preds, LOOKUP_STATE_K1, MODE_ONE_STEP)[0], [[0.5, 0.5, 0], [0, 0, 1], [0, 0, 1]]
    )
    # k = 5 at step 1: A, B, C vote (D's push has no step 1 label)
    np.testing.assert_allclose(
        _rows(preds, LOOKUP_STATE_K5, MODE_ONE_STEP)[0][1], [0, 2 * third, third]
    )
    # forecast h = 2 from origin 0: the k = 1 push neighbours' step-1 labels; from the state
    # neighbours A, B at step 0 their labels at step 1
    fc = _rows(preds, LOOKUP_PUSH_K1, MODE_FORECAST, 2)
    np.testing.assert_allclose(fc[0, 0], [0, 1, 0])
    np.testing.assert_allclose(_rows(preds, LOOKUP_STATE_K1, MODE_FORECAST, 2)[0, 0], [0, 1, 0])
    # outcomes: k = 5 A0 B1 C1 D0; the table A0 B1 C1; the nearest-neighbour baseline A0 B1
    np.testing.assert_allclose(_rows(preds, LOOKUP_PUSH_K5, MODE_OUTCOME)[0, 0], [0.5, 0.5])
    np.testing.assert_allclose(
        _rows(preds, LOOKUP_ACTION_TABLE, MODE_OUTCOME)[0, 0], [third, 2 * third]
    )
    nn = _rows(baseline_predictions(HAND, horizons=(2,)), BASE_NEAREST, MODE_OUTCOME)
    np.testing.assert_allclose(nn[0, 0], [0.5, 0.5])


# --------------------------------------------------------------------------- inner split, λ


def _random_fold(rng, n_train=16, n_test=5):
    def seqs(n):
        lens = rng.integers(3, 7, n)
        return Sequences(
            tuple(rng.normal(size=(t + 1, 2)) for t in lens),
            tuple(rng.integers(0, 3, t) for t in lens),
            tuple(rng.integers(0, 3, t) for t in lens),
            np.arange(n),
        )

    return FoldData(
        train=seqs(n_train),
        test=seqs(n_test),
        outcome_train=rng.integers(0, 2, n_train),
        outcome_test=rng.integers(0, 2, n_test),
        actions_train=rng.normal(size=(n_train, 2)),
        actions_test=rng.normal(size=(n_test, 2)),
        n_outputs=3,
        n_outcomes=2,
        rest_output=0,
        grid_train=rng.integers(0, 3, (n_train, 3)),
        grid_test=rng.integers(0, 3, (n_test, 3)),
    )


def test_scrambled_test_labels_change_no_smoothing_weight(tmp_path):
    rng = np.random.default_rng(3)
    fd = _random_fold(rng)
    scrambled = dataclasses.replace(
        fd,
        test=dataclasses.replace(
            fd.test, outputs=tuple(rng.integers(0, 3, len(y)) for y in fd.test.outputs)
        ),
        outcome_test=1 - fd.outcome_test,
    )
    config = ExperimentConfig()
    rd = RunDir(tmp_path)
    a = engine.score_fold(config, rd, "fold", None, fd)
    b = engine.score_fold(config, rd, "fold", None, scrambled)
    assert [s.key for s in a] == [s.key for s in b]
    assert [s.smoothing_weight for s in a] == [s.smoothing_weight for s in b]
    assert [s.accuracy for s in a] != [s.accuracy for s in b]  # the scramble did reach the test
    assert not any(tmp_path.iterdir())  # without a machine nothing is written


# --------------------------------------------------------------------------- one score_fold


def test_every_caller_scores_through_the_one_score_fold(monkeypatch, tmp_path):
    import benchmarks.study_fold as study
    import experiments.report.forecasts as forecasts

    assert study.score_fold is engine.score_fold
    assert "experiments.stages" not in Path(forecasts.__file__).read_text()
    # compare's rescoring goes through engine.score_fold (looked up at call time)
    calls = []
    monkeypatch.setattr(engine, "score_fold", lambda *a, **k: calls.append(a) or [])
    monkeypatch.setattr(engine, "fold_data", lambda *a, **k: (None, None))
    ds = dataclasses.make_dataclass("D", ["actions"])(GRID)
    engine.rescore_peers(ExperimentConfig(), RunDir(tmp_path), ds, [[0, 1], [2, 3]])
    assert len(calls) == 2


def test_study_fold_joint_output_sums_back_to_the_label_machine(smoke):
    """``study_fold.py --joint-output``: the (label, X) symbols it extracts with, and the label
    machine it scores (X summed out of the transitions, counts split over X added back)."""
    import json

    import cryssmex_jax as cx
    from benchmarks.study_fold import joint_outputs, label_machine

    train = Sequences(
        states=(np.zeros((5, 1)), np.zeros((2, 1))),
        inputs=(np.zeros(4, np.int64), np.zeros(1, np.int64)),
        outputs=(np.array([0, 1, 2, 3]), np.array([4])),
        index=np.arange(2),
    )
    fd = dataclasses.make_dataclass("F", ["train", "outcome_train", "n_outcomes", "n_outputs"])(
        train, np.array([3, 1]), 4, 5
    )
    future, k = joint_outputs(fd, "future:2")
    assert k == 5 and [f.tolist() for f in future] == [[2, 8, 13, 18], [24]]
    outcome, k = joint_outputs(fd, "outcome")
    assert k == 4 and [o.tolist() for o in outcome] == [[3, 7, 11, 15], [17]]
    with pytest.raises(SystemExit, match="future:K"):
        joint_outputs(fd, "future:0")

    _, rd, _ = smoke
    machine = cx.Machine.from_json((rd / "machine.json").read_text())
    d = json.loads(machine.to_json())
    t = d["transitions"]
    rows = []  # every row's count split over X = 0, 1 (a count of 1 stays whole at X = 1)
    for q, x, y, nq, c in zip(t["q"], t["x"], t["y"], t["next_q"], t["count"], strict=True):
        rows += [(q, x, 2 * y, nq, c // 2)] if c // 2 else []
        rows += [(q, x, 2 * y + 1, nq, c - c // 2)]
    rows.sort()
    columns = np.asarray(rows, np.int64).T.tolist()
    d["transitions"] = dict(zip(("q", "x", "y", "next_q", "count"), columns, strict=True))
    d["n_outputs"] = 2 * machine.n_outputs
    joint = cx.Machine.from_json(json.dumps(d))
    assert label_machine(joint, 2, machine.n_outputs).to_json() == machine.to_json()


def test_study_committee_of_members_that_see_every_push_is_the_one_machine(smoke):
    """``study_committee.py``: members given every training push are the machine of all of them
    (the same extraction), so the committee's mean scores as that machine does; a member given
    part of the pushes keeps every test push."""
    from support.cli import SMOKE

    from benchmarks.study_committee import _part, main

    _, rd, _ = smoke
    args = [str(SMOKE), "--dataset", str(rd / "dataset.npz"), "--members", "2"]
    whole = main([*args, "--keep", "1.0"])
    assert whole["states_members"] == [whole["states_full"]] * 2
    assert whole["accuracy"]
    for row in whole["accuracy"].values():
        assert row["committee"] == row["full"] == row["committee_and_full"]
    fd = dataclasses.make_dataclass(
        "F",
        ["train", "test", "outcome_train", "actions_train", "grid_train", "inner"],
    )(
        Sequences(
            (np.zeros((2, 1)),) * 3,
            (np.zeros(1, np.int64),) * 3,
            (np.zeros(1, np.int64),) * 3,
            np.arange(3),
        ),
        "test",
        np.arange(3),
        np.eye(3),
        np.arange(9).reshape(3, 3),
        None,
    )
    part = _part(fd, np.array([2, 0]))
    assert part.test == "test" and part.train.index.tolist() == [2, 0]
    assert part.outcome_train.tolist() == [2, 0] and part.grid_train[:, 0].tolist() == [6, 0]


def test_study_forecast_crosses_the_cells_with_the_previous_output():
    """``study_forecast.py``'s "by y_t" row: state s_t becomes (Λ(s_t), y_t), y_0 the resting
    label, and the transitions are counted again between the crossed states."""
    from benchmarks.study_forecast import by_previous_output

    tr = Sequences(
        states=(np.zeros((4, 1)), np.zeros((2, 1))),
        inputs=(np.array([0, 1, 1]), np.array([0])),
        outputs=(np.array([2, 2, 0]), np.array([1])),
        index=np.arange(2),
    )
    q_tr = np.array([[0, 1, 1, 0], [0, 1, -1, -1]])  # Λ(s_t), -1 = padding
    table, crossed = by_previous_output(q_tr, tr, rest=2, n_y=3)
    assert crossed.tolist() == [[2, 5, 5, 0], [2, 4, -1, -1]]
    rows = np.stack([table.q, table.x, table.y, table.next_q, table.count], axis=1)
    assert sorted(rows.tolist()) == [
        [2, 0, 1, 4, 1],
        [2, 0, 2, 5, 1],
        [5, 1, 0, 0, 1],
        [5, 1, 2, 5, 1],
    ]


def test_study_forecast_draws_the_crossed_cells_toward_markov():
    """``study_forecast.py``'s "prior w" rows: a seen pair's rows become (n(c, x, y, c') + w ·
    p_M(y | x, y_c) · p(c' | c, x, y)) / (n + w); a label the pair never emitted goes where the
    training events of (x, y) went; w = 0 leaves the pair's own probabilities."""
    from benchmarks.study_forecast import by_previous_output, markov_prior

    tr = Sequences(  # two cells, one context (x = 0, y_t = 0): Markov p(y | 0, 0) = (2/3, 1/3)
        states=(np.zeros((2, 1)), np.zeros((2, 1)), np.zeros((2, 1))),
        inputs=(np.array([0]), np.array([0]), np.array([0])),
        outputs=(np.array([1]), np.array([0]), np.array([0])),
        index=np.arange(3),
    )
    q_tr = np.array([[0, 0], [1, 1], [1, 1]])
    counted, _ = by_previous_output(q_tr, tr, rest=0, n_y=2)

    def rows(t):
        return {
            (int(a), int(b), int(c), int(d)): float(w)
            for a, b, c, d, w in zip(t.q, t.x, t.y, t.next_q, t.count, strict=True)
        }

    assert rows(markov_prior(counted, tr, rest=0, n_y=2, weight=0.0)) == {
        (0, 0, 1, 1): 1.0,
        (2, 0, 0, 2): 1.0,
    }
    got = rows(markov_prior(counted, tr, rest=0, n_y=2, weight=3.0))
    want = {(0, 0, 0, 2): 0.5, (0, 0, 1, 1): 0.5, (2, 0, 0, 2): 0.8, (2, 0, 1, 1): 0.2}
    assert got.keys() == want.keys()
    np.testing.assert_allclose([got[k] for k in want], list(want.values()))


def test_study_forecast_takes_the_one_step_forecast_apart():
    """``study_forecast.py``'s one-step breakdown: accuracy where the label stays and where it
    changes, at seen and backed-off pairs, and from each previous label the predicted and true
    next labels (padding, target -1, left out)."""
    from benchmarks.study_forecast import one_step_breakdown

    pred = np.array([2, 0, 2, 1, 2, 0])
    prev = np.array([2, 2, 2, 1, 0, 2])
    target = np.array([2, 2, 1, 1, 2, -1])
    seen = np.array([True, True, True, False, False, True])
    out = one_step_breakdown(pred, prev, target, seen, n_y=3)
    assert out["label stays"] == {"share": 0.6, "accuracy": 2 / 3}  # steps 0, 1, 3
    assert out["label changes"] == {"share": 0.4, "accuracy": 0.5}  # steps 2, 4
    assert out["seen, stays"]["accuracy"] == 0.5 and out["backed off, stays"]["accuracy"] == 1.0
    assert out["seen, changes"]["accuracy"] == 0.0 and out["backed off, changes"]["accuracy"] == 1.0
    assert out["from"] == {
        0: {"predicted": [0, 0, 1], "true": [0, 0, 1]},
        1: {"predicted": [0, 1, 0], "true": [0, 1, 0]},
        2: {"predicted": [1, 0, 2], "true": [0, 1, 2]},
    }


def test_study_forecast_reads_a_runs_fold_machine_without_normalising_twice(smoke, tmp_path):
    """A run's fold machine.json carries its normaliser; ``study_forecast`` reads it for states
    that are normalised already, so it quantizes them as the machine without one does."""
    import cryssmex_jax as cx
    from benchmarks.study_forecast import fold_machine

    _, out, _ = smoke
    path = next(out.glob("folds/*/machine.json"))
    with_norm = cx.Machine.from_json(path.read_text())
    assert not with_norm.normalizer.is_identity
    bare = tmp_path / "bare.json"
    bare.write_text(with_norm.with_normalizer(None).to_json())
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, with_norm.dim))
    for p in (path, bare):
        np.testing.assert_array_equal(
            fold_machine(str(p)).quantize(v), with_norm.with_normalizer(None).quantize(v)
        )
    assert not np.allclose(with_norm.normalizer.apply(v), v)  # applied twice it moves them
