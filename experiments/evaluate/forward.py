"""The forward-pass helpers every state-based prediction runs through (one cx.forward kernel)."""

from __future__ import annotations

import numpy as np

import cryssmex_jax as cx
from experiments.evaluate.scoring import normalised
from experiments.events import Sequences

__all__ = [
    "final_belief",
    "forecast_passes",
    "forward_chunked",
    "forward_out",
    "point",
    "quantized",
    "shift_rows",
]

# Rows · T · max(Q, Y) of one forward pass: forecasts run B·T rows of up to T steps; chunking
# the rows bounds a pass's per-step belief and (sequence, row) pairs and its [rows, T, Y] output.
_FORWARD_BLOCK = 10_000_000


def point(q: np.ndarray, n: int) -> np.ndarray:
    """float [R, n] point masses on q int[R] (rows with q < 0 stay empty)."""
    b = np.zeros((len(q), n))
    ok = q >= 0
    b[np.flatnonzero(ok), q[ok]] = 1.0
    return b


def forward_out(table, b0, inputs, n_out, **kw) -> tuple[np.ndarray, np.ndarray | None]:
    """(output_probs normalised [R, T, Y], state_probs [R, T, Q]) of cx.forward (``states=False``:
    None for the state probabilities)."""
    out_p, st_p, _ = cx.forward(table, b0, inputs, n_outputs=n_out, **kw)
    return normalised(out_p), st_p


def forward_chunked(table, b0, inputs, n_out) -> np.ndarray:
    """Normalised open-loop output distributions [R, T, Y], forward run over row chunks."""
    n_r, n_t = inputs.shape
    step = max(1, _FORWARD_BLOCK // max(1, n_t * max(b0.shape[1], n_out)))
    out = np.zeros((n_r, n_t, n_out))
    for lo in range(0, n_r, step):
        rows = slice(lo, lo + step)
        out[rows] = forward_out(table, b0[rows], inputs[rows], n_out, states=False)[0]
    return out


def final_belief(table, b0, inputs, n_out) -> np.ndarray:
    """float [R, Q]: the open-loop belief after each row's last step (padding, ``-1``, carries
    it), forward run over row chunks so that no pass holds more than ``_FORWARD_BLOCK`` cells of
    its [rows, T, Q] belief history; all zero where the row lost its mass."""
    n_r, n_t = inputs.shape
    if n_t == 0:
        return np.array(b0, np.float64)
    step = max(1, _FORWARD_BLOCK // max(1, n_t * max(b0.shape[1], n_out)))
    out = np.zeros((n_r, b0.shape[1]))
    for lo in range(0, n_r, step):
        rows = slice(lo, lo + step)
        out[rows] = forward_out(table, b0[rows], inputs[rows], n_out)[1][:, -1]
    return out


def forecast_passes(
    table, b0, xs, kk, n_out, *, steps: int | None, open_loop: bool
) -> tuple[np.ndarray, np.ndarray | None]:
    """(forecast [R, S, Y], open loop [R0, T, Y] or None) of the forecast rows ``xs`` (row r
    starts at step ``kk[r]`` of its push, belief ``b0[r]``): every row run ``steps`` steps (None:
    to its push's end), and the rows from k = 0 run to their end for the open loop (from the
    same pass when it ran them in full). A row's distributions do not depend on the other rows
    of its pass, so a shorter pass gives the same first steps, bit for bit."""
    full = steps is None or steps >= xs.shape[1]
    fc = forward_chunked(table, b0, xs if full else xs[:, :steps], n_out)
    if not open_loop:
        return fc, None
    first = kk == 0
    return fc, fc[first] if full else forward_chunked(table, b0[first], xs[first], n_out)


def quantized(quantize, seqs: Sequences) -> np.ndarray:
    """int64 [B, T_max + 1]: Λ(s_0..s_T) of every push (one quantize call), -1 after its end."""
    n_t = max((len(x) for x in seqs.inputs), default=0)
    out = np.full((len(seqs), n_t + 1), -1, np.int64)
    if not len(seqs):
        return out
    q = np.asarray(quantize(np.concatenate(seqs.states)), dtype=np.int64)
    k = 0
    for i, s in enumerate(seqs.states):  # one slice per push, not per step
        out[i, : len(s)] = q[k : k + len(s)]
        k += len(s)
    return out


def shift_rows(a: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forecast rows of a [B, T] step array: row (i, k) = a[i, k:] padded with -1, k < T_i.

    Returns (rows [R, T], push index [R], start step k [R]).
    """
    n_t = a.shape[1]
    ii, kk = np.nonzero(np.arange(n_t)[None, :] < length[:, None])
    cols = kk[:, None] + np.arange(n_t)[None, :]
    rows = np.where(cols < n_t, a[ii[:, None], np.minimum(cols, n_t - 1)], -1)
    rows = np.where(cols < length[ii][:, None], rows, -1)
    return rows, ii, kk
