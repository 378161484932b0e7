"""Lookup baselines that memorise the training pushes, with probabilities.

Each lookup gives a test push at origin step k a set of weighted training "neighbours"; the
distribution of the label at step k + j is the neighbours' label votes at that (absolute) step
(a neighbour whose push is shorter votes nothing; no votes = no mass -> the shared fallback).
The rows then go through the one scorer and the one smoothing rule like every method.

* ``nearest_push_k1`` / ``nearest_push_k5``: the training pushes nearest in the action
  parameters (``FoldData.actions_*``, the z-scored motor features), the same for every k. k = 1
  votes every training push within :data:`TIE_TOLERANCE` (relative) of the nearest distance, so
  the symmetric ±1 degree twins of a dense grid both count; k = 5 votes the 5 nearest (ties at
  the fifth broken by training order). The outcome row of k = 1 is the ``nearest neighbour``
  baseline's (the same neighbours).
* ``nearest_state_k1`` / ``nearest_state_k5``: the training states nearest to the observed
  state s_k among the training pushes' states at the same step index k (the fold's normalised,
  weighted vectors, as the machine sees them); the neighbour's label h steps later is copied.
  No outcome row.
* ``action_table``: the training pushes in the same (speed, start position, angle // 5, step)
  cell: the label frequencies of the cell at each step, and its outcome frequencies.

Modes: one step (origin k = t - 1, column 0), forecast h and to the end, open loop (k = 0),
outcome. Filtered and next state do not apply (no belief, no quantized state).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np
from scipy.spatial import cKDTree

from experiments.evaluate.backoff import Lookup
from experiments.evaluate.folds import FoldData, flat
from experiments.evaluate.forward import shift_rows
from experiments.evaluate.keys import (
    LOOKUP_ACTION_TABLE,
    LOOKUP_PUSH_K1,
    LOOKUP_PUSH_K5,
    LOOKUP_STATE_K1,
    LOOKUP_STATE_K5,
    MODE_FORECAST,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
)
from experiments.evaluate.modes import wanted
from experiments.evaluate.outcome import outcome_fallback
from experiments.evaluate.scoring import Prediction

__all__ = [
    "ANGLE_BUCKET_DEG",
    "TIE_TOLERANCE",
    "action_table_weights",
    "lookup_predictions",
    "nearest_push_weights",
    "neighbour_votes",
    "state_neighbours",
]

# Distances within this relative tolerance of the nearest one are ties (all voted): the
# symmetric neighbours of a grid point differ only in the last bits of their z-scored distance.
TIE_TOLERANCE = 1e-9
ANGLE_BUCKET_DEG = 5
_K = 5


def _nearest_sets(d: np.ndarray, k: int) -> np.ndarray:
    """float [B, Bt] weights from distances d [B, Bt]: k = 1 -> every point within the tie
    tolerance of the row's minimum (equal weights), else the k smallest (stable order)."""
    w = np.zeros(d.shape)
    if not d.size:
        return w
    if k == 1:
        dmin = d.min(axis=1, keepdims=True)
        w[d <= dmin * (1.0 + TIE_TOLERANCE)] = 1.0
        return w
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    np.put_along_axis(w, idx, 1.0, axis=1)
    return w


def nearest_push_weights(actions_test: np.ndarray, actions_train: np.ndarray, k: int) -> np.ndarray:
    """float [B, Bt]: the nearest training pushes of each test push in action parameters
    (Euclidean; k = 1 with ties voted, else the k nearest), weight 1 each."""
    a, b = np.asarray(actions_test, np.float64), np.asarray(actions_train, np.float64)
    d = (
        np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2))
        if len(a)
        else np.zeros((0, len(b)))
    )
    return _nearest_sets(d, k)


def action_table_weights(grid_test: np.ndarray, grid_train: np.ndarray) -> np.ndarray:
    """float [B, Bt]: 1 where the training push has the test push's (start position, speed,
    angle // ANGLE_BUCKET_DEG) cell (``grid_*`` int [B, 3]: start position, speed, angle)."""

    def cell(g):
        g = np.asarray(g, np.int64)
        return np.stack([g[:, 0], g[:, 1], g[:, 2] // ANGLE_BUCKET_DEG], axis=1)

    a, b = cell(grid_test), cell(grid_train)
    return (a[:, None, :] == b[None, :, :]).all(axis=2).astype(np.float64)


def state_neighbours(
    train_states: Sequence[np.ndarray], query: np.ndarray, step: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(neighbour push int [R, K] (-1 = none), weight float [R, K]) of query states float [R, D]
    each at its step index ``step`` int [R], among the training pushes' states at that same
    index (k = 1 with ties voted, else the k nearest). One KD-tree per step index."""
    n_r = len(query)
    lens = np.asarray([len(s) for s in train_states], np.int64)
    found: list[tuple[np.ndarray, list[np.ndarray]]] = []
    width = 1
    for t in np.unique(step):
        rows = np.flatnonzero(step == t)
        pushes = np.flatnonzero(lens > t)
        if not len(pushes):
            continue
        pts = np.stack([train_states[j][t] for j in pushes])
        tree = cKDTree(pts)
        kk = min(k, len(pushes))
        dist, at = tree.query(query[rows], k=kk)
        dist, at = dist.reshape(len(rows), kk), at.reshape(len(rows), kk)
        if k == 1:
            radius = dist[:, 0] * (1.0 + TIE_TOLERANCE)
            balls = tree.query_ball_point(query[rows], radius, p=2.0)
            sets = [
                pushes[np.sort(np.asarray(b, np.int64))] if len(b) else pushes[at[i]]
                for i, b in enumerate(balls)
            ]
        else:
            sets = [pushes[a] for a in at]
        width = max(width, max((len(s) for s in sets), default=1))
        found.append((rows, sets))
    nb = np.full((n_r, width), -1, np.int64)
    for rows, sets in found:
        for r, s in zip(rows, sets, strict=True):
            nb[r, : len(s)] = s
    return nb, (nb >= 0).astype(np.float64)


def neighbour_votes(
    labels: np.ndarray, nb: np.ndarray, w: np.ndarray, start: np.ndarray, n_t: int, n_l: int
):
    """float [R, n_t, L]: column j = the normalised votes of neighbours ``nb`` [R, K] (weights w)
    for their label at step start + j (``labels`` int [Bt, T], -1 = none)."""
    n_r = len(nb)
    out = np.zeros((n_r, n_t, n_l))
    t_max = labels.shape[1]
    safe = np.maximum(nb, 0)
    rows = np.arange(n_r)[:, None] * n_l
    for j in range(n_t):
        col = start[:, None] + j  # [R, 1]
        lab = np.where((nb >= 0) & (col < t_max), labels[safe, np.minimum(col, t_max - 1)], -1)
        ok = lab >= 0
        idx = (rows + lab)[ok]
        out[:, j] = np.bincount(idx, weights=w[ok], minlength=n_r * n_l).reshape(n_r, n_l)
    mass = out.sum(axis=2, keepdims=True)
    return np.divide(out, mass, out=np.zeros_like(out), where=mass > 0)


def _push_rows(w: np.ndarray, ii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dense push weights [B, Bt] -> padded neighbour lists of forecast rows (push ii)."""
    width = max(int((w > 0).sum(axis=1).max(initial=0)), 1)
    nb = np.full((len(w), width), -1, np.int64)
    ww = np.zeros((len(w), width))
    for i, row in enumerate(w):
        at = np.flatnonzero(row > 0)
        nb[i, : len(at)], ww[i, : len(at)] = at, row[at]
    return nb[ii], ww[ii]


def lookup_predictions(
    fd: FoldData, *, horizons: Sequence[int], modes: Collection[str] | None = None
) -> list[Prediction]:
    """Every lookup's predictions on a fold's test pushes (module docstring)."""
    want = wanted(modes)
    tr, te = fd.train, fd.test
    n_y, n_c = fd.n_outputs, fd.n_outcomes
    x, y = te.padded_inputs(), te.padded_outputs()
    n_t = x.shape[1]
    length = np.asarray([len(v) for v in te.inputs], np.int64)
    y_tr = tr.padded_outputs()
    out_fb = Lookup(flat(tr.inputs), flat(tr.outputs), n_y)
    xs, ii, kk = shift_rows(x, length)
    ys_rows, _, _ = shift_rows(y, length)
    if not (want(MODE_FORECAST) or want(MODE_ONE_STEP)):  # open loop only: rows from k = 0
        rows = np.flatnonzero(kk == 0)
        xs, ii, kk, ys_rows = xs[rows], ii[rows], kk[rows], ys_rows[rows]
    fb_rows = out_fb(xs)
    details = (("stored_pushes", float(len(tr))),)

    push_sets = {
        LOOKUP_PUSH_K1: nearest_push_weights(fd.actions_test, fd.actions_train, 1),
        LOOKUP_PUSH_K5: nearest_push_weights(fd.actions_test, fd.actions_train, _K),
    }
    if fd.grid_train is not None and fd.grid_test is not None:
        push_sets[LOOKUP_ACTION_TABLE] = action_table_weights(fd.grid_test, fd.grid_train)
    rows_nb = {name: _push_rows(w, ii) for name, w in push_sets.items()}
    if len(ii):
        query = np.stack([te.states[i][k] for i, k in zip(ii, kk, strict=True)])
        for name, k in ((LOOKUP_STATE_K1, 1), (LOOKUP_STATE_K5, _K)):
            rows_nb[name] = state_neighbours(tr.states, query, kk, k)

    preds: list[Prediction] = []
    for name, (nb, w) in rows_nb.items():
        fc = neighbour_votes(y_tr, nb, w, kk, n_t, n_y)  # [R, T, L]

        def pred(mode, probs, fb, targets, horizon=None, _name=name):
            preds.append(Prediction(_name, mode, horizon, probs, fb, targets, 0, details))

        if want(MODE_ONE_STEP):
            one = np.zeros((len(te), n_t, n_y))
            one[ii, kk] = fc[:, 0]
            pred(MODE_ONE_STEP, one, out_fb(x), y)
        if want(MODE_FORECAST):
            for h in (*horizons, None):
                if h is None:
                    pred(MODE_FORECAST, fc, fb_rows, ys_rows)
                elif h <= n_t:
                    cut = slice(h - 1, h)
                    pred(MODE_FORECAST, fc[:, cut], fb_rows[:, cut], ys_rows[:, cut], h)
        if want(MODE_OPEN_LOOP):
            first = kk == 0
            pred(MODE_OPEN_LOOP, fc[first], fb_rows[first], ys_rows[first])
    if want(MODE_OUTCOME):
        fb = outcome_fallback(fd)[:, None, :]
        target = fd.outcome_test[:, None]
        for name, w in push_sets.items():
            if name == LOOKUP_PUSH_K1:
                continue  # the ``nearest neighbour`` baseline's outcome row
            po = w @ np.eye(n_c)[fd.outcome_train] if w.size else np.zeros((len(w), n_c))
            s = po.sum(axis=1, keepdims=True)
            po = np.divide(po, s, out=np.zeros_like(po), where=s > 0)
            preds.append(
                Prediction(name, MODE_OUTCOME, None, po[:, None, :], fb, target, 0, details)
            )
    return preds
