"""The peers on the same folds (issue 11): AALpy's IOAlergia given a fair chance, and a recurrent
network, each turned into ``experiments.evaluate.Prediction`` rows of the k-fold table.

Both peers are learned on a fold's training pushes only, predict the fold's test pushes in the
evaluation's modes, and are filled by the same fallback and scored by the same scorer as CrySSMEx
(``evaluate.fold_scores``). What each sees:

* **IOAlergia** (``experiments.aalpy``; a stochastic Mealy machine from (input, output) traces)
  sees only symbols, never the poses. It learns from one of :data:`ENCODINGS`: ``run`` (the run's
  own input symbol), ``speed`` (the push's speed class: 3 symbols) or ``constant`` (one symbol).
  With the time step in the run's symbol no two prefix-tree depths share an input, so every state
  merges into one and IOAlergia equals the per-symbol table by construction (issue 11); the
  other two give it recurring symbols to merge on. The sweep over (encoding, eps) is scored on an
  inner split of the training pushes (``CompareConfig.selection_fraction``, seeded by
  ``[evaluation] seed``); per (mode, horizon) the setting with the highest log-likelihood per
  step there (ties: accuracy, then sweep order) is learned again on all the fold's training
  pushes and predicts the test pushes. Log-likelihood is the criterion because it is a proper
  score (accuracy ignores the calibration the no-mass fallback and the forecasts depend on).
  Its modes: *filtered* = the belief conditioned on every observed output
  (``cx.forward(..., outputs=)``; with ``[evaluation] filter_outputs = false`` the open-loop
  belief); *one step* = the same pass (a symbols-only learner has no observed state to reset to:
  its whole observation of the past is the outputs, as for the persistence and Markov
  baselines); *forecast h* = open loop from the filtered belief after step k; *open loop* from its
  initial state; *outcome* = the open-loop belief over its final state through p(o | q) counted
  with the training pushes' filtered final beliefs (the machine's rule). No next-state mode: its
  states are not the quantized poses the mode scores.
* **The recurrent network** (``experiments.recurrent``, LSTM or GRU) reads the same normalised
  state vector the machine quantizes, the push's motor features and its own previous label,
  early-stopped on a validation part of the training pushes. *one step* / *filtered*: teacher
  forced on the observed states and labels (it sees everything the filtered machine sees);
  *forecast* from step k: ``observed_until = k`` (its own predictions fed back after k); *open
  loop*: from step 0; *outcome*: the outcome of the training push whose own open-loop forecast
  (``[T, Y]`` distributions) is nearest to the test push's (L2, ties averaged) -- the network
  predicts labels, and this maps its forecast to an outcome by the training pushes, as the
  machine's p(o | final state) does.

Learning times (``learn_seconds`` / ``train_seconds`` in the details) are wall-clock host timers:
the only fields of ``scores.json`` that differ between two runs of the same config.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import CompareConfig
from experiments.evaluate import (
    METHOD_AALPY,
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    FoldData,
    Prediction,
    _backed_off,
    _flat,
    _forward_chunked,
    _forward_out,
    _Lookup,
    _outcome_fallback,
    _point,
    _shift_rows,
    fold_scores,
    inner_fold,
    selection_split,
)
from experiments.events import Sequences

__all__ = [
    "ENCODINGS",
    "METHOD_GRU",
    "METHOD_LSTM",
    "ioalergia_predictions",
    "peer_predictions",
    "peer_symbols",
    "recurrent_method",
    "recurrent_predictions",
    "selection_split",
    "to_push_sequences",
]

ENCODINGS = ("run", "speed", "constant")
METHOD_LSTM = "LSTM"
METHOD_GRU = "GRU"
_SPEED = mp.COMPONENTS["motor.speed"][1]  # column of the z-scored speed in FoldData.actions_*


def recurrent_method(cell: str) -> str:
    """The table's method name of the recurrent peer with this cell ("lstm" / "gru")."""
    return {"lstm": METHOD_LSTM, "gru": METHOD_GRU}[cell]


# ------------------------------------------------------------------------------- IOAlergia


def peer_symbols(fd: FoldData, encoding: str) -> tuple[tuple[np.ndarray, ...], ...]:
    """(training, test) input symbols per push under ``encoding`` (module docstring).

    ``speed``: the index of the push's speed among the distinct speeds of the fold's pushes (its
    z-scored motor feature; the action is known before the push, no label is read).
    """
    tr, te = fd.train, fd.test
    if encoding == "run":
        return tr.inputs, te.inputs
    if encoding == "constant":
        return tuple(np.zeros(len(x), np.int64) for x in tr.inputs), tuple(
            np.zeros(len(x), np.int64) for x in te.inputs
        )
    if encoding == "speed":
        v_tr, v_te = fd.actions_train[:, _SPEED], fd.actions_test[:, _SPEED]
        levels = np.unique(np.concatenate([v_tr, v_te]))
        code_tr = np.searchsorted(levels, v_tr)
        code_te = np.searchsorted(levels, v_te)
        return tuple(
            np.full(len(x), c, np.int64) for x, c in zip(tr.inputs, code_tr, strict=True)
        ), tuple(np.full(len(x), c, np.int64) for x, c in zip(te.inputs, code_te, strict=True))
    raise ValueError(f"compare.encodings: unknown encoding {encoding!r}; allowed: {ENCODINGS}")


def _pad(seqs: Sequence[np.ndarray], width: int) -> np.ndarray:
    out = np.full((len(seqs), width), -1, np.int64)
    for i, s in enumerate(seqs):
        out[i, : len(s)] = s
    return out


def _forecast_predictions(
    method: str,
    fc: np.ndarray,
    fb_rows: np.ndarray,
    ys_rows: np.ndarray,
    kk: np.ndarray,
    horizons: Sequence[int],
    n_states: int,
    details: tuple[tuple[str, float], ...],
) -> list[Prediction]:
    """Forecast rows [R, T, Y] (row = (push, start k)) -> forecast h / to end / open loop rows."""
    n_t = fc.shape[1]
    preds = []
    for h in (*horizons, None):
        if h is None:
            preds.append(
                Prediction(method, MODE_FORECAST, None, fc, fb_rows, ys_rows, n_states, details)
            )
        elif h <= n_t:
            cut = slice(h - 1, h)
            preds.append(
                Prediction(
                    method,
                    MODE_FORECAST,
                    h,
                    fc[:, cut],
                    fb_rows[:, cut],
                    ys_rows[:, cut],
                    n_states,
                    details,
                )
            )
    first = kk == 0
    preds.append(
        Prediction(
            method,
            MODE_OPEN_LOOP,
            None,
            fc[first],
            fb_rows[first],
            ys_rows[first],
            n_states,
            details,
        )
    )
    return preds


def _outcome_prediction(method: str, po: np.ndarray, fd: FoldData, size, details) -> Prediction:
    """The outcome-mode row of a peer: ``po`` [B, n_outcomes] per test push, the shared
    outcome fallback where it has no mass."""
    return Prediction(
        method,
        MODE_OUTCOME,
        None,
        po[:, None, :],
        _outcome_fallback(fd)[:, None, :],
        fd.outcome_test[:, None],
        size,
        details,
    )


def _smm_predictions(
    method: str,
    table: cx.Transitions,
    n_states: int,
    q0: int,
    fd: FoldData,
    symbols: tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]],
    *,
    horizons: Sequence[int],
    filter_outputs: bool,
    details: tuple[tuple[str, float], ...] = (),
    backoff: str = "none",
) -> list[Prediction]:
    """Every mode's predictions of a symbols-only machine from its initial state ``q0``
    (module docstring), fed the symbols ``symbols`` = (training, test) of its encoding;
    ``backoff``: its table completed as every state-based method's (``evaluate.state_backoff``,
    on its own symbols)."""
    tr, te, n_y = fd.train, fd.test, fd.n_outputs
    table = _backed_off(
        table,
        backoff,
        np.unique(np.concatenate([*symbols[0], *symbols[1]])),
        _flat(symbols[0]),
        _flat(tr.outputs),
        n_y,
    )
    y = te.padded_outputs()
    n_t = y.shape[1]
    x_run = te.padded_inputs()
    x = _pad(symbols[1], n_t)
    length = np.asarray([len(v) for v in te.inputs], np.int64)
    fb_lookup = _Lookup(_flat(tr.inputs), _flat(tr.outputs), n_y)  # the one fallback: run symbols
    fb = fb_lookup(x_run)
    b0 = _point(np.full(len(te), q0, np.int64), n_states)
    filt, st_f = _forward_out(table, b0, x, n_y, outputs=y if filter_outputs else None)
    preds = [
        Prediction(method, MODE_ONE_STEP, None, filt, fb, y, n_states, details),
        Prediction(method, MODE_FILTERED, None, filt, fb, y, n_states, details),
    ]
    # forecasts: open loop from the filtered belief after step k (b0 before the first step)
    beliefs = np.concatenate([b0[:, None, :], st_f], axis=1)  # [B, T+1, Q]
    xs, ii, kk = _shift_rows(x, length)
    xs_run, _, _ = _shift_rows(x_run, length)
    ys_rows, _, _ = _shift_rows(y, length)
    fc = _forward_chunked(table, beliefs[ii, kk], xs, n_y)
    preds += _forecast_predictions(
        method, fc, fb_lookup(xs_run), ys_rows, kk, horizons, n_states, details
    )
    # outcome: open-loop final belief through p(o | q) of the training pushes' final beliefs
    x_tr = _pad(symbols[0], max((len(v) for v in tr.inputs), default=0))
    len_tr = np.asarray([len(v) for v in tr.inputs], np.int64)
    b0_tr = _point(np.full(len(tr), q0, np.int64), n_states)
    _, st_tr = _forward_out(table, b0_tr, x_tr, n_y, outputs=tr.padded_outputs())
    final_tr = st_tr[np.arange(len(tr)), np.maximum(len_tr - 1, 0)] * (len_tr > 0)[:, None]
    table_o = final_tr.T @ np.eye(fd.n_outcomes)[fd.outcome_train]  # [Q, C]
    row_n = table_o.sum(axis=1, keepdims=True)
    p_o = np.divide(table_o, row_n, out=np.zeros_like(table_o), where=row_n > 0)
    _, st_open = _forward_out(table, b0, x, n_y)
    b_final = st_open[np.arange(len(te)), np.maximum(length - 1, 0)] * (length > 0)[:, None]
    b_final = b_final * (row_n[:, 0] > 0)[None, :]  # mass only where the table knows the state
    po = b_final @ p_o
    s_o = po.sum(axis=1, keepdims=True)
    po = np.divide(po, s_o, out=np.zeros_like(po), where=s_o > 0)
    preds.append(_outcome_prediction(method, po, fd, n_states, details))
    return preds


def _learn(fd: FoldData, encoding: str, eps: float):
    """IOAlergia on ``fd``'s training pushes in ``encoding``: (table, n_states, q0, symbols, s)."""
    from experiments.aalpy import learn_ioalergia, smm_table

    symbols = peer_symbols(fd, encoding)
    t0 = time.perf_counter()
    model = learn_ioalergia(list(zip(symbols[0], fd.train.outputs, strict=True)), eps)
    seconds = time.perf_counter() - t0
    table, n_states, q0 = smm_table(model)
    if len(table) and int(table.y.max()) >= fd.n_outputs:
        raise ValueError(f"IOAlergia: an output >= n_outputs = {fd.n_outputs}")
    return table, n_states, q0, symbols, seconds


def ioalergia_predictions(
    fd: FoldData,
    cfg: CompareConfig,
    *,
    horizons: Sequence[int],
    filter_outputs: bool,
    seed: int,
    backoff: str = "none",
) -> list[Prediction]:
    """IOAlergia's rows of one fold: the (encoding, eps) sweep scored on an inner split of the
    training pushes, the best setting per (mode, horizon) relearned on all of them and scored on
    the test pushes (module docstring). Details per row: ``eps``, ``encoding`` (index into
    :data:`ENCODINGS`), ``learn_seconds`` (the chosen model's fit), ``selection_seconds``.
    Raises ImportError when AALpy is missing."""
    settings = [(e, eps) for e in cfg.encodings for eps in cfg.eps_values]
    t_sel = time.perf_counter()
    fit, sel = selection_split(len(fd.train), cfg.selection_fraction, seed)
    inner = inner_fold(fd, fit, sel)
    inner_preds = []
    for k, (enc, eps) in enumerate(settings):
        table, n_s, q0, symbols, _ = _learn(inner, enc, eps)
        inner_preds += [
            dataclasses.replace(p, method=str(k))
            for p in _smm_predictions(
                str(k),
                table,
                n_s,
                q0,
                inner,
                symbols,
                horizons=horizons,
                filter_outputs=filter_outputs,
                backoff=backoff,
            )
        ]
    best: dict[tuple[str, int | None], int] = {}
    rank: dict[tuple[str, int | None], tuple[float, float, int]] = {}
    for s in fold_scores(inner_preds):
        k = int(s.method)
        ll = s.log_likelihood if math.isfinite(s.log_likelihood) else -math.inf
        acc = s.accuracy if math.isfinite(s.accuracy) else -math.inf
        key = (s.mode, s.horizon)
        r = (ll, acc, -k)
        if key not in rank or r > rank[key]:
            rank[key], best[key] = r, k
    selection_seconds = time.perf_counter() - t_sel
    by_setting = {(int(p.method), p.mode, p.horizon): p for p in inner_preds}
    preds: list[Prediction] = []
    for k in sorted(set(best.values())):
        enc, eps = settings[k]
        table, n_s, q0, symbols, seconds = _learn(fd, enc, eps)
        details = (
            ("eps", eps),
            ("encoding", float(ENCODINGS.index(enc))),
            ("learn_seconds", seconds),
            ("selection_seconds", selection_seconds),
        )
        for p in _smm_predictions(
            METHOD_AALPY,
            table,
            n_s,
            q0,
            fd,
            symbols,
            horizons=horizons,
            filter_outputs=filter_outputs,
            details=details,
            backoff=backoff,
        ):
            if best.get((p.mode, p.horizon)) == k:
                # the chosen setting's inner-split prediction chooses its smoothing weight λ
                preds.append(dataclasses.replace(p, inner=by_setting.get((k, p.mode, p.horizon))))
    return preds


# ------------------------------------------------------------------------------- recurrent


def to_push_sequences(seqs: Sequences, actions: np.ndarray, n_outputs: int, n_steps: int):
    """A fold side as ``recurrent.PushSequences`` padded to ``n_steps``: the (normalised) state
    vectors the machine sees, the push's motor features, the labels."""
    from experiments.recurrent import PushSequences

    d = seqs.states[0].shape[1] if len(seqs) else 0
    states = np.zeros((len(seqs), n_steps + 1, d))
    outputs = np.full((len(seqs), n_steps), -1, np.int64)
    for i, (s, y) in enumerate(zip(seqs.states, seqs.outputs, strict=True)):
        states[i, : len(s)] = s
        outputs[i, : len(y)] = y
    lengths = np.asarray([len(y) for y in seqs.outputs], np.int64)
    return PushSequences(states, np.asarray(actions, np.float64), outputs, lengths, n_outputs)


def _concat(a, b):
    """Two PushSequences of the same padding as one (a's pushes first)."""
    from experiments.recurrent import PushSequences

    return PushSequences(
        np.concatenate([a.states, b.states]),
        np.concatenate([a.motor, b.motor]),
        np.concatenate([a.outputs, b.outputs]),
        np.concatenate([a.lengths, b.lengths]),
        a.n_outputs,
    )


# Rows predicted per call: a fixed batch, so one compiled program serves every chunk
# and fold of the same padded length (the last chunk is padded by repeating rows).
_ROWS = 512


def _probs_rows(model, seqs, ii: np.ndarray, observed_until: np.ndarray) -> np.ndarray:
    """[R, T, Y]: model.output_probs of pushes ``ii`` each cut at its ``observed_until``."""
    out = np.zeros((len(ii), seqs.n_steps, seqs.n_outputs))
    if seqs.n_steps == 0:
        return out
    for lo in range(0, len(ii), _ROWS):
        idx = np.arange(lo, min(lo + _ROWS, len(ii)))
        pad = np.concatenate([idx, np.full(_ROWS - len(idx), idx[0])])
        p = model.output_probs(seqs.take(ii[pad]), observed_until[pad])
        out[idx] = p[: len(idx)]
    return out


def recurrent_predictions(
    fd: FoldData, cfg: CompareConfig, *, horizons: Sequence[int], seed: int = 0
) -> list[Prediction]:
    """The recurrent peer's rows of one fold: fit on the training pushes (early stopping on a
    seeded validation part of them, ``recurrent.fit_recurrent``), every mode on the test pushes
    (module docstring). Each row's ``inner`` (which chooses its smoothing weight, as for every
    method) is the same network fitted on the fit part of the inner split of the training pushes
    (``evaluate.selection_split``, ``cfg.selection_fraction``, ``seed``) and scored on its
    selection part. Details per row: ``train_seconds``, ``epochs``, ``n_parameters`` (of the
    network fitted on all the training pushes). Raises ImportError when flax is missing."""
    fit, sel = selection_split(len(fd.train), cfg.selection_fraction, seed)
    inner = _recurrent_rows(inner_fold(fd, fit, sel), cfg, horizons=horizons)
    by_key = {(p.mode, p.horizon): p for p in inner}
    return [
        dataclasses.replace(p, inner=by_key.get((p.mode, p.horizon)))
        for p in _recurrent_rows(fd, cfg, horizons=horizons)
    ]


def _recurrent_rows(
    fd: FoldData, cfg: CompareConfig, *, horizons: Sequence[int]
) -> list[Prediction]:
    """The recurrent network fitted on ``fd``'s training pushes, every mode on its test pushes."""
    from experiments.recurrent import fit_recurrent

    tr, te, n_y = fd.train, fd.test, fd.n_outputs
    method = recurrent_method(cfg.network.cell)
    n_t = max((len(x) for x in (*tr.inputs, *te.inputs)), default=0)
    train = to_push_sequences(tr, fd.actions_train, n_y, n_t)
    test = to_push_sequences(te, fd.actions_test, n_y, n_t)
    model, report = fit_recurrent(train, cfg.network)
    details = (
        ("train_seconds", report.seconds),
        ("epochs", float(report.epochs)),
        ("n_parameters", float(report.n_parameters)),
    )
    size = cfg.network.hidden  # its state: the cell's width (the parameters are in the details)
    y = te.padded_outputs()
    n_te, b_te, b_tr = y.shape[1], len(te), len(tr)
    fb_lookup = _Lookup(_flat(tr.inputs), _flat(tr.outputs), n_y)
    x_run = te.padded_inputs()
    xs_run, ii, kk = _shift_rows(x_run, test.lengths)
    ys_rows, _, _ = _shift_rows(y, test.lengths)
    # Every prediction in one batched pass (one compiled program): the test pushes fully
    # observed (one step), cut at every step k (forecast rows; k = 0 is the open loop), and the
    # training pushes open loop (the outcome's reference forecasts).
    both = _concat(test, train)
    p_all = _probs_rows(
        model,
        both,
        np.concatenate([np.arange(b_te), ii, b_te + np.arange(b_tr)]),
        np.concatenate([np.full(b_te, n_t), kk, np.zeros(b_tr, np.int64)]),
    )
    one = p_all[:b_te, :n_te]
    p_rows = p_all[b_te : b_te + len(ii)]  # [R, T_all, Y], row (i, k) cut at k
    open_tr = p_all[b_te + len(ii) :].reshape(b_tr, -1)
    preds = [
        Prediction(method, MODE_ONE_STEP, None, one, fb_lookup(x_run), y, size, details),
        Prediction(method, MODE_FILTERED, None, one, fb_lookup(x_run), y, size, details),
    ]
    cols = kk[:, None] + np.arange(n_te)[None, :]  # step t = k + j predicts y_{k+j+1}
    fc = p_rows[np.arange(len(ii))[:, None], np.minimum(cols, n_t - 1)]
    fc = np.where((cols < test.lengths[ii][:, None])[..., None], fc, 0.0)
    preds += _forecast_predictions(
        method, fc, fb_lookup(xs_run), ys_rows, kk, horizons, size, details
    )
    # outcome: the outcome of the training push with the nearest own open-loop forecast
    open_te = np.zeros((b_te, n_t, n_y))
    open_te[ii[kk == 0]] = p_rows[kk == 0]
    open_te = open_te.reshape(b_te, -1)
    d = ((open_te[:, None, :] - open_tr[None, :, :]) ** 2).sum(axis=2)  # [B, B_train]
    nearest = (d <= d.min(axis=1, keepdims=True) * (1 + 1e-9)) if d.size else d.astype(bool)
    po = nearest.astype(np.float64) @ np.eye(fd.n_outcomes)[fd.outcome_train]
    po /= np.maximum(po.sum(axis=1, keepdims=True), 1e-300)
    preds.append(_outcome_prediction(method, po, fd, size, details))
    return preds


def peer_predictions(
    fd: FoldData,
    cfg: CompareConfig,
    *,
    horizons: Sequence[int],
    filter_outputs: bool,
    seed: int,
    backoff: str = "none",
) -> list[Prediction]:
    """Every peer row ``cfg`` asks for on one fold: IOAlergia (``cfg.aalpy``), then the
    recurrent network (``cfg.recurrent``). ImportError of a missing extra propagates."""
    preds: list[Prediction] = []
    if cfg.aalpy:
        preds += ioalergia_predictions(
            fd, cfg, horizons=horizons, filter_outputs=filter_outputs, seed=seed, backoff=backoff
        )
    if cfg.recurrent:
        preds += recurrent_predictions(fd, cfg, horizons=horizons, seed=seed)
    return preds
