"""Where a machine's open-loop forecast loses its sharpness, on one fold (``study_fold.py``'s).

Reads a machine that ``study_fold.py --machine`` wrote for the same fold and arguments (or the
run's ``folds/<split>/<k>/machine.json``) and
forecasts the fold's test (or, with ``--inner``, selection) pushes from every observed state
Λ(s_k), h steps ahead, six ways (and one per prior weight):

* ``belief``: the evaluation's forecast (``cx.forward`` open loop, the belief over states);
* ``anchor``: the same steps, but after each one the belief is put back on its most likely
  state (a point rollout: does the spread of the belief cost accuracy, or the cells?);
* ``time``: the belief rollout with the machine's unseen (state, symbol) pairs filled first by
  :func:`time_backoff` (the state's rows at the nearest observed time step, or contact-phase
  code, of the same speed), then by the evaluation's back-off;
* ``by y_t``: the belief rollout of the cells crossed with the previous output, (Λ(s_k), y_k)
  with y_0 the resting label, its transitions counted again on the training pushes and completed
  by the evaluation's back-off (:func:`by_previous_output`: do the cells lose what the label
  they were entered with tells?);
* ``prior w`` (``--prior-weights``): the crossed cells of ``by y_t`` drawn toward Markov's
  p(y | x, y_t) as a Dirichlet prior of w events (:func:`markov_prior`);
* ``cells``: the h-step table of the cells, p(y_{k+h} | Λ(s_k), x_{k+h}) counted on the
  training pushes (no rollout at all: what the cell at k tells about the label h steps later;
  the input symbol fixes the speed and the step);
* ``nearest``: the nearest training state at the same step (``lookups.state_neighbours``), the
  lookup the machine is compared with.

Each row: accuracy (no mass falls back to the per-symbol distribution, as the evaluation does)
and the belief's mean largest state probability at that horizon (1 = a point; for ``cells``
the fraction of queries whose (cell, symbol) was seen in training).

Then the one-step forecast taken apart (``one_step``): its accuracy on the steps whose label
stays and on those where it changes, at (state, symbol) pairs the machine saw and at those the
back-off filled, and from each previous label the predicted and the true next labels.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/study_forecast.py configs/full_grid.toml \\
        --dataset runs/full_grid/dataset.npz --split start_positions --inner \\
        --machine m.json --out forecast.json
"""

from __future__ import annotations

import json

import numpy as np

import cryssmex_jax as cx
from benchmarks.study_fold import fold_arguments, study_fold
from experiments.evaluate.backoff import Lookup, backed_off
from experiments.evaluate.folds import alphabet, flat
from experiments.evaluate.forward import point, quantized, shift_rows
from experiments.evaluate.lookups import neighbour_votes, state_neighbours
from experiments.evaluate.modes import machine_table
from mjx_polyflap._labels import input_radices

HORIZONS = (1, 5, 10)


def _accuracy(probs: np.ndarray, fallback: np.ndarray, target: np.ndarray) -> float:
    """Accuracy of probs [R, Y] (rows without mass take ``fallback``) on target [R] (-1 = none)."""
    ok = target >= 0
    p = np.where((probs.sum(axis=1) > 0)[:, None], probs, fallback)
    return float((np.argmax(p, axis=1) == target)[ok].mean())


def _rollout(table, b0, xs, n_y, anchor: bool):
    """Output distributions [R, H, Y] and the largest state probability [R, H] of h = 1..H."""
    n_r, n_h = xs.shape
    out = np.zeros((n_r, n_h, n_y))
    peak = np.zeros((n_r, n_h))
    b = b0
    for t in range(n_h):
        o, s, _ = cx.forward(table, b, xs[:, t : t + 1], n_outputs=n_y)
        o, s = o[:, 0], s[:, 0]
        out[:, t] = o / np.maximum(o.sum(axis=1, keepdims=True), 1e-300)
        peak[:, t] = s.max(axis=1)
        if anchor:
            s = point(np.where(s.sum(axis=1) > 0, s.argmax(axis=1), -1), s.shape[1])
        b = np.where((xs[:, t] >= 0)[:, None], s, b)
    return out, peak


def fold_machine(path: str) -> cx.Machine:
    """The machine at ``path`` for the fold's states, which ``study_fold`` has normalised: a run's
    fold machine carries its fold's normaliser, which is dropped (applied twice it would move
    every state); ``study_fold.py --machine`` writes one without."""
    with open(path) as f:
        return cx.Machine.from_json(f.read()).with_normalizer(None)


def time_backoff(table: cx.Transitions, alphabet: np.ndarray, t_radix: int) -> cx.Transitions:
    """``table`` completed at its unseen (state, symbol) pairs by the state's rows at the same
    symbol's nearest observed time step (symbol = ... * t_radix + t; ties: both, averaged), as
    probabilities; a state with no row of that speed keeps no row (the evaluation's back-off
    then fills it). Observed pairs are unchanged (their probabilities)."""
    prob = table.prob
    rows_q, rows_x, rows_y, rows_n, rows_w = [table.q], [table.x], [table.y], [table.next_q], [prob]
    alphabet = np.unique(alphabet)
    for q in np.unique(table.q):
        at = np.flatnonzero(table.q == q)
        seen = np.unique(table.x[at])
        for x in np.setdiff1d(alphabet, seen):
            same = seen[seen // t_radix == x // t_radix]
            if not len(same):
                continue
            gap = np.abs(same % t_radix - x % t_radix)
            near = same[gap == gap.min()]
            pick = at[np.isin(table.x[at], near)]
            rows_q.append(table.q[pick])
            rows_x.append(np.full(len(pick), x))
            rows_y.append(table.y[pick])
            rows_n.append(table.next_q[pick])
            rows_w.append(prob[pick] / len(near))
    cat = [np.concatenate(r) for r in (rows_q, rows_x, rows_y, rows_n, rows_w)]
    return cx.Transitions.from_rows(*cat)


def previous_outputs(outputs: np.ndarray, rest: int) -> np.ndarray:
    """int [B, T+1]: y_t, the label each state s_t was entered with (y_0 = ``rest``), from the
    padded outputs [B, T] (-1 = padding)."""
    return np.concatenate([np.full((len(outputs), 1), rest), outputs], axis=1)


def by_previous_output(
    q_tr: np.ndarray, tr, rest: int, n_y: int
) -> tuple[cx.Transitions, np.ndarray]:
    """(the transitions of the states Λ(s_t) * n_y + y_t, counted on the training pushes ``tr``
    whose quantized states are ``q_tr`` [B, T+1]; the crossed states [B, T+1], -1 = padding)."""
    prev = previous_outputs(tr.padded_outputs(), rest)
    crossed = np.where((q_tr >= 0) & (prev >= 0), q_tr * n_y + prev, -1)
    x, y = tr.padded_inputs(), tr.padded_outputs()
    live = y >= 0
    table = cx.Transitions.from_rows(
        crossed[:, :-1][live], x[live], y[live], crossed[:, 1:][live], np.ones(live.sum(), np.int64)
    )
    return table, crossed


def markov_prior(crossed: cx.Transitions, tr, rest: int, n_y: int, weight: float) -> cx.Transitions:
    """The crossed cells' rows (``by_previous_output``'s counts) drawn toward Markov's
    p(y | x, y_t) as a Dirichlet prior of ``weight`` events: at a seen pair (c, x) with n events,
    p(y, c' | c, x) = (n(c, x, y, c') + weight · p_M(y | x, y_c) · p(c' | c, x, y)) / (n + weight),
    where p(c' | c, x, y) is the pair's own next state when it emitted y, else where the training
    events of (x, y) went. Unseen pairs stay unseen (the evaluation's back-off fills them)."""
    prev = previous_outputs(tr.padded_outputs(), rest)[:, :-1]
    x, y = tr.padded_inputs(), tr.padded_outputs()
    live = y >= 0
    markov: dict[tuple[int, int], np.ndarray] = {}
    for xi, pi, yi in zip(x[live], prev[live], y[live], strict=True):
        markov.setdefault((int(xi), int(pi)), np.zeros(n_y))[yi] += 1.0
    goes: dict[tuple[int, int], dict[int, float]] = {}
    for xi, yi, ci, ni in zip(crossed.x, crossed.y, crossed.next_q, crossed.count, strict=True):
        d = goes.setdefault((int(xi), int(yi)), {})
        d[int(ci)] = d.get(int(ci), 0.0) + float(ni)
    rows: list[tuple[int, int, int, int, float]] = []
    keys = crossed.q * (crossed.x.max() + 1) + crossed.x
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    stops = np.r_[starts[1:], len(keys)]
    for a, b in zip(starts, stops, strict=True):
        c, xi = int(crossed.q[a]), int(crossed.x[a])
        cnt = crossed.count[a:b].astype(float)
        n = cnt.sum()
        for k in range(a, b):
            rows.append(
                (c, xi, int(crossed.y[k]), int(crossed.next_q[k]), cnt[k - a] / (n + weight))
            )
        m = markov.get((xi, c % n_y))
        if m is None or weight <= 0:
            continue
        m = m / m.sum()
        for yi in np.flatnonzero(m):
            own = crossed.y[a:b] == yi
            if own.any():
                nxt = {
                    int(q): float(w)
                    for q, w in zip(crossed.next_q[a:b][own], cnt[own], strict=True)
                }
            else:
                nxt = goes.get((xi, int(yi)), {int(yi): 1.0})  # crossed state (0, y) if none
            tot = sum(nxt.values())
            for q, w in nxt.items():
                rows.append((c, xi, int(yi), q, weight * m[yi] * w / tot / (n + weight)))
    arr = np.asarray(rows, dtype=np.float64)
    return cx.Transitions.from_rows(*(arr[:, i].astype(np.int64) for i in range(4)), arr[:, 4])


def one_step_breakdown(pred, prev, target, seen, n_y) -> dict:
    """The one-step forecast's accuracy by (pair seen?, label stays?) and, from each previous
    label, the counts of the predicted and of the true next labels. ``pred`` [R] the argmax
    labels, ``prev`` / ``target`` [R] y_k and y_{k+1} (-1 = none), ``seen`` bool [R]: the machine
    observed the (state, symbol) pair (else the back-off filled it)."""
    ok = target >= 0
    right, stays = pred == target, prev == target
    out = {}
    for name, k in (
        ("label stays", stays),
        ("label changes", ~stays),
        ("seen, stays", seen & stays),
        ("seen, changes", seen & ~stays),
        ("backed off, stays", ~seen & stays),
        ("backed off, changes", ~seen & ~stays),
    ):
        k = k & ok
        acc = float(right[k].mean()) if k.any() else float("nan")
        out[name] = {"share": float(k.sum() / max(ok.sum(), 1)), "accuracy": acc}
    out["from"] = {
        int(y): {
            "predicted": np.bincount(pred[ok & (prev == y)], minlength=n_y).tolist(),
            "true": np.bincount(target[ok & (prev == y)], minlength=n_y).tolist(),
        }
        for y in range(n_y)
        if (ok & (prev == y)).any()
    }
    return out


def main(argv=None) -> dict:
    ap = fold_arguments(__doc__.split("\n\n")[0])
    ap.add_argument(
        "--prior-weights",
        type=lambda v: [float(w) for w in v.split(",") if w],
        default=[],
        help="comma-separated Dirichlet weights of Markov's prior on the crossed cells",
    )
    a = ap.parse_args(argv)
    if not a.machine:
        raise SystemExit(
            "--machine: the machine JSON study_fold.py wrote for this fold, or the run's "
            "folds/<split>/<k>/machine.json"
        )
    cfg, fd = study_fold(a)
    machine = fold_machine(a.machine)
    n_y, n_q, h_max = fd.n_outputs, machine.n_states, max(HORIZONS)
    te, tr = fd.test, fd.train
    table = machine_table(machine, fd, cfg.evaluation.backoff)
    x, y = te.padded_inputs(), te.padded_outputs()
    length = np.asarray([len(v) for v in te.inputs], np.int64)
    q_te, q_tr = quantized(machine.quantize, te), quantized(machine.quantize, tr)
    xs, ii, kk = shift_rows(x, length)
    ys, _, _ = shift_rows(y, length)
    xs, ys = xs[:, :h_max], ys[:, :h_max]
    fb = Lookup(flat(tr.inputs), flat(tr.outputs), n_y)(xs)  # [R, H, Y]
    b0 = point(q_te[ii, kk], n_q)
    sim = cfg.sim_config()
    radices = dict(input_radices(sim.encoding, sim.push))  # the clock is the last digit
    t_radix = radices.get("time_step", radices.get("contact_phase", 1))
    timed = machine_table(machine, fd, "none")
    timed = time_backoff(timed, alphabet(fd), t_radix) if t_radix > 1 else timed
    timed = backed_off(
        timed,
        cfg.evaluation.backoff,
        alphabet(fd),
        flat(tr.inputs),
        flat(tr.outputs),
        n_y,
    )
    counted, _ = by_previous_output(q_tr, tr, fd.rest_output, n_y)
    crossed = backed_off(
        counted, cfg.evaluation.backoff, alphabet(fd), flat(tr.inputs), flat(tr.outputs), n_y
    )
    priors = {
        w: backed_off(
            markov_prior(counted, tr, fd.rest_output, n_y, w),
            cfg.evaluation.backoff,
            alphabet(fd),
            flat(tr.inputs),
            flat(tr.outputs),
            n_y,
        )
        for w in a.prior_weights
    }
    prev_te = previous_outputs(y, fd.rest_output)
    b0_crossed = point(q_te[ii, kk] * n_y + prev_te[ii, kk], n_q * n_y)
    rows = {}
    for name, tab, start, anchor in (
        ("belief", table, b0, False),
        ("anchor", table, b0, True),
        ("time", timed, b0, False),
        ("by y_t", crossed, b0_crossed, False),
        *((f"prior {w:g}", tab, b0_crossed, False) for w, tab in priors.items()),
    ):
        out, peak = _rollout(tab, start, xs, n_y, anchor)
        if name == "belief":
            first = out[:, 0]
        rows[name] = {
            h: (_accuracy(out[:, h - 1], fb[:, h - 1], ys[:, h - 1]), float(peak[:, h - 1].mean()))
            for h in HORIZONS
        }
    # The cells' h-step table from the training pushes: (Λ(s_k), x_{k+h}) -> y_{k+h}.
    xt, yt = tr.padded_inputs(), tr.padded_outputs()
    lt = np.asarray([len(v) for v in tr.inputs], np.int64)
    xts, it, kt = shift_rows(xt, lt)
    yts, _, _ = shift_rows(yt, lt)
    x_codes = np.unique(np.concatenate([flat(tr.inputs), flat(te.inputs)]))
    rows["cells"] = {}
    for h in HORIZONS:
        key_tr = q_tr[it, kt] * len(x_codes) + np.searchsorted(x_codes, xts[:, h - 1])
        ok = yts[:, h - 1] >= 0
        keys, inv = np.unique(key_tr[ok], return_inverse=True)
        counts = np.zeros((len(keys), n_y))
        np.add.at(counts, (inv, yts[ok, h - 1]), 1.0)
        key_te = q_te[ii, kk] * len(x_codes) + np.searchsorted(x_codes, np.maximum(xs[:, h - 1], 0))
        pos = np.clip(np.searchsorted(keys, key_te), 0, max(len(keys) - 1, 0))
        hit = (keys[pos] == key_te) if len(keys) else np.zeros(len(key_te), bool)
        probs = np.where(hit[:, None], counts[pos], 0.0)
        rows["cells"][h] = (_accuracy(probs, fb[:, h - 1], ys[:, h - 1]), float(hit.mean()))
    # The nearest training state at the same step, its label h steps later.
    query = np.stack([te.states[i][k] for i, k in zip(ii, kk, strict=True)])
    nb, w = state_neighbours(tr.states, query, kk, 1)
    votes = neighbour_votes(yt, nb, w, kk, h_max, n_y)
    rows["nearest"] = {
        h: (_accuracy(votes[:, h - 1], fb[:, h - 1], ys[:, h - 1]), 1.0) for h in HORIZONS
    }
    # The one-step forecast taken apart: label kept or changed, pair seen or backed off.
    raw = machine.transitions
    radix = int(max(raw.x.max(initial=0), xs.max(initial=0))) + 1
    seen = np.isin(q_te[ii, kk] * radix + xs[:, 0], raw.q.astype(np.int64) * radix + raw.x)
    p1 = np.where((first.sum(axis=1) > 0)[:, None], first, fb[:, 0])
    split = one_step_breakdown(p1.argmax(axis=1), prev_te[ii, kk], ys[:, 0], seen, n_y)
    out = {"fold": a.fold, "split": a.split, "inner": a.inner, "set": a.set, "states": n_q}
    out["one_step"] = split
    out["rows"] = {k: {str(h): v for h, v in r.items()} for k, r in rows.items()}
    for name, r in rows.items():
        cells = "  ".join(f"h={h}: {acc:.3f} ({side:.2f})" for h, (acc, side) in r.items())
        print(f"{name:<8} {cells}")
    for name, v in split.items():
        if name != "from":
            print(f"one step, {name:<20} share {v['share']:.3f}  accuracy {v['accuracy']:.3f}")
    for y0, v in split["from"].items():
        print(f"one step from label {y0}: predicted {v['predicted']}, true {v['true']}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
