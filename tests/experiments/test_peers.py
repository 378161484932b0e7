"""experiments.peers: the protocol (a peer fits and predicts every mode), the registry owns the
keys and labels, the recurrent cell flag, a missing extra fails once on loading the config, and
folds of about one size share the recurrent network's compiled programs."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest
from support.cli import SMOKE

from experiments import load_config
from experiments.cli import main as cli_main
from experiments.config import CompareConfig, ConfigError, RecurrentConfig
from experiments.evaluate import (
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    FoldData,
    fold_scores,
    inner_fold,
    selection_split,
)
from experiments.events import Sequences
from experiments.peers import PEERS, Fitted, Peer, PeerSpec, Registry
from experiments.report.compare import compare_markdown

pytest.importorskip("aalpy")
pytest.importorskip("flax")

TINY = RecurrentConfig(hidden=4, max_epochs=2, patience=2, batch_size=4)
HORIZONS = (1, 3)


def _sequences(n: int, seed: int) -> Sequences:
    """Pushes of 5..8 steps: input = the time step, output = (t + k) mod 3 with k per push."""
    r = np.random.default_rng(seed)
    lengths = r.integers(5, 9, n)
    k = r.integers(0, 3, n)
    return Sequences(
        tuple(r.normal(size=(t + 1, 2)) for t in lengths),
        tuple(np.arange(t, dtype=np.int64) for t in lengths),
        tuple((np.arange(t) + kk) % 3 for t, kk in zip(lengths, k, strict=True)),
        np.arange(n),
    )


def _fold(n_train: int, n_test: int, seed: int = 0) -> FoldData:
    tr, te = _sequences(n_train, seed), _sequences(n_test, seed + 1)
    r = np.random.default_rng(seed + 2)
    return FoldData(
        train=tr,
        test=te,
        outcome_train=np.asarray([y[-1] % 2 for y in tr.outputs], np.int64),
        outcome_test=np.asarray([y[-1] % 2 for y in te.outputs], np.int64),
        actions_train=r.normal(size=(n_train, 5)),
        actions_test=r.normal(size=(n_test, 5)),
        n_outputs=3,
        n_outcomes=2,
        rest_output=0,
    )


def _inner(fd: FoldData) -> FoldData:
    return inner_fold(fd, *selection_split(len(fd.train), 0.25, 0))


CFG = CompareConfig(eps=(0.5, 2.0), encodings=("run", "constant"), network=TINY)


@pytest.mark.parametrize("key", ["ioalergia", "gru"])
def test_a_peer_fits_and_predicts_every_mode_with_its_inner_rows(key):
    fd = _fold(24, 8)
    peer = PEERS[key].build(CFG)
    assert isinstance(peer, Peer) and (peer.key, peer.label) == (key, PEERS[key].label)
    fitted = peer.fit(fd, inner=_inner(fd), seed=0)
    assert isinstance(fitted, Fitted)
    preds = fitted.predict(fd, horizons=HORIZONS, filter_outputs=True, backoff="none")
    want = {(m, None) for m in (MODE_ONE_STEP, MODE_FILTERED, MODE_OPEN_LOOP, MODE_OUTCOME)}
    want |= {(MODE_FORECAST, None)} | {(MODE_FORECAST, h) for h in HORIZONS}
    assert {(p.mode, p.horizon) for p in preds} == want
    assert all(p.method == key for p in preds)
    assert all(p.inner is not None and p.inner.method == key for p in preds)
    assert fitted.size >= 1 and fitted.learn_seconds > 0.0
    for s in fold_scores(preds):
        assert 0.0 <= s.accuracy <= 1.0 and s.log_likelihood <= 0.0, s
    n_test_steps = sum(len(y) for y in fd.test.outputs)
    one = next(p for p in preds if p.mode == MODE_ONE_STEP)
    assert int((one.targets >= 0).sum()) == n_test_steps


def test_the_registry_owns_keys_and_labels():
    spec = PEERS["lstm"]
    with pytest.raises(ValueError, match="'lstm' is registered twice"):
        Registry((spec, spec))
    with pytest.raises(ValueError, match="label 'LSTM' is registered twice"):
        Registry((spec, dataclasses.replace(spec, key="lstm2")))
    with pytest.raises(ValueError, match="lower-case"):
        Registry((dataclasses.replace(spec, key="LSTM"),))
    with pytest.raises(KeyError, match="unknown peer 'rnn'"):
        PEERS["rnn"]
    assert list(PEERS) == ["ioalergia", "lstm", "gru"]
    assert PEERS.label("gru") == "GRU" and PEERS.label("CrySSMEx") == "CrySSMEx"
    assert isinstance(spec, PeerSpec)


def test_the_comparison_table_shows_the_registry_label_of_a_key():
    fd = _fold(24, 8)
    preds = PEERS["ioalergia"].build(CFG).fit(fd, inner=_inner(fd), seed=0)
    preds = preds.predict(fd, horizons=(1,), filter_outputs=True, backoff="none")
    from experiments.evaluate import aggregate

    scores = fold_scores(preds)
    md = compare_markdown(aggregate([scores, scores]))
    assert f"| one step | {PEERS['ioalergia'].label} |" in md
    assert "| ioalergia |" not in md


@pytest.mark.parametrize(
    ("recurrent", "keys"),
    [
        (False, ("ioalergia",)),
        (True, ("ioalergia", "lstm")),
        ("gru", ("ioalergia", "gru")),
        (["lstm", "gru"], ("ioalergia", "lstm", "gru")),
    ],
)
def test_the_recurrent_flag_selects_the_cells(recurrent, keys):
    assert CompareConfig(recurrent=recurrent).peer_keys == keys
    c = load_config(SMOKE, [f"compare.recurrent={str(recurrent).lower()}"])
    if isinstance(recurrent, bool):
        assert c.compare.peer_keys == keys


def test_the_gru_flag_fits_a_gru():
    """A GRU has 3 gates, an LSTM 4: the parameter count tells the cells apart."""
    fd = _fold(24, 8)
    h, y = TINY.hidden, fd.n_outputs
    n_in = 5 + 1 + y + 2 + 1  # motor features, t/T, label one-hot, state, observed bit
    for key, gates in (("gru", 3), ("lstm", 4)):
        fitted = PEERS[key].build(CFG).fit(fd, inner=None, seed=0)
        per_gate = n_in * h + h * h + h if key == "lstm" else n_in * h + h + h * h
        assert fitted.size == gates * per_gate + h * y + y, key


def test_a_bad_cell_names_the_key():
    with pytest.raises(ConfigError, match=r"compare\.recurrent"):
        load_config(SMOKE, ['compare.recurrent="rnn"'])
    with pytest.raises(ConfigError, match="max_traces"):
        load_config(SMOKE, ["compare.max_traces=1"])


@pytest.mark.parametrize(
    ("module", "override", "extra"),
    [
        ("aalpy", "compare.aalpy=true", "aalpy"),
        ("flax", "compare.recurrent=true", "peers"),
    ],
)
def test_a_missing_extra_fails_once_on_loading_the_config(
    monkeypatch, capsys, tmp_path, module, override, extra
):
    monkeypatch.setitem(sys.modules, module, None)  # import of it fails, find_spec says absent
    overrides = [override] if module == "aalpy" else [override, "compare.aalpy=false"]
    with pytest.raises(ConfigError, match=rf"pip install -e '\.\[{extra}\]' in the checkout"):
        load_config(SMOKE, overrides)
    args = [str(SMOKE), "--out", str(tmp_path / "run")]
    for o in overrides:
        args += ["--set", o]
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert err.count("pip install") == 1 and f"'{extra}'" in err
    assert not (tmp_path / "run" / "dataset.npz").exists()  # no fold work, no simulation


def test_folds_of_about_one_size_share_the_compiled_programs():
    from experiments.peers import network

    jitted = (network._epoch_jit, network._mean_nll_jit, network._probs_jit)
    cfg = dataclasses.replace(CFG, aalpy=False, recurrent="lstm")
    first = _fold(30, 9, seed=0)
    PEERS["lstm"].build(cfg).fit(first, inner=_inner(first), seed=0).predict(
        first, horizons=HORIZONS, filter_outputs=True, backoff="none"
    )
    compiled = [f._cache_size() for f in jitted]
    second = _fold(29, 10, seed=5)  # one push fewer, other lengths: the same padded shapes
    PEERS["lstm"].build(cfg).fit(second, inner=_inner(second), seed=0).predict(
        second, horizons=HORIZONS, filter_outputs=True, backoff="none"
    )
    assert [f._cache_size() for f in jitted] == compiled


def _shown_labels_fold(n_train: int, n_test: int) -> FoldData:
    """Pushes of 6 steps that all end at rest (label 0): kind 0 never moves, kind 1 shows label 1
    and kind 2 label 2 on the way; the outcome is the kind, the input (time step, kind)."""

    def pushes(n, offset):
        kinds = (np.arange(n) + offset) % 3
        outputs = tuple(np.array([0, k, k, 0, 0, 0], np.int64) for k in kinds)
        inputs = tuple(np.arange(6, dtype=np.int64) * 3 + k for k in kinds)
        states = tuple(np.zeros((7, 2)) + k for k in kinds)
        return Sequences(states, inputs, outputs, np.arange(n)), kinds.astype(np.int64)

    (tr, o_tr), (te, o_te) = pushes(n_train, 0), pushes(n_test, 1)
    r = np.random.default_rng(0)
    return FoldData(
        train=tr,
        test=te,
        outcome_train=o_tr,
        outcome_test=o_te,
        actions_train=r.normal(size=(n_train, 5)),
        actions_test=r.normal(size=(n_test, 5)),
        n_outputs=3,
        n_outcomes=3,
        rest_output=0,
    )


def test_ioalergia_reads_the_outcome_as_the_evaluation_says():
    fd = _shown_labels_fold(30, 9)
    cfg = dataclasses.replace(CFG, encodings=("run",))
    fitted = PEERS["ioalergia"].build(cfg).fit(fd, inner=_inner(fd), seed=0)
    kw = {"horizons": (1,), "filter_outputs": True, "backoff": "none"}
    rows = {}
    for readout in ("final_state", "label_set"):
        preds = fitted.predict(fd, outcome=readout, **kw)
        (p,) = [p for p in preds if p.mode == "outcome"]
        sums = p.probs.sum(axis=-1)
        assert np.all(np.isclose(sums, 1.0) | (sums == 0.0))
        rows[readout] = p
    # the other modes do not depend on the readout
    same = [p for p in fitted.predict(fd, **kw) if p.mode != "outcome"]
    other = [p for p in fitted.predict(fd, outcome="label_set", **kw) if p.mode != "outcome"]
    for a, b in zip(same, other, strict=True):
        np.testing.assert_array_equal(a.probs, b.probs)
    # every push ends at rest; only the labels shown on the way tell its outcome
    hit = {k: np.mean(p.probs[:, 0].argmax(axis=-1) == fd.outcome_test) for k, p in rows.items()}
    assert hit["label_set"] == 1.0 and hit["final_state"] < 1.0, hit
    with pytest.raises(ValueError, match="readout 'bogus'"):
        fitted.predict(fd, outcome="bogus", **kw)
