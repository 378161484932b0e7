"""The one sparse transition type and the one forward pass over it (docs/cryssmex.md §2, §5; Jacobsson 2006 §5).

:class:`Transitions` holds the observed rows ``(q, x, y, q', n)`` of a substochastic
sequential machine, sorted by ``(q, x, y, q')``; it keeps the counts (what CrySSMEx
extracted, serialised losslessly) and gives the probabilities
``p(q', y | q, x) = n(q, x, y, q') / n(q, x)``. A model given by probabilities (AALpy's
IOAlergia) is the same type with float weights in ``count``.

:func:`forward` pushes a batch of state distributions through it along input sequences.
Every prediction mode is this one function:

=========================  ==========================================================
open loop                  ``forward(t, b0, xs, n_outputs=Y)``
filtered on outputs        ``outputs=ys`` (``-1`` = not observed at that step)
filtered on states         ``observed_states=qs`` (``-1`` = not observed)
one step                   ``observed_states`` given at every step
forecast from step ``k``   ``observed_states`` (and/or ``outputs``) up to ``k``, ``-1`` after
=========================  ==========================================================

Why NumPy and not a jitted JAX kernel: input alphabets are sparse (codes up to 10^5, a few
thousand used), so a step gathers, per sequence, only the rows with that sequence's input
(``searchsorted`` + ``bincount``, vectorised over the batch; the Python loop is over the
~60 steps only). A dense JAX version would touch every row for every sequence and step
(``B·T·R``, ~10^9 for the full grid) or need an ``[n_states, n_inputs, ...]`` table.
``bincount`` sums in a fixed order, so results are bit-identical run to run.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from cryssmex_jax._errors import InputError

__all__ = ["Transitions", "check_symbols", "forward"]


@dataclasses.dataclass(frozen=True, eq=False)
class Transitions:
    """Observed transitions ``n(q, x, y, q')``, sorted lexicographically by (q, x, y, next_q).

    Fields (R = number of distinct observed transitions):
        q, x, y, next_q: int64[R]
        count: int64[R] event counts (an extracted machine), or float64[R] weights (a model
            given by probabilities); rows of one ``(q, x)`` are normalised by their sum.
    """

    q: np.ndarray
    x: np.ndarray
    y: np.ndarray
    next_q: np.ndarray
    count: np.ndarray

    def __post_init__(self) -> None:
        for name in ("q", "x", "y", "next_q"):
            a = np.asarray(getattr(self, name), np.int64).reshape(-1)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        c = np.asarray(self.count).reshape(-1)
        c = c.astype(np.int64) if c.dtype.kind in "iub" or c.size == 0 else c.astype(np.float64)
        c.setflags(write=False)
        object.__setattr__(self, "count", c)
        n = self.q.shape[0]
        if any(getattr(self, f.name).shape[0] != n for f in dataclasses.fields(self)):
            raise ValueError("Transitions: fields q, x, y, next_q, count must have the same length")
        if n == 0:
            return
        for name in ("q", "x", "y", "next_q"):
            if getattr(self, name).min() < 0:
                raise ValueError(f"Transitions.{name}: must be >= 0")
        if not (np.all(np.isfinite(self.count)) and np.all(self.count > 0)):
            raise ValueError("Transitions.count: must be finite and > 0")
        key = np.stack([self.q, self.x, self.y, self.next_q], axis=1)  # [R, 4]
        diff = key[1:] - key[:-1]
        first = np.argmax(diff != 0, axis=1)  # first differing column of consecutive rows
        if np.any(diff[np.arange(n - 1), first] <= 0):
            raise ValueError(
                "Transitions: rows must be distinct and sorted by (q, x, y, next_q); "
                "use Transitions.from_rows for unsorted rows"
            )

    @classmethod
    def from_rows(cls, q, x, y, next_q, weight) -> Transitions:
        """Build from unsorted rows; duplicate ``(q, x, y, next_q)`` rows are summed and rows of
        weight 0 dropped. Integer weights stay counts; float weights (probabilities) stay floats."""
        q, x, y, nq = (np.asarray(a, dtype=np.int64).reshape(-1) for a in (q, x, y, next_q))
        w = np.asarray(weight).reshape(-1)
        if not (q.shape == x.shape == y.shape == nq.shape == w.shape):
            raise ValueError(
                "Transitions.from_rows: q, x, y, next_q, weight must have equal length"
            )
        if w.size and (np.any(~np.isfinite(w)) or np.any(w < 0)):
            raise ValueError("Transitions.from_rows: weights must be finite and >= 0")
        keep = w > 0
        q, x, y, nq, w = q[keep], x[keep], y[keep], nq[keep], w[keep]
        if q.size:
            keys = np.stack([q, x, y, nq], axis=1)
            uniq, inv = np.unique(keys, axis=0, return_inverse=True)  # sorted by (q, x, y, nq)
            summed = np.bincount(inv.reshape(-1), weights=w, minlength=uniq.shape[0])
            w = summed.astype(np.int64) if w.dtype.kind in "iu" else summed
            q, x, y, nq = uniq[:, 0], uniq[:, 1], uniq[:, 2], uniq[:, 3]
        return cls(q=q, x=x, y=y, next_q=nq, count=w)

    def __len__(self) -> int:
        return int(self.q.shape[0])

    # ----------------------------------------------------------------- derived (cached)
    @functools.cached_property
    def input_symbols(self) -> np.ndarray:
        """int64[k]: the distinct input symbols of the rows, sorted."""
        return np.unique(self.x)

    @functools.cached_property
    def pair_start(self) -> np.ndarray:
        """int64[P]: first row of each observed pair ``(q, x)`` (rows of a pair are contiguous)."""
        if not len(self):
            return np.zeros(0, np.int64)
        key = np.stack([self.q, self.x], axis=1)
        starts = np.concatenate([[True], np.any(key[1:] != key[:-1], axis=1)])
        return np.flatnonzero(starts)

    @functools.cached_property
    def pair_end(self) -> np.ndarray:
        """int64[P]: one past the last row of each observed pair."""
        return np.append(self.pair_start[1:], len(self)).astype(np.int64)

    @functools.cached_property
    def pair_total(self) -> np.ndarray:
        """int64[P] (or float64[P]): ``n(q, x) = Σ_{y, q'} n(q, x, y, q')`` of each observed pair."""
        if not len(self):
            return np.zeros(0, self.count.dtype)
        return np.add.reduceat(self.count, self.pair_start)

    @functools.cached_property
    def row_total(self) -> np.ndarray:
        """[R]: ``n(q, x)`` of each row's pair."""
        return np.repeat(self.pair_total, self.pair_end - self.pair_start)

    @functools.cached_property
    def prob(self) -> np.ndarray:
        """float64[R]: ``p(q', y | q, x) = n(q, x, y, q') / n(q, x)`` (rows of a pair sum to 1)."""
        return self.count / self.row_total if len(self) else np.zeros(0)

    @functools.cached_property
    def _by_input(self) -> np.ndarray:
        """int64[R]: row order by (x, q, y, q') -- a step's rows contiguous, states ascending."""
        return np.argsort(self.x, kind="stable")


_BELOW_PADDING = "below -1 (the padding symbol)"


def _unseen_code(table: Transitions) -> int:
    """A symbol ``table`` has no row for: one past its largest."""
    return int(table.x.max()) + 1 if len(table) else 0


def _as_codes(raw: np.ndarray, table: Transitions) -> np.ndarray:
    """Integer symbols as int64; a uint64 beyond int64, no table's symbol (cast, it would read
    as negative: padding or an error), becomes :func:`_unseen_code`."""
    if raw.dtype.kind == "u" and raw.size and raw.max() > np.iinfo(np.int64).max:
        raw = np.where(raw > np.iinfo(np.int64).max, _unseen_code(table), raw)
    return raw.astype(np.int64)


def check_symbols(table: Transitions, inputs, unseen: str = "error") -> np.ndarray:
    """``inputs`` (any shape, ``-1`` = padding) as int64, checked against ``table``'s symbols.

    ``unseen="error"``: a symbol no row has raises ``cx.InputError`` naming it (as given) and its
    position (a query the machine cannot answer, e.g. a wrong encoding); ``"no_mass"``: allowed,
    its transitions carry no mass (the uncertainty rule counts them as ``log|Y|``), and every such
    symbol is returned as one code the table lacks (one past its largest symbol), so a uint64
    beyond int64 or a code near the int64 limit reaches :func:`forward` as an ordinary unseen
    symbol. Below -1 is always an error."""
    if unseen not in ("error", "no_mass"):
        raise ValueError(f"unseen={unseen!r}; allowed values are 'error', 'no_mass'")
    raw = np.asarray(inputs)
    if raw.size and raw.dtype.kind not in "iu":
        raise InputError(f"input symbols must be integers, got dtype {raw.dtype}")
    sym = table.input_symbols
    xs = _as_codes(raw, table)
    new = (xs >= 0) & ~np.isin(xs, sym)
    bad = (xs < -1) | (new if unseen == "error" else False)
    if np.any(bad):
        at = [int(i) for i in np.argwhere(bad)[0]]
        x = raw[tuple(at)].item()  # a Python int: the symbol as given
        why = (
            _BELOW_PADDING
            if x < -1
            else f"never observed (the machine's {len(sym)} input symbols lie in "
            f"{int(sym.min()) if len(sym) else 0}..{int(sym.max()) if len(sym) else -1}; "
            "unseen='no_mass' gives it no mass)"
        )
        raise InputError(f"input symbol {x} at {at} is {why}")
    if np.any(new):
        xs = np.where(new, _unseen_code(table), xs)
    return xs


def forward(
    table: Transitions,
    init_belief: np.ndarray,
    inputs: np.ndarray,
    *,
    n_outputs: int,
    outputs: np.ndarray | None = None,
    observed_states: np.ndarray | None = None,
    states: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Batched substochastic forward pass (docs/cryssmex.md §5 parsing; the one kernel of every mode).

    Args:
        table: the machine's transitions; states ``0..Q-1`` with ``Q = init_belief.shape[1]``.
        init_belief: float[B, Q] state distributions before step 1 (rows sum to <= 1).
        inputs: int[B, T] input symbols; ``-1`` = padding (the step is skipped: zero output
            row, belief and mass carried); below -1 is an error (``cx.InputError``). A symbol
            the table never saw (a uint64 beyond int64 too) has no mass.
        n_outputs: ``Y``, the output alphabet size.
        outputs: optional int[B, T] observed outputs, ``-1`` = not observed. Where observed,
            the belief after step ``t`` is conditioned on ``y_t`` (filtering); the returned
            ``output_probs[t]`` is still the prediction before seeing ``y_t``.
        observed_states: optional int[B, T] state ids (the quantized observed state vector
            the step's input acts on), ``-1`` = not observed. Where observed, the belief
            is reset to a point mass on it before step ``t`` and the mass restarts at 1.
        states: False skips the [B, T, Q] belief history (``state_probs`` is None): the
            output distributions and masses alone, at a fraction of the memory.

    Rules, per step ``t`` with input ``x``: ``J(y, q') = Σ_q b(q) n(q, x, y, q') / n(q, x)``
    (``b`` the normalised belief); the step's mass is ``m = Σ J``;
    ``output_probs[t] = Σ_q' J(·, q') / m``; the new belief is ``Σ_y J(y, ·) / m``, or, with
    ``y_t`` observed, ``J(y_t, ·) / Σ_q' J(y_t, ·)`` (then ``m = Σ_q' J(y_t, ·)``).
    ``mass[t]`` is the product of the step masses since the start (or the last observed
    state): open loop, the probability that every transition so far was observed in
    training; filtered on outputs, the probability of the observed outputs. A step without
    mass gives all-zero rows, and the belief stays empty until the next observed state.
    The terms ``(b(q) · n) / n(q, x)`` of the states with ``b(q) > 0`` are summed in one
    fixed order (``q`` ascending, then the table's ``(y, q')`` order): same inputs, same bits.

    Returns:
        output_probs float64[B, T, Y], state_probs float64[B, T, Q] (normalised belief after
        the step), mass float64[B, T]; all-zero output/state rows where there is no mass.
    """
    b = np.array(init_belief, dtype=np.float64)
    xs = np.asarray(inputs)
    if b.ndim != 2:
        raise ValueError(f"forward: init_belief must be float[B, Q], got shape {b.shape}")
    n_b, n_q = b.shape
    n_y = int(n_outputs)
    if n_y < 1:
        raise ValueError(f"forward: n_outputs={n_outputs} must be >= 1")
    if xs.ndim != 2 or xs.shape[0] != n_b or (xs.size and xs.dtype.kind not in "iu"):
        raise ValueError(f"forward: inputs must be int[{n_b}, T], got {xs.dtype} {xs.shape}")
    # check_symbols' conversion without its membership test: an unseen symbol has no rows here
    xs = _as_codes(xs, table)
    if xs.size and xs.min() < -1:
        at = [int(i) for i in np.argwhere(xs < -1)[0]]
        raise InputError(f"input symbol {xs[tuple(at)]} at {at} is {_BELOW_PADDING}")
    ys = _optional(outputs, xs.shape, "outputs", n_y)
    qs = _optional(observed_states, xs.shape, "observed_states", n_q)
    if len(table) and (table.q.max() >= n_q or table.next_q.max() >= n_q):
        raise ValueError(f"forward: the table refers to a state >= Q = {n_q}")
    if len(table) and table.y.max() >= n_y:
        raise ValueError(f"forward: the table refers to an output >= n_outputs = {n_y}")
    if np.any(b < 0) or not np.all(np.isfinite(b)):
        raise ValueError("forward: init_belief must be finite and >= 0")
    if n_b and b.sum(axis=1).max() > 1.0 + 1e-9:
        row = int(np.argmax(b.sum(axis=1)))
        raise ValueError(
            f"forward: init_belief rows must sum to <= 1 (a distribution over the states, or "
            f"less); row {row} sums to {b[row].sum():.6g}"
        )

    order = table._by_input
    tx, tq, ty, tn = table.x[order], table.q[order], table.y[order], table.next_q[order]
    tc, tt = table.count[order], table.row_total[order]
    tkey = tx * n_q + tq  # non-decreasing: rows are sorted by (q, x, y, q'), so by (x, q) here
    run = b.sum(axis=1)  # [B] mass carried so far
    with np.errstate(invalid="ignore", divide="ignore"):
        b = np.where((run > 0)[:, None], b / run[:, None], 0.0)
    n_t = xs.shape[1]
    out_p = np.zeros((n_b, n_t, n_y))
    st_p = np.zeros((n_b, n_t, n_q)) if states else None
    mass = np.zeros((n_b, n_t))
    rows_b = np.arange(n_b)
    for t in range(n_t):  # T is ~60: a loop over steps, vectorised over the batch and the rows
        x = xs[:, t]
        valid = x >= 0
        if qs is not None:
            seen = valid & (qs[:, t] >= 0)
            point = np.zeros((n_b, n_q))
            point[rows_b, np.maximum(qs[:, t], 0)] = 1.0
            b = np.where(seen[:, None], point, b)
            run = np.where(seen, 1.0, run)
        # Only sequences that still carry mass do work this step (padding carries its belief).
        live = valid & (run > 0)
        idx = np.flatnonzero(live)
        n_l = idx.shape[0]
        # One (sequence, row) pair per row of (x, q) with b(q) > 0 (a zero-belief state's rows
        # add nothing); every sum below runs over these pairs in their order, never over a dense
        # [L, Y, Q] joint (with the next state as the output that is Q^2 cells a sequence). A
        # sequence with no pair (its input or its states' (q, x) never seen) gets step mass 0.
        bl = b[idx]
        l_nz, q_nz = np.nonzero(bl)  # l ascending, then q ascending: the table's order
        key = x[idx][l_nz] * n_q + q_nz
        lo = np.searchsorted(tkey, key, side="left")
        cnt = np.searchsorted(tkey, key, side="right") - lo
        start = np.cumsum(cnt) - cnt
        nz = np.repeat(np.arange(key.shape[0]), cnt)  # [P] belief entry of each pair
        row = lo[nz] + (np.arange(nz.shape[0]) - start[nz])  # [P] table row
        w = bl[l_nz, q_nz][nz] * tc[row] / tt[row]  # [P] J's terms b(q) n(q, x, y, q') / n(q, x)
        pl, py, pn = l_nz[nz], ty[row], tn[row]
        step = np.bincount(pl, weights=w, minlength=n_l)  # [L] Σ J
        out_l = np.bincount(pl * n_y + py, weights=w, minlength=n_l * n_y).reshape(n_l, n_y)
        nb = np.bincount(pl * n_q + pn, weights=w, minlength=n_l * n_q).reshape(n_l, n_q)
        factor = step
        if ys is not None:
            y_l = ys[idx, t]
            cond = y_l >= 0
            hit = py == y_l[pl]  # the pairs of the observed output
            picked = np.bincount(
                pl[hit] * n_q + pn[hit], weights=w[hit], minlength=n_l * n_q
            ).reshape(n_l, n_q)
            nb = np.where(cond[:, None], picked, nb)
            factor = np.where(cond, np.bincount(pl[hit], weights=w[hit], minlength=n_l), step)
        with np.errstate(invalid="ignore", divide="ignore"):
            out_p[idx, t] = np.where((step > 0)[:, None], out_l / step[:, None], 0.0)
            nb = np.where((factor > 0)[:, None], nb / factor[:, None], 0.0)
        lost = valid & ~live  # the belief stays empty until a reset
        b[lost], run[lost] = 0.0, 0.0
        b[idx] = nb  # all zero, and run 0, where the step had no mass
        run[idx] *= factor
        if states:
            st_p[:, t] = b
        mass[:, t] = run
    return out_p, st_p, mass


def _optional(
    a: np.ndarray | None, shape: tuple[int, ...], name: str, size: int
) -> np.ndarray | None:
    if a is None:
        return None
    v = np.asarray(a)
    if v.shape != shape or (v.size and v.dtype.kind not in "iu"):
        raise ValueError(f"forward: {name} must be int{list(shape)}, got {v.dtype} {v.shape}")
    v = v.astype(np.int64)
    if v.size and (v.min() < -1 or v.max() >= size):
        raise ValueError(f"forward: {name} must lie in -1..{size - 1}")
    return v
