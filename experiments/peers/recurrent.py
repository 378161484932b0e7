"""The recurrent network (``experiments.peers.network``, an LSTM or a GRU) as a peer.

It reads the same normalised state vector the machine quantizes, the push's motor features and
its own previous label, early-stopped on a validation part of the training pushes. *one step* /
*filtered*: teacher forced on the observed states and labels (it sees everything the filtered
machine sees); *forecast* from step k: ``observed_until = k`` (its own predictions fed back after
k); *open loop*: from step 0; *outcome*: the outcome of the training push whose own open-loop
forecast (``[T, Y]`` distributions) is nearest to the test push's (L2, ties averaged) -- the
network predicts labels, and this maps its forecast to an outcome by the training pushes, as the
machine's p(o | final state) does. Each row's ``inner`` is the same network fitted on the inner
split's fit part and predicting its selection part. The compiled programs are shared by every fit
and prediction of the same padded shapes (``network.bucket``): folds of about the same size
compile once.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from experiments.config import CompareConfig
from experiments.evaluate import (
    MODE_FILTERED,
    MODE_ONE_STEP,
    FoldData,
    Prediction,
    inner_fold,
    selection_split,
)
from experiments.evaluate.backoff import Lookup
from experiments.evaluate.folds import flat
from experiments.evaluate.forward import shift_rows
from experiments.events import Sequences
from experiments.peers.common import forecast_predictions, outcome_prediction, with_test
from experiments.peers.registry import PEERS, PeerSpec

__all__ = ["Recurrent", "RecurrentFit", "recurrent_predictions", "to_push_sequences"]


def to_push_sequences(seqs: Sequences, actions: np.ndarray, n_outputs: int, n_steps: int):
    """A fold side as ``network.PushSequences`` padded to ``n_steps``: the (normalised) state
    vectors the machine sees, the push's motor features, the labels."""
    from experiments.peers.network import PushSequences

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
    from experiments.peers.network import PushSequences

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


def _n_steps(fd: FoldData) -> int:
    return max((len(x) for x in (*fd.train.inputs, *fd.test.inputs)), default=0)


@dataclasses.dataclass(frozen=True)
class Recurrent:
    """The recurrent peer: ``[compare.network]`` with its cell set to this peer's (``key``)."""

    cfg: CompareConfig
    key: str = "lstm"
    label: str = PEERS["lstm"].label

    def fit(self, train: FoldData, *, inner: FoldData | None, seed: int) -> RecurrentFit:
        """The network fitted on ``train``'s training pushes (and on ``inner``'s fit part).
        The time input is scaled by the fold's longest push (training and test: the pushes'
        lengths, no label), as the test pushes are padded to it."""
        from experiments.peers.network import fit_recurrent

        net = dataclasses.replace(self.cfg.network, cell=self.key)
        fits = []
        for fd in (train, inner):
            if fd is None:
                fits.append(None)
                continue
            n_t = _n_steps(fd)
            seqs = to_push_sequences(fd.train, fd.actions_train, fd.n_outputs, n_t)
            fits.append(fit_recurrent(seqs, net))
        return RecurrentFit(self, train, inner, n_t=_n_steps(train), fits=tuple(fits))


@dataclasses.dataclass(frozen=True, eq=False)
class RecurrentFit:
    """The fitted network (``fits[0]``: (model, report) on all the training pushes; ``fits[1]``:
    on the inner split's fit part, or None)."""

    peer: Recurrent
    train: FoldData
    inner: FoldData | None
    n_t: int
    fits: tuple

    @property
    def size(self) -> int:
        return int(self.fits[0][1].n_parameters)

    @property
    def learn_seconds(self) -> float:
        return float(sum(f[1].seconds for f in self.fits if f is not None))

    def predict(
        self,
        test: FoldData,
        *,
        horizons: Sequence[int],
        filter_outputs: bool,
        backoff: str,
        outcome: str = "final_state",
    ) -> list[Prediction]:
        """Details per row: ``train_seconds``, ``epochs``, ``n_parameters`` (of the network
        fitted on all the training pushes). ``filter_outputs``, ``backoff`` and ``outcome`` do not
        apply (it always reads the observed labels; it always has mass; its outcome is its
        own)."""
        key, width = self.peer.key, self.peer.cfg.network.hidden
        preds = _rows(key, width, self.fits[0], with_test(self.train, test), horizons)
        if self.inner is None:
            return preds
        by_key = {
            (p.mode, p.horizon): p for p in _rows(key, width, self.fits[1], self.inner, horizons)
        }
        return [dataclasses.replace(p, inner=by_key.get((p.mode, p.horizon))) for p in preds]


def _nearest(a: np.ndarray, b: np.ndarray, chunk: int = 16) -> np.ndarray:
    """bool [A, B]: per row of ``a`` the rows of ``b`` at the least squared L2 distance (ties
    within a relative 1e-9), computed in chunks of ``a`` (the full [A, B, F] difference does not
    fit the memory on the full grid)."""
    out = np.zeros((len(a), len(b)), bool)
    if not out.size:
        return out
    for lo in range(0, len(a), chunk):
        d = ((a[lo : lo + chunk, None, :] - b[None, :, :]) ** 2).sum(axis=2)
        out[lo : lo + chunk] = d <= d.min(axis=1, keepdims=True) * (1 + 1e-9)
    return out


def _rows(method: str, size: int, fit, fd: FoldData, horizons: Sequence[int]) -> list[Prediction]:
    """The fitted network's rows of ``fd``'s test pushes, every mode (module docstring); ``size``:
    the table's size column (the cell's width; the parameters are in the details)."""
    model, report = fit
    tr, te, n_y = fd.train, fd.test, fd.n_outputs
    n_t = max(_n_steps(fd), model.t_max)
    train = to_push_sequences(tr, fd.actions_train, n_y, n_t)
    test = to_push_sequences(te, fd.actions_test, n_y, n_t)
    details = (
        ("train_seconds", report.seconds),
        ("epochs", float(report.epochs)),
        ("n_parameters", float(report.n_parameters)),
    )
    y = te.padded_outputs()
    n_te, b_te, b_tr = y.shape[1], len(te), len(tr)
    fb_lookup = Lookup(flat(tr.inputs), flat(tr.outputs), n_y)
    x_run = te.padded_inputs()
    xs_run, ii, kk = shift_rows(x_run, test.lengths)
    ys_rows, _, _ = shift_rows(y, test.lengths)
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
    preds += forecast_predictions(
        method, fc, fb_lookup(xs_run), ys_rows, kk, horizons, size, details
    )
    # outcome: the outcome of the training push with the nearest own open-loop forecast
    open_te = np.zeros((b_te, n_t, n_y))
    open_te[ii[kk == 0]] = p_rows[kk == 0]
    open_te = open_te.reshape(b_te, -1)
    po = _nearest(open_te, open_tr).astype(np.float64) @ np.eye(fd.n_outcomes)[fd.outcome_train]
    po /= np.maximum(po.sum(axis=1, keepdims=True), 1e-300)
    preds.append(outcome_prediction(method, po, fd, size, details))
    return preds


def make(cfg: CompareConfig, spec: PeerSpec) -> Recurrent:
    """The registry's factory (one per cell: the key is the cell)."""
    return Recurrent(cfg, spec.key, spec.label)


def recurrent_predictions(
    fd: FoldData, cfg: CompareConfig, *, horizons: Sequence[int], seed: int = 0, cell: str = "lstm"
) -> list[Prediction]:
    """The recurrent peer's rows of one fold (fit on the fold and on its inner split of
    ``cfg.selection_fraction`` seeded by ``seed``, then predict). Raises ImportError when flax
    is missing."""
    inner = inner_fold(fd, *selection_split(len(fd.train), cfg.selection_fraction, seed))
    fitted = make(cfg, PEERS[cell]).fit(fd, inner=inner, seed=seed)
    return fitted.predict(fd, horizons=horizons, filter_outputs=True, backoff="none")
