"""The machine's predictions in every mode of the k-fold table (rules in the comment below)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection, Sequence

import numpy as np

import cryssmex_jax as cx
from experiments.evaluate.backoff import Lookup, backed_off, no_mass_causes
from experiments.evaluate.folds import FoldData, alphabet, flat
from experiments.evaluate.forward import (
    forecast_passes,
    forward_out,
    point,
    quantized,
    shift_rows,
)
from experiments.evaluate.keys import (
    METHOD_MACHINE,
    MODE_FILTERED,
    MODE_FORECAST,
    MODE_NEXT_STATE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    MODE_TRAINING,
    MODES,
)
from experiments.evaluate.outcome import open_loop_outcome, outcome_fallback
from experiments.evaluate.scoring import Prediction, unseen_input_fraction

__all__ = ["machine_predictions", "machine_table", "wanted"]

# =========================================================================== k-fold evaluation
#
# The evaluation (docs/cryssmex.md §5): every method of every mode is a distribution over
# the next target per step ([B, T, L], all zero = no mass), produced by one cx.forward pass
# (the nearest-neighbour outcome baseline excepted: it is not a machine), filled by the ONE
# fallback and scored by the ONE scorer (:func:`score`). Modes:
#
# * ``one_step``: at step t+1 the belief is reset to the observed state Λ(s_t)
#   (``observed_states``); target y_{t+1}. Baselines whose state is an output (persistence,
#   Markov) are reset to the observed y_t; y_0 = the "at rest" label 0.0 (the polyflap rests
#   before every push), so persistence predicts "no motion" for the first step.
# * ``next_state``: the same pass's belief over q' against Λ(s_{t+1}); baselines over the
#   quantized states (majority, per-symbol p(q' | x), persistence q' = Λ(s_t)).
# * ``filtered``: a belief carried through the push. Before step t+1 the machine's predicted
#   belief π (forward from the last belief, conditioned on y_t when ``filter_outputs``) is
#   updated with the observed pose: b ∝ π · 1[q = Λ(s_t)]. With the hard quantizer this is the
#   point mass on Λ(s_t) whenever π(Λ(s_t)) > 0; where π gives Λ(s_t) no mass the observation
#   is kept out and b = π (the ε -> 0 limit of an ε-noisy quantizer, b ∝ π · ((1-ε)1[q = Λ(s_t)]
#   + ε/|Q|)); an empty π (no mass at all) restarts at the point mass on Λ(s_t). So filtered
#   differs from one_step exactly where the machine's own dynamics exclude the observed state
#   (``prior_kept_fraction`` in the fold details). Output-state baselines see the observed
#   outputs as in one_step; AALpy's belief is conditioned on the observed outputs.
# * ``forecast`` (horizon h): from the observed state at every step k of a push (Λ(s_k) for
#   the machine, y_k for the output-state baselines), open loop over the inputs x_{k+1..};
#   target y_{k+h}, over every k with k + h <= T_i. Horizon ``None`` = to the end of the push:
#   every (k, k + j) pair, j = 1..T_i - k, pooled.
# * ``open_loop``: the forecast from k = 0 to the end.
# * ``outcome``: one target per push, its outcome class (mp.OUTCOMES). The machine runs open
#   loop from Λ(s_0) with the push's symbols; its belief over the final state is mapped through
#   a per-final-state outcome table p(o | Λ(s_T)) counted on the training pushes, or (``[evaluation]
#   outcome = "label_set"``) its belief over (final state, labels shown) through p(o | Λ(s_T),
#   labels shown) (``outcome.LabelSets``: the outcome is a fact about the push's whole course,
#   which a final cell at rest forgets). Both tables are counted, not the dataset's rule applied
#   to forecast labels: that rule reads θ and the displacement (mp's outcome_classes), which the
#   thresholded rate labels do not determine.
#   Baselines: majority, per-symbol = p(o | the push's whole input sequence), and the nearest
#   training push in the action parameters (the dataset's z-scored motor features: start x, y,
#   z, speed, angle; ties averaged).
# * ``training``: the machine open loop on its own training pushes (a lookup table scores 1).
#
# Back-off (``[evaluation] backoff``, every state-based method alike: the machine, the label
# machines of the baselines, IOAlergia; :func:`state_backoff`): before any pass, a method's
# table gets rows for every (state, symbol) pair it never saw, from the state's own rows over
# all inputs ("state": p(y, q' | q)), optionally weighted by the symbol's p(y | x) / p(y)
# ("product", the default: the naive-Bayes combination of the two shorter contexts; measured in
# docs/design/backoff-and-smoothing.md). The one-step record's details keep why the machine's raw table had no
# row (``unseen_symbol`` / ``unseen_state`` / ``unseen_pair``: fractions of the queries), so the
# gap stays visible when the back-off fills it.
#
# Fallback (every method, every mode): a step without mass gets the per-symbol distribution of
# its target step's input symbol counted on the training pushes, else (symbol never seen) the
# training majority; for outcomes the per-sequence then the majority outcome distribution. The
# no-mass fraction is measured before the fallback (after the back-off). Each method is also scored on the steps
# where every method of its mode has mass (``*_common``).
#
# Smoothing (every method, every mode; module docstring): the same fallback distribution is
# mixed in with the weight λ at the steps with mass; λ comes from the method's prediction of the
# inner split (``Prediction.inner``: the machine extracted again from the fit part of the
# training pushes, the baselines counted on it, IOAlergia's chosen setting, the network fitted
# on it), so no test label chooses it. The raw and the smoothed log-likelihood are both kept.


def wanted(modes: Collection[str] | None) -> Callable[[str], bool]:
    """mode -> whether to predict it: every mode for ``modes = None``; an unknown name is an
    error (a typo would otherwise predict nothing)."""
    if modes is None:
        return lambda mode: True
    unknown = sorted(set(modes) - set(MODES))
    if unknown:
        raise ValueError(f"unknown evaluation mode(s) {unknown}; known: {list(MODES)}")
    return frozenset(modes).__contains__


def machine_table(machine: cx.Machine, fd: FoldData, backoff: str = "none") -> cx.Transitions:
    """The transition table a machine is scored with on ``fd``: its own, completed by
    :func:`state_backoff` under ``backoff`` (:data:`BACKOFFS`) from ``fd``'s training steps."""
    tr = fd.train
    return backed_off(
        machine.transitions,
        backoff,
        alphabet(fd),
        flat(tr.inputs),
        flat(tr.outputs),
        fd.n_outputs,
    )


class _MachineFold:
    """What every mode of one machine on one fold shares (arrays computed once, on demand)."""

    def __init__(self, machine: cx.Machine, fd: FoldData, backoff: str, outcome_readout: str):
        self.fd, self.machine, self.outcome_readout = fd, machine, outcome_readout
        self.n_y, self.n_q = fd.n_outputs, machine.n_states
        self.table = machine_table(machine, fd, backoff)
        te, tr = fd.test, fd.train
        self.x, self.y = te.padded_inputs(), te.padded_outputs()
        self.length = np.asarray([len(v) for v in te.inputs], np.int64)
        self.q_all = quantized(machine.quantize, te)  # [B, T+1]
        self.q_tr = quantized(machine.quantize, tr)
        self.out_fb = Lookup(flat(tr.inputs), flat(tr.outputs), self.n_y)

    def pred(self, mode, probs, fb, targets, horizon=None, details=()) -> Prediction:
        return Prediction(
            METHOD_MACHINE, mode, horizon, probs, fb, targets, self.n_q, tuple(details)
        )

    @functools.cached_property
    def observed_pass(self) -> tuple[np.ndarray, np.ndarray]:
        """One pass with the belief reset to Λ(s_t) at every step (one step, next state)."""
        empty = np.zeros((len(self.fd.test), self.n_q))
        return forward_out(self.table, empty, self.x, self.n_y, observed_states=self.q_all[:, :-1])


def _one_step(c: _MachineFold) -> Prediction:
    out_p, _ = c.observed_pass
    causes = no_mass_causes(c.machine.transitions, flat(c.fd.train.inputs), c.q_all[:, :-1], c.x)
    return c.pred(MODE_ONE_STEP, out_p, c.out_fb(c.x), c.y, details=tuple(sorted(causes.items())))


def _next_state(c: _MachineFold) -> Prediction:
    _, st_p = c.observed_pass
    tr = c.fd.train
    q_next = np.where(c.y >= 0, c.q_all[:, 1:], -1)
    st_fb = Lookup(
        flat(tr.inputs),
        flat(tuple(r[1 : len(s)] for r, s in zip(c.q_tr, tr.states, strict=True))),
        c.n_q,
    )
    st_mass = st_p.sum(axis=2, keepdims=True)
    probs = np.divide(st_p, st_mass, out=np.zeros_like(st_p), where=st_mass > 0)
    return c.pred(MODE_NEXT_STATE, probs, st_fb(c.x), q_next)


def _filtered(c: _MachineFold, filter_outputs: bool) -> Prediction:
    """A belief carried step by step, updated with the observed pose (module rules)."""
    x, y, q_all, n_q = c.x, c.y, c.q_all, c.n_q
    n_b, n_t = x.shape
    filt = np.zeros((n_b, n_t, c.n_y))
    b = point(q_all[:, 0], n_q)
    kept = 0
    for t in range(n_t):
        if t > 0:
            qh = q_all[:, t]
            live = x[:, t] >= 0
            has_prior = b.sum(axis=1) > 0
            at_obs = b[np.arange(n_b), np.maximum(qh, 0)] > 0
            keep = live & has_prior & ~at_obs
            kept += int(keep.sum())
            b = np.where((live & ~keep)[:, None], point(np.where(live, qh, -1), n_q), b)
        ys = y[:, t : t + 1] if filter_outputs else None
        o, s = forward_out(c.table, b, x[:, t : t + 1], c.n_y, outputs=ys)
        filt[:, t] = o[:, 0]
        b = np.where((x[:, t] >= 0)[:, None], s[:, 0], b)
    n_steps = max(int((y >= 0).sum()), 1)
    details = (("prior_kept_fraction", kept / n_steps),)
    return c.pred(MODE_FILTERED, filt, c.out_fb(x), y, details=details)


def _forecasts(
    c: _MachineFold, horizons: Sequence[int] | None, open_loop: bool, to_end: bool = True
) -> list[Prediction]:
    """Forecasts from every observed state (``horizons``, None = not asked; ``to_end``: also
    to the push's end, else each row runs only max(horizons) steps); open loop = the rows
    starting at k = 0 (only those are run when no forecast is asked)."""
    xs, ii, kk = shift_rows(c.x, c.length)
    ys_rows, _, _ = shift_rows(c.y, c.length)
    if horizons is None:
        rows = np.flatnonzero(kk == 0)
        xs, ii, kk, ys_rows = xs[rows], ii[rows], kk[rows], ys_rows[rows]
    steps = None if horizons is None or to_end else max(horizons)
    fc, fc_open = forecast_passes(
        c.table, point(c.q_all[ii, kk], c.n_q), xs, kk, c.n_y, steps=steps, open_loop=open_loop
    )
    fb_rows = c.out_fb(xs)
    out = []
    ends = (None,) if to_end else ()  # None: the forecast to the push's end
    for h in (*horizons, *ends) if horizons is not None else ():
        if h is None:
            out.append(c.pred(MODE_FORECAST, fc, fb_rows, ys_rows))
        elif h <= c.x.shape[1]:
            cut = slice(h - 1, h)
            out.append(c.pred(MODE_FORECAST, fc[:, cut], fb_rows[:, cut], ys_rows[:, cut], h))
    if open_loop:
        first = kk == 0
        unseen = (("unseen_input_fraction", unseen_input_fraction(c.fd.train, c.fd.test)),)
        out.append(c.pred(MODE_OPEN_LOOP, fc_open, fb_rows[first], ys_rows[first], details=unseen))
    return out


def _outcome(c: _MachineFold) -> Prediction:
    """The open-loop belief over the final state (crossed with the labels shown, under the
    ``"label_set"`` readout) through the outcome table of the training pushes."""
    fd, tr = c.fd, c.fd.train
    final_q_tr = np.asarray(
        [r[len(s) - 1] for r, s in zip(c.q_tr, tr.states, strict=True)], np.int64
    )
    po = open_loop_outcome(
        c.outcome_readout,
        c.table,
        point(c.q_all[:, 0], c.n_q),
        c.x,
        c.length,
        point(final_q_tr, c.n_q),
        tr.outputs,
        fd.outcome_train,
        c.n_y,
        fd.n_outcomes,
    )
    outcome_fb = outcome_fallback(fd)[:, None, :]
    return c.pred(MODE_OUTCOME, po[:, None, :], outcome_fb, fd.outcome_test[:, None])


def _training(c: _MachineFold) -> Prediction:
    """The fit on the training pushes themselves (open loop from Λ(s_0))."""
    tr = c.fd.train
    tx = tr.padded_inputs()
    to, _ = forward_out(c.table, point(c.q_tr[:, 0], c.n_q), tx, c.n_y, states=False)
    return c.pred(MODE_TRAINING, to, c.out_fb(tx), tr.padded_outputs())


def machine_predictions(
    machine: cx.Machine,
    fd: FoldData,
    *,
    horizons: Sequence[int],
    filter_outputs: bool,
    backoff: str = "none",
    modes: Collection[str] | None = None,
    to_end: bool = True,
    outcome: str = "final_state",
) -> list[Prediction]:
    """Every mode's predictions of an extracted machine on a fold's test pushes (module rules;
    one function per mode above); ``backoff`` (:data:`BACKOFFS`): its table completed by
    :func:`state_backoff`; ``outcome``: the outcome mode's readout (``outcome.READOUTS``);
    ``modes``: only these (:data:`MODES`, None = all; the report draws
    three); ``to_end`` False: no forecast to the push's end (the forecast rows run only
    max(horizons) steps). Open loop without forecast runs only the rows from k = 0: the
    forecast's B·T rows are most of the cost on the full grid."""
    want = wanted(modes)
    c = _MachineFold(machine, fd, backoff, outcome)
    preds: list[Prediction] = []
    if want(MODE_ONE_STEP):
        preds.append(_one_step(c))
    if want(MODE_NEXT_STATE):
        preds.append(_next_state(c))
    if want(MODE_FILTERED):
        preds.append(_filtered(c, filter_outputs))
    if want(MODE_FORECAST) or want(MODE_OPEN_LOOP):
        preds += _forecasts(
            c, horizons if want(MODE_FORECAST) else None, want(MODE_OPEN_LOOP), to_end
        )
    if want(MODE_OUTCOME):
        preds.append(_outcome(c))
    if want(MODE_TRAINING):
        preds.append(_training(c))
    return preds
