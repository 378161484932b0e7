"""IOAlergia (AALpy's passive learner of a stochastic Mealy machine) as a peer, given a fair
chance: an (encoding, eps) sweep chosen per mode on the inner split of the training pushes.

It sees only symbols, never the poses. It learns from one of :data:`ENCODINGS`: ``run`` (the
run's own input symbol), ``speed`` (the push's speed class) or ``constant`` (one symbol). With the
time step in the run's symbol no two prefix-tree depths share an input, so every state merges
into one and IOAlergia equals the per-symbol table by construction; the other two give it
recurring symbols to merge on. Every setting of the sweep is learned on the inner split's fit
part and scored on its selection part; per (mode, horizon) the setting with the highest
log-likelihood per step there (ties: accuracy, then sweep order) is learned again on all the
fold's training pushes and predicts the test pushes. Log-likelihood is the criterion because it
is a proper score (accuracy ignores the calibration the fallback and the forecasts depend on).
``[compare] max_traces`` caps the pushes each learning reads (a seeded subsample): AALpy's
prefix tree and merge loop are pure Python, and their cost grows faster than the number of
pushes with the many states the recurring encodings keep.

Its modes: *filtered* = the belief conditioned on every observed output (``cx.forward(...,
outputs=)``; with ``[evaluation] filter_outputs = false`` the open-loop belief); *one step* = the
same pass (a symbols-only learner has no observed state to reset to: its whole observation of the
past is the outputs, as for the persistence and Markov baselines); *forecast h* = open loop from
the filtered belief after step k; *open loop* from its initial state; *outcome* = the open-loop
belief over its final state through p(o | q) counted with the training pushes' filtered final
beliefs (the machine's rule). No next-state mode: its states are not the quantized poses.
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
    MODE_FILTERED,
    MODE_ONE_STEP,
    FoldData,
    Prediction,
    fold_scores,
    inner_fold,
    selection_split,
)
from experiments.evaluate.backoff import Lookup, backed_off
from experiments.evaluate.folds import flat
from experiments.evaluate.forward import forward_chunked, forward_out, point, shift_rows
from experiments.evaluate.outcome import open_loop_outcome
from experiments.peers.common import forecast_predictions, outcome_prediction, with_test
from experiments.peers.registry import PEERS, PeerSpec

__all__ = [
    "ENCODINGS",
    "IOAlergia",
    "IOAlergiaFit",
    "ioalergia_predictions",
    "peer_symbols",
    "smm_predictions",
]

ENCODINGS = ("run", "speed", "constant")
_SPEED = mp.COMPONENTS["motor.speed"][1]  # column of the z-scored speed in FoldData.actions_*


def peer_symbols(fd: FoldData, encoding: str) -> tuple[tuple[np.ndarray, ...], ...]:
    """(training, test) input symbols per push under ``encoding`` (module docstring).

    ``speed``: the index of the push's speed among the distinct speeds of the training pushes (its
    z-scored motor feature; the action is known before the push, no label is read); a test speed
    no training push has gets one more symbol, which the machine never saw.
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
        levels = np.unique(v_tr)
        code_tr = np.searchsorted(levels, v_tr)
        at = np.minimum(np.searchsorted(levels, v_te), max(len(levels) - 1, 0))
        code_te = np.where(levels[at] == v_te, at, len(levels)) if len(levels) else v_te * 0
        return tuple(
            np.full(len(x), c, np.int64) for x, c in zip(tr.inputs, code_tr, strict=True)
        ), tuple(np.full(len(x), c, np.int64) for x, c in zip(te.inputs, code_te, strict=True))
    raise ValueError(f"compare.encodings: unknown encoding {encoding!r}; allowed: {ENCODINGS}")


def _pad(seqs: Sequence[np.ndarray], width: int) -> np.ndarray:
    out = np.full((len(seqs), width), -1, np.int64)
    for i, s in enumerate(seqs):
        out[i, : len(s)] = s
    return out


def smm_predictions(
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
    outcome: str = "final_state",
) -> list[Prediction]:
    """Every mode's predictions of a symbols-only machine from its initial state ``q0``
    (module docstring), fed the symbols ``symbols`` = (training, test) of its encoding;
    ``backoff``: its table completed as every state-based method's (``evaluate.state_backoff``,
    on its own symbols); ``outcome``: the outcome readout, as the machine's
    (``evaluate.outcome.READOUTS``)."""
    tr, te, n_y = fd.train, fd.test, fd.n_outputs
    table = backed_off(
        table,
        backoff,
        np.unique(np.concatenate([*symbols[0], *symbols[1]])),
        flat(symbols[0]),
        flat(tr.outputs),
        n_y,
    )
    y = te.padded_outputs()
    n_t = y.shape[1]
    x_run = te.padded_inputs()
    x = _pad(symbols[1], n_t)
    length = np.asarray([len(v) for v in te.inputs], np.int64)
    fb_lookup = Lookup(flat(tr.inputs), flat(tr.outputs), n_y)  # the one fallback: run symbols
    fb = fb_lookup(x_run)
    b0 = point(np.full(len(te), q0, np.int64), n_states)
    filt, st_f = forward_out(table, b0, x, n_y, outputs=y if filter_outputs else None)
    preds = [
        Prediction(method, MODE_ONE_STEP, None, filt, fb, y, n_states, details),
        Prediction(method, MODE_FILTERED, None, filt, fb, y, n_states, details),
    ]
    # forecasts: open loop from the filtered belief after step k (b0 before the first step)
    beliefs = np.concatenate([b0[:, None, :], st_f], axis=1)  # [B, T+1, Q]
    xs, ii, kk = shift_rows(x, length)
    xs_run, _, _ = shift_rows(x_run, length)
    ys_rows, _, _ = shift_rows(y, length)
    fc = forward_chunked(table, beliefs[ii, kk], xs, n_y)
    preds += forecast_predictions(
        method, fc, fb_lookup(xs_run), ys_rows, kk, horizons, n_states, details
    )
    # outcome: open-loop final belief through p(o | q) (or p(o | q, labels shown)) of the
    # training pushes' final beliefs, filtered on their labels
    x_tr = _pad(symbols[0], max((len(v) for v in tr.inputs), default=0))
    len_tr = np.asarray([len(v) for v in tr.inputs], np.int64)
    b0_tr = point(np.full(len(tr), q0, np.int64), n_states)
    _, st_tr = forward_out(table, b0_tr, x_tr, n_y, outputs=tr.padded_outputs())
    final_tr = st_tr[np.arange(len(tr)), np.maximum(len_tr - 1, 0)] * (len_tr > 0)[:, None]
    po = open_loop_outcome(
        outcome, table, b0, x, length, final_tr, tr.outputs, fd.outcome_train, n_y, fd.n_outcomes
    )
    preds.append(outcome_prediction(method, po, fd, n_states, details))
    return preds


@dataclasses.dataclass(frozen=True)
class _Model:
    """One learned setting: its table, state count, initial state, symbols and learning time."""

    table: cx.Transitions
    n_states: int
    q0: int
    symbols: tuple
    seconds: float


def _learn(fd: FoldData, encoding: str, eps: float, max_traces: int | None, seed: int) -> _Model:
    """IOAlergia on ``fd``'s training pushes in ``encoding`` (at most ``max_traces`` of them, a
    subsample seeded by ``seed``)."""
    from experiments.peers.aalpy import learn_ioalergia, smm_table

    symbols = peer_symbols(fd, encoding)
    keep = np.arange(len(fd.train))
    if max_traces is not None and len(keep) > max_traces:
        keep = np.sort(np.random.default_rng([seed, 2]).permutation(len(keep))[:max_traces])
    traces = [(symbols[0][i], fd.train.outputs[i]) for i in keep]
    t0 = time.perf_counter()
    model = learn_ioalergia(traces, eps)
    seconds = time.perf_counter() - t0
    table, n_states, q0 = smm_table(model)
    if len(table) and int(table.y.max()) >= fd.n_outputs:
        raise ValueError(f"IOAlergia: an output >= n_outputs = {fd.n_outputs}")
    return _Model(table, n_states, q0, symbols, seconds)


@dataclasses.dataclass(frozen=True)
class IOAlergia:
    """The IOAlergia peer with ``[compare]``'s sweep (``encodings`` x ``eps``)."""

    cfg: CompareConfig
    key: str = "ioalergia"
    label: str = PEERS["ioalergia"].label

    @property
    def settings(self) -> list[tuple[str, float]]:
        return [(e, eps) for e in self.cfg.encodings for eps in self.cfg.eps_values]

    def fit(self, train: FoldData, *, inner: FoldData | None, seed: int) -> IOAlergiaFit:
        """Every setting learned on ``inner``'s fit part (the sweep); without ``inner`` only the
        first setting is used."""
        t0 = time.perf_counter()
        settings = self.settings if inner is not None else self.settings[:1]
        sweep = (
            tuple(_learn(inner, e, eps, self.cfg.max_traces, seed) for e, eps in settings)
            if inner is not None
            else ()
        )
        return IOAlergiaFit(self, train, inner, seed, sweep, time.perf_counter() - t0)


@dataclasses.dataclass(eq=False)
class IOAlergiaFit:
    """IOAlergia after the sweep. ``predict`` chooses per (mode, horizon) on the inner split and
    learns each chosen setting on all the training pushes (once; later calls reuse it)."""

    peer: IOAlergia
    train: FoldData
    inner: FoldData | None
    seed: int
    sweep: tuple[_Model, ...]
    selection_seconds: float
    _learned: dict[int, _Model] = dataclasses.field(default_factory=dict)

    @property
    def size(self) -> int:
        """States of the largest chosen machine (0 before ``predict``)."""
        return max((m.n_states for m in self._learned.values()), default=0)

    @property
    def learn_seconds(self) -> float:
        return self.selection_seconds + sum(m.seconds for m in self._learned.values())

    def _model(self, k: int) -> _Model:
        if k not in self._learned:
            enc, eps = self.peer.settings[k]
            self._learned[k] = _learn(self.train, enc, eps, self.peer.cfg.max_traces, self.seed)
        return self._learned[k]

    def predict(
        self,
        test: FoldData,
        *,
        horizons: Sequence[int],
        filter_outputs: bool,
        backoff: str,
        outcome: str = "final_state",
    ) -> list[Prediction]:
        """Details per row: ``eps``, ``encoding`` (index into :data:`ENCODINGS`),
        ``learn_seconds`` (the chosen model's fit), ``selection_seconds`` (the sweep)."""
        kw = {
            "horizons": horizons,
            "filter_outputs": filter_outputs,
            "backoff": backoff,
            "outcome": outcome,
        }
        key, settings = self.peer.key, self.peer.settings
        inner_preds: list[Prediction] = []
        for k, m in enumerate(self.sweep):
            inner_preds += smm_predictions(
                str(k), m.table, m.n_states, m.q0, self.inner, m.symbols, **kw
            )
        best: dict[tuple[str, int | None], int] = {}
        rank: dict[tuple[str, int | None], tuple[float, float, int]] = {}
        for s in fold_scores(inner_preds):
            k = int(s.method)
            ll = s.log_likelihood if math.isfinite(s.log_likelihood) else -math.inf
            acc = s.accuracy if math.isfinite(s.accuracy) else -math.inf
            r = (ll, acc, -k)
            if (s.mode, s.horizon) not in rank or r > rank[(s.mode, s.horizon)]:
                rank[(s.mode, s.horizon)], best[(s.mode, s.horizon)] = r, k
        by_setting = {(int(p.method), p.mode, p.horizon): p for p in inner_preds}
        fd = with_test(self.train, test)
        preds: list[Prediction] = []
        for k in sorted(set(best.values())) if best else [0]:
            enc, eps = settings[k]
            m = self._model(k)
            details = (
                ("eps", eps),
                ("encoding", float(ENCODINGS.index(enc))),
                ("learn_seconds", m.seconds),
                ("selection_seconds", self.selection_seconds),
            )
            symbols = peer_symbols(fd, enc)
            for p in smm_predictions(
                key, m.table, m.n_states, m.q0, fd, symbols, details=details, **kw
            ):
                if not best or best.get((p.mode, p.horizon)) == k:
                    # the chosen setting's inner-split prediction chooses its smoothing weight λ
                    inner_p = by_setting.get((k, p.mode, p.horizon))
                    if inner_p is not None:
                        inner_p = dataclasses.replace(inner_p, method=key)
                    preds.append(dataclasses.replace(p, inner=inner_p))
        return preds


def make(cfg: CompareConfig, spec: PeerSpec) -> IOAlergia:
    """The registry's factory."""
    return IOAlergia(cfg, spec.key, spec.label)


def ioalergia_predictions(
    fd: FoldData,
    cfg: CompareConfig,
    *,
    horizons: Sequence[int],
    filter_outputs: bool,
    seed: int,
    backoff: str = "none",
) -> list[Prediction]:
    """IOAlergia's rows of one fold (fit on an inner split of ``cfg.selection_fraction`` seeded by
    ``seed``, then predict). Raises ImportError when AALpy is missing."""
    inner = inner_fold(fd, *selection_split(len(fd.train), cfg.selection_fraction, seed))
    fitted = IOAlergia(cfg).fit(fd, inner=inner, seed=seed)
    return fitted.predict(fd, horizons=horizons, filter_outputs=filter_outputs, backoff=backoff)
