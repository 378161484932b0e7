"""The baselines' predictions: label machines (majority, per-symbol, persistence, Markov) and the outcome nearest neighbour."""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np

import cryssmex_jax as cx
from experiments.evaluate.backoff import Lookup, backed_off
from experiments.evaluate.folds import FoldData, flat
from experiments.evaluate.forward import (
    forecast_passes,
    forward_out,
    point,
    quantized,
    shift_rows,
)
from experiments.evaluate.keys import (
    BASE_MAJORITY,
    BASE_MARKOV,
    BASE_NEAREST,
    BASE_PER_SYMBOL,
    BASE_PERSISTENCE,
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_NEXT_STATE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
)
from experiments.evaluate.lookups import nearest_push_weights
from experiments.evaluate.modes import wanted
from experiments.evaluate.outcome import outcome_fallback
from experiments.evaluate.scoring import Prediction, output_distribution

__all__ = ["baseline_predictions", "next_state_baselines"]


def _label_tables(
    x: np.ndarray, y: np.ndarray, prev: np.ndarray, n_labels: int, alphabet: np.ndarray
) -> dict[str, tuple[cx.Transitions, int]]:
    """The output baselines as machines over labels: {name: (transitions, n_states)}.

    x, y, prev: the training steps' input, label and previous label (the output baselines use
    the resting y_0 before a push's first step). Input-independent baselines get rows for every symbol
    of ``alphabet`` (training and test symbols: no label is read from the test pushes).
    """
    counts = np.bincount(y, minlength=n_labels)[:n_labels]
    ax = np.repeat(alphabet, n_labels)
    ay = np.tile(np.arange(n_labels), len(alphabet))
    zeros_a = np.zeros(len(ax), np.int64)
    majority = cx.Transitions.from_rows(zeros_a, ax, ay, zeros_a, counts[ay].astype(np.int64))
    zeros = np.zeros(len(x), np.int64)
    per_symbol = cx.Transitions.from_rows(zeros, x, y, zeros, np.ones(len(x), np.int64))
    pq = np.repeat(np.arange(n_labels), len(alphabet))
    px = np.tile(alphabet, n_labels)
    persistence = cx.Transitions.from_rows(pq, px, pq, pq, np.ones(len(pq), np.int64))
    markov = cx.Transitions.from_rows(prev, x, y, y, np.ones(len(x), np.int64))
    return {
        BASE_MAJORITY: (majority, 1),
        BASE_PER_SYMBOL: (per_symbol, 1),
        BASE_PERSISTENCE: (persistence, n_labels + 1),
        BASE_MARKOV: (markov, n_labels + 1),
    }


_OUTPUT_STATE = (BASE_PERSISTENCE, BASE_MARKOV)  # baselines whose state is the previous label


def baseline_predictions(
    fd: FoldData,
    *,
    horizons: Sequence[int],
    backoff: str = "none",
    modes: Collection[str] | None = None,
    to_end: bool = True,
) -> list[Prediction]:
    """Every baseline's predictions on a fold's test pushes, each a cx.forward pass over its
    label machine (the nearest neighbour excepted); the same modes as the machine's
    (``modes``, ``to_end``: as :func:`machine_predictions`).
    ``backoff``: each label machine through :func:`state_backoff` (only Markov changes: its
    unseen (y_t, x) gets p(y | y_t), times p(y | x) / p(y) with ``"product"``; per-symbol's
    unseen symbol gets the majority, which its fallback gave it already)."""
    want = wanted(modes)
    tr, te = fd.train, fd.test
    n_y = fd.n_outputs
    x, y = te.padded_inputs(), te.padded_outputs()
    length = np.asarray([len(v) for v in te.inputs], np.int64)
    x_tr, y_tr = flat(tr.inputs), flat(tr.outputs)
    y0 = fd.rest_output  # y_0: the polyflap rests before every push, so persistence has a y_0
    prev_tr = flat(tuple(np.concatenate([[y0], o[:-1]]).astype(np.int64) for o in tr.outputs))
    alphabet = np.unique(np.concatenate([x_tr, flat(te.inputs)]))
    tables = _label_tables(x_tr, y_tr, prev_tr, n_y, alphabet)
    tables = {
        k: (backed_off(t, backoff, alphabet, x_tr, y_tr, n_y), n) for k, (t, n) in tables.items()
    }
    out_fb = Lookup(x_tr, y_tr, n_y)
    # the previous output before each step (the resting y_0 before the first)
    prev = np.where(y >= 0, np.concatenate([np.full((len(te), 1), y0), y[:, :-1]], axis=1), -1)
    xs, ii, kk = shift_rows(x, length)
    ys_rows, _, _ = shift_rows(y, length)
    if not want(MODE_FORECAST):  # open loop only: the rows from k = 0
        rows = np.flatnonzero(kk == 0)
        xs, ii, kk, ys_rows = xs[rows], ii[rows], kk[rows], ys_rows[rows]
    fb_rows = out_fb(xs)
    preds: list[Prediction] = []
    for name, (table, n_s) in tables.items():
        state = name in _OUTPUT_STATE
        if want(MODE_ONE_STEP) or want(MODE_FILTERED):
            obs = prev if state else np.where(x >= 0, 0, -1)
            one, _ = forward_out(
                table, np.zeros((len(te), n_s)), x, n_y, observed_states=obs, states=False
            )
            for mode in (MODE_ONE_STEP, MODE_FILTERED):
                if want(mode):
                    preds.append(Prediction(name, mode, None, one, out_fb(x), y, n_s))
        if not (want(MODE_FORECAST) or want(MODE_OPEN_LOOP)):
            continue
        start = prev[ii, kk] if state else np.zeros(len(ii), np.int64)
        steps = max(horizons) if want(MODE_FORECAST) and not to_end and horizons else None
        fc, fc_open = forecast_passes(
            table, point(start, n_s), xs, kk, n_y, steps=steps, open_loop=want(MODE_OPEN_LOOP)
        )
        ends = (None,) if to_end else ()
        for h in (*horizons, *ends) if want(MODE_FORECAST) else ():
            if h is None:
                preds.append(Prediction(name, MODE_FORECAST, None, fc, fb_rows, ys_rows, n_s))
            elif h <= x.shape[1]:
                cut = slice(h - 1, h)
                preds.append(
                    Prediction(
                        name, MODE_FORECAST, h, fc[:, cut], fb_rows[:, cut], ys_rows[:, cut], n_s
                    )
                )
        if want(MODE_OPEN_LOOP):
            first = kk == 0
            preds.append(
                Prediction(name, MODE_OPEN_LOOP, None, fc_open, fb_rows[first], ys_rows[first], n_s)
            )
    if want(MODE_OUTCOME):
        preds += _outcome_baselines(fd)
    return preds


def next_state_baselines(
    machine: cx.Machine, fd: FoldData, *, backoff: str = "none"
) -> list[Prediction]:
    """Next-state baselines over the machine's quantized states: majority, per-symbol
    p(q' | x) and persistence q' = Λ(s_t), each a cx.forward pass over its label machine
    (``backoff``: through :func:`state_backoff`)."""
    tr, te = fd.train, fd.test
    n_q = machine.n_states
    x, y = te.padded_inputs(), te.padded_outputs()
    q_tr, q_te = quantized(machine.quantize, tr), quantized(machine.quantize, te)
    x_tr = flat(tr.inputs)
    nxt = flat(tuple(r[1 : len(s)] for r, s in zip(q_tr, tr.states, strict=True)))
    cur = flat(tuple(r[: len(s) - 1] for r, s in zip(q_tr, tr.states, strict=True)))
    alphabet = np.unique(np.concatenate([x_tr, flat(te.inputs)]))
    tables = _label_tables(x_tr, nxt, cur, n_q, alphabet)
    tables = {
        k: (backed_off(t, backoff, alphabet, x_tr, nxt, n_q), n) for k, (t, n) in tables.items()
    }
    fb = Lookup(x_tr, nxt, n_q)(x)
    target = np.where(y >= 0, q_te[:, 1:], -1)
    preds = []
    for name in (BASE_MAJORITY, BASE_PER_SYMBOL, BASE_PERSISTENCE):
        table, n_s = tables[name]
        obs = (
            np.where(x >= 0, q_te[:, :-1], -1)
            if name == BASE_PERSISTENCE
            else np.where(x >= 0, 0, -1)
        )
        out, _ = forward_out(
            table, np.zeros((len(te), n_s)), x, n_q, observed_states=obs, states=False
        )
        preds.append(Prediction(name, MODE_NEXT_STATE, None, out, fb, target, n_s))
    return preds


def _outcome_baselines(fd: FoldData) -> list[Prediction]:
    n_c = fd.n_outcomes
    target = fd.outcome_test[:, None]
    fb = outcome_fallback(fd)[:, None, :]
    majority = np.broadcast_to(output_distribution(fd.outcome_train, n_c), fb.shape)
    nearest = nearest_push_weights(fd.actions_test, fd.actions_train, 1)  # ties voted
    nn = nearest @ np.eye(n_c)[fd.outcome_train]
    nn /= np.maximum(nn.sum(axis=1, keepdims=True), 1e-300)
    return [
        Prediction(BASE_MAJORITY, MODE_OUTCOME, None, np.array(majority), fb, target, 1),
        Prediction(BASE_PER_SYMBOL, MODE_OUTCOME, None, fb.copy(), fb, target, 1),
        Prediction(BASE_NEAREST, MODE_OUTCOME, None, nn[:, None, :], fb, target, 1),
    ]
