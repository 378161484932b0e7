"""The peers (IOAlergia swept, a recurrent network) on the smoke run's folds, scored
in every mode by the one evaluation, the comparison table, the CLI and the [compare] config."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from support.cli import SMOKE

import mjx_polyflap as mp
from experiments import load_config
from experiments.cli import main as cli_main
from experiments.config import CompareConfig, ConfigError, RecurrentConfig
from experiments.evaluate import (
    METHOD_MACHINE,
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    FoldScore,
    aggregate,
    baseline_predictions,
    compare_predictions,
    fold_data,
    fold_scores,
)
from experiments.report.compare import compare_markdown

pytest.importorskip("aalpy")
pytest.importorskip("flax")

# A tiny network, a few epochs: the test checks the wiring, not the network's skill. The GRU
# cell here (the LSTM is test_recurrent's): its one compiled fit serves both the peer's wiring
# and the GRU's parameter count below.
TINY = RecurrentConfig(cell="gru", hidden=4, max_epochs=2, patience=2, batch_size=4)


@pytest.fixture(scope="module")
def fold0(smoke):
    """(config with both peers, FoldData of fold 0 of the smoke run, its peers' predictions)."""
    _, out, _ = smoke
    ds = mp.load_dataset(out / "dataset.npz")
    ev = json.loads((out / "events.json").read_text())
    cfg = load_config(SMOKE, ["compare.recurrent=true"])
    cfg = dataclasses.replace(cfg, compare=dataclasses.replace(cfg.compare, network=TINY))
    held = np.asarray(ev["folds"][0])
    fd, _ = fold_data(ds, cfg, np.setdiff1d(np.arange(len(ds.actions)), held), held)
    return cfg, fd, compare_predictions(cfg, fd)


@pytest.mark.slow
def test_every_mode_of_both_peers_is_scored_on_the_test_pushes(fold0):
    cfg, fd, preds = fold0
    horizons = [h for h in cfg.evaluation.horizons if h <= fd.test.padded_outputs().shape[1]]
    want = {(MODE_ONE_STEP, None), (MODE_FILTERED, None), (MODE_OPEN_LOOP, None)}
    want |= {(MODE_OUTCOME, None), (MODE_FORECAST, None)} | {(MODE_FORECAST, h) for h in horizons}
    for method in ("ioalergia", "gru"):
        got = {(p.mode, p.horizon) for p in preds if p.method == method}
        assert got == want, method
    scores = fold_scores(preds)
    n_test_steps = fd.test.n_steps
    for s in scores:
        assert 0.0 <= s.accuracy <= 1.0 and s.log_likelihood <= 0.0, s
        assert 0.0 <= s.no_mass_fraction <= 1.0
        if s.mode in (MODE_ONE_STEP, MODE_FILTERED, MODE_OPEN_LOOP):
            assert s.n_steps == n_test_steps
        if s.mode == MODE_OUTCOME:
            assert s.n_steps == len(fd.test)
    gru = [s for s in scores if s.method == "gru"]
    assert all(s.no_mass_fraction == 0.0 for s in gru)  # a network always has mass
    # both peers bring their own inner-split prediction (IOAlergia: its chosen setting's; the
    # network: refitted on the inner split): every row gets a smoothing weight and a smoothed
    # log-likelihood
    for s in scores:
        assert 0.0 <= s.smoothing_weight <= 1.0, s
        assert math.isfinite(s.log_likelihood_smoothed) and s.log_likelihood_smoothed <= 0.0
    # GRU parameters: 3 gates x (input, recurrent, bias) + the head (test_recurrent's LSTM twin);
    # inputs = motor features, t/T, label one-hot, state vector, observed bit.
    h, y = TINY.hidden, fd.n_outputs
    n_in = fd.actions_train.shape[1] + 1 + y + fd.train.states[0].shape[1] + 1
    for s in gru:
        assert s.details["n_parameters"] == 3 * (n_in * h + h + h * h) + h * y + y
        assert s.details["epochs"] == TINY.max_epochs and s.details["train_seconds"] > 0
    for p in preds:
        if p.method == "gru" and p.mode != MODE_OUTCOME:
            live = p.targets >= 0
            np.testing.assert_allclose(p.probs.sum(-1)[live], 1.0, atol=1e-12)
    io = [s for s in scores if s.method == "ioalergia"]
    assert all(s.details["eps"] in cfg.compare.eps_values for s in io)


@pytest.mark.slow
def test_ioalergia_choice_never_reads_the_test_pushes(fold0):
    """The (encoding, eps) per mode is chosen on the training pushes: scrambling the test
    pushes' labels changes the scores, not the choices; and the same data gives the same rows."""
    cfg, fd, preds = fold0
    aalpy_only = dataclasses.replace(cfg, compare=dataclasses.replace(cfg.compare, recurrent=False))
    rng = np.random.default_rng(0)
    scrambled = dataclasses.replace(
        fd,
        test=dataclasses.replace(
            fd.test, outputs=tuple(rng.integers(0, fd.n_outputs, len(y)) for y in fd.test.outputs)
        ),
    )

    def choice(ps):
        return {
            (p.mode, p.horizon): (dict(p.details)["eps"], dict(p.details)["encoding"])
            for p in ps
            if p.method == "ioalergia"
        }

    again = compare_predictions(aalpy_only, fd)
    assert choice(compare_predictions(aalpy_only, scrambled)) == choice(preds) == choice(again)
    first = [p for p in preds if p.method == "ioalergia"]
    for p, q in zip(first, again, strict=True):  # deterministic
        np.testing.assert_array_equal(p.probs, q.probs)


@pytest.mark.slow
def test_table_has_every_method_per_mode_and_the_paired_test(fold0, smoke):
    """The comparison table over two 'folds' (fold 0 scored twice, as a stand-in) has CrySSMEx's
    stored rows beside the peers and the baselines, with the verdict column."""
    _, fd, preds = fold0
    _, out, _ = smoke
    stored = json.loads((out / "folds" / "0" / "scores.json").read_text())
    machine = [FoldScore.from_dict(d) for d in stored if d["method"] == METHOD_MACHINE]
    fold = machine + fold_scores(baseline_predictions(fd, horizons=(1,)) + preds)
    md = compare_markdown(aggregate([fold, fold]), timings={"extract": 12.5})
    for row in (
        "| one step | **CrySSMEx** |",
        "| one step | AALpy IOAlergia |",
        "| one step | GRU |",
    ):
        assert row in md
    assert "| outcome | nearest neighbour |" in md and "12.5 (all pushes)" in md
    assert "never sees the poses" in md and "Where CrySSMEx wins and loses" in md
    # identical folds: every difference is constant, so equal rows tie (p = 1) and the others
    # have no variance to be tested by ("–", never a win or a loss)
    assert "tie (1.000)" in md and "| – |" in md
    table = md.split("Where CrySSMEx wins and loses")[0].split("|---|")[1]
    assert "**wins**" not in table and "loses" not in table
    assert "no significant win or loss in accuracy" in md and "than none" not in md


def test_cli_compare_prints_the_table_of_a_run(smoke, capsys):
    """`python -m experiments compare RUN_DIR` on a run without [compare]: IOAlergia computed on
    its folds beside the stored CrySSMEx rows."""
    _, out, _ = smoke
    assert cli_main(["compare", str(out), "--eps", "0.05", "0.5"]) == 0
    text = capsys.readouterr().out
    assert "| one step | **CrySSMEx** |" in text and "| open loop | AALpy IOAlergia |" in text


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("compare.eps=[0.0]", "eps"),
        ("compare.eps=[0.1, 0.1]", "eps"),
        ("compare.eps=[]", "eps"),
        ('compare.encodings=["time"]', "compare.encodings"),
        ("compare.selection_fraction=0.9", "selection_fraction"),
        ("compare.network.hidden=0", "hidden"),
        ('compare.network.cell="rnn"', "compare.network.cell"),
        ("compare.network.depth=2", "compare.network.depth"),
    ],
)
def test_bad_compare_config_names_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(SMOKE, [override])


def test_compare_config_eps_is_a_sweep_or_one_number():
    assert CompareConfig(eps=0.1).eps_values == (0.1,)
    assert CompareConfig(eps=[0.5, 0.05]).eps_values == (0.5, 0.05)
    c = load_config(SMOKE, ["compare.eps=[0.01, 0.1]", "compare.network.hidden=8"])
    assert c.compare.eps_values == (0.01, 0.1) and c.compare.network.hidden == 8
    assert not c.compare.recurrent and c.compare.aalpy
    assert math.isclose(c.compare.selection_fraction, 0.25)


def test_table_of_several_splits_pairs_each_with_its_own_machine_row(smoke):
    """A run with several results tables (a 1-fold "speeds" split beside the k folds of
    "pushes"): each mode's rows are paired with the machine's row of the same table."""
    from experiments.evaluate import Stat, records_of

    _, out, _ = smoke
    rows = records_of(json.loads((out / "evaluation.json").read_text()))

    def one_fold(r):
        stats = [f.name for f in dataclasses.fields(r) if isinstance(getattr(r, f.name), Stat)]
        cut = {k: Stat.of(getattr(r, k).folds[:1]) for k in stats}
        return dataclasses.replace(r, split="speeds", **cut)

    md = compare_markdown([*rows, *(one_fold(r) for r in rows)])
    assert "| pushes: one step | **CrySSMEx** |" in md
    assert "| speeds: one step | **CrySSMEx** |" in md
