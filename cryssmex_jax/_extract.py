"""The CrySSMEx loop (Jacobsson 2006, §3.5; docs/cryssmex.md §4).

Pure core: :func:`init` builds the :class:`ExtractContext` and the :class:`ExtractState` of
an event set, :func:`step` maps a state to the next accepted iteration or names why the loop
stops (``STOP_REASONS``); :func:`extract` is the one impure loop (timing, progress callback,
checkpoints). A checkpoint is exactly an ``ExtractState`` plus the config.

One iteration: candidates of the output phase (a pair with two outputs above the noise floor),
else of the next-state phase, weakest first; splits are tried in that order and the first
whose merge does not give back a partition seen before is the iteration (docs/cryssmex.md §4
for the rules, docs/design/noise-and-stopping.md for the variants and stop reasons).

Four compiled units (``split``, ``count``, ``equivalence``, ``merge``), jitted here at the
driver. The state carries the leaf every event vector reached, so an iteration
never re-quantizes. Capacities grow geometrically and event counts are padded to buckets, so
the number of compiles is logarithmic in the final size and the folds of one experiment share
every program; a padded run is bit-identical to an unpadded one
(``ExtractContext.build(..., pad=False)``). Why these sizes: docs/design/capacities.md.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cryssmex_jax._checkpoint import Checkpointer, check_compatible
from cryssmex_jax._compiled import cached_jit, release_if_crowded
from cryssmex_jax._config import ExtractConfig
from cryssmex_jax._equivalence import equivalence_blocks
from cryssmex_jax._events import Events
from cryssmex_jax._histogram import Analysis, count
from cryssmex_jax._machine import Machine, Transitions
from cryssmex_jax._quantizer import (
    INTERNAL,
    LEAF,
    Quantizer,
    compact,
    grow,
    init_quantizer,
    merge,
    merge_redirect,
    nearest_child,
    split,
)
from cryssmex_jax._scale import exponent_for, rescale

STOP_REASONS = (
    "deterministic",
    "no split possible",
    "split undone by merge",
    "exploded",
    "patience",
    "max_iterations",
)


@dataclasses.dataclass(frozen=True)
class IterationRecord:
    """One history entry (iteration 0 = the initial one-state machine). Entropies in nats."""

    iteration: int
    n_states: int
    sum_n_HY: float  # Σ_(q,x) n(q,x)·H_Y(q,x)
    sum_n_HQ: float  # Σ_(q,x) n(q,x)·H_Q(q,x)
    n_nondeterministic: int  # observed (q, x) pairs with more than one (y, q')
    n_noise: int = 0  # events on transitions the noise rule treats as noise (min_split_events)
    tries: int = 0  # candidate splits tried for this iteration (0 for iteration 0)
    seconds: float = dataclasses.field(default=0.0, compare=False)  # wall time of the iteration


@dataclasses.dataclass(frozen=True)
class ExtractResult:
    """What :func:`extract` returns."""

    machine: Machine
    converged: bool  # True iff no split candidate is left (deterministic up to noise)
    stop_reason: str  # one of STOP_REASONS
    history: tuple[IterationRecord, ...]
    iterations: int  # accepted iterations (len(history) - 1: history includes iteration 0)


# Capacity floors and growth factors (measured choices: docs/design/capacities.md).
QCAP_MIN = 64  # states
MCAP_MIN = 4096  # distinct transitions
CAP_GROWTH = 2  # factor between successive capacities (states; a machine's node capacity)
# The extractor's quantizer arrays start at max(initial_capacity, NODE_MIN) nodes and grow x8:
# node-sized work is small (a descent costs O(path), not O(nodes)), so large steps cost little.
NODE_MIN = 1024
NODE_GROWTH = 8
# State capacities of split, equivalence and merge grow x4 (64, 256, 1024): each step is a
# program of each; the state-sized work is small next to the per-event and per-cell passes
# (equivalence: [qcap, qcap] tables beside its 10^5-10^6 cells). count keeps x2 (its scap).
STATE_GROWTH = 4
# Transition-list lengths: nb / 4^k (ExtractContext.tcap); count's and the equivalence's sorts
# cost by the list's rows, so larger steps slow the warm run.
TCAP_STEP = 4
N_MIN = 1024  # events (padded event count)
SYMBOLS_MIN = 8  # distinct input / output symbols (padded value tables)
CCAP_MIN = QCAP_MIN * MCAP_MIN  # equivalence cells: the full table at the floors


def _capacity(n: int, floor: int, growth: int = CAP_GROWTH) -> int:
    """The least ``floor · growth^k`` >= ``n``: node, state and row capacities grow by
    ``CAP_GROWTH``; symbol tables and the equivalence cell list by 2."""
    c = floor
    while c < n:
        c *= growth
    return c


def _state_capacity(n_states: int) -> int:
    """The state capacity (the split's, equivalence's and merge's ``qcap``; count's ``scap``
    grows x2, see ExtractContext.count) of ``n_states`` states: QCAP_MIN x STATE_GROWTH^k."""
    return _capacity(n_states, QCAP_MIN, STATE_GROWTH)


def bucket(n: int, floor: int = N_MIN) -> int:
    """The padded size of ``n`` events: the least of ``floor·2^k`` and ``floor·3·2^(k-1)``
    that is >= n (at most 1.5x the data, so a 5 % change of N rarely changes the bucket)."""
    c = floor
    while True:
        if c >= n:
            return c
        if c * 3 // 2 >= n:
            return c * 3 // 2
        c *= 2


def _split_descend(
    quant, vectors, vectors_t, nodes, q, x, label, sel, min_events, n_valid, gcap, n_labels, chunk
):
    """Split (``_quantizer.split``), then move the vectors of the split cells one level down.

    ``vectors`` float32 [2N, D] (states then next states, each half padded after ``n_valid``),
    ``vectors_t`` the same feature-major [D, 2N], ``nodes`` int32 [2N] their leaves. Returns the
    split quantizer, the new leaves and whether some cell's vectors (padding excluded) now
    reach two different leaves (else the split moved no event: the partition is unchanged).

    A split cell's children are fresh leaves, so its vectors move exactly one level
    (``nearest_child``); the other rows keep their leaves.
    """
    n = q.shape[0]
    q1 = split(quant, vectors[:n], q, x, label, sel, gcap, n_labels, min_events, n_valid)
    valid = jnp.arange(n, dtype=jnp.int32) < n_valid
    live = jnp.concatenate([valid, valid])
    moved = (q1.kind[nodes] == INTERNAL) & live
    # A split cell gets one group per label at most.
    max_children = n_labels if n_labels > 0 else gcap
    new = nearest_child(q1, vectors_t, nodes, live, max_children, chunk)
    cap = q1.capacity
    lo = jax.ops.segment_min(jnp.where(moved, new, cap), nodes, num_segments=cap)
    hi = jax.ops.segment_max(jnp.where(moved, new, -1), nodes, num_segments=cap)
    return q1, new, jnp.any((hi >= 0) & (lo != hi))


def _count_nodes(quant, nodes, x, y, ranks, min_events, n_valid, min_fraction, scap, tcap):
    """``count`` of the leaves ``nodes`` int32 [2N] (states, then next states): the halves are
    sliced inside the program, not as two eager copies before it."""
    n = x.shape[0]
    return count(
        quant, nodes[:n], nodes[n:], x, y, ranks, min_events, n_valid, min_fraction, scap, tcap
    )


def _merge_nodes(quant, nodes, block, survivor):
    """Merge (``_quantizer.merge``) and the leaf every vector reaches afterwards."""
    return merge(quant, block, survivor), merge_redirect(quant, block, survivor)[nodes]


def _equivalence_rows(an: Analysis, qcap: int, mode: str, x_cap: int, xy_cap: int, cell_cap: int):
    """The equivalence (``equivalence_blocks``) on the kept rows of ``an``'s transition list.

    Noise transitions are left out (a stray event must not keep two true twins apart): the kept
    rows are compacted to the front of a list as long as the analysis's (``tcap`` rows), so the
    program is keyed by the count's list length and not by a second row capacity (fewer
    programs)."""
    valid_rows = an.t_first & ~an.t_noise
    n = an.t_first.shape[0]
    rows = compact(valid_rows, n, n)
    valid = rows < n
    r = jnp.clip(rows, 0, n - 1)
    return equivalence_blocks(
        an.t_q[r],
        an.t_x[r],
        an.t_y[r],
        an.t_next[r],
        valid,
        an.n_q,
        an.n_states,
        qcap,
        mode,
        x_cap,
        xy_cap,
        cell_cap,
    )


# The compiled units (jit at the driver, none inside the kernels; ``cached_jit`` is ``jax.jit``
# unless an application set a module cache directory: then a later process loads them, _compiled).
_count = cached_jit(_count_nodes, static_argnames=("scap", "tcap"))
_split = cached_jit(_split_descend, static_argnames=("gcap", "n_labels", "chunk"))
_merge = cached_jit(_merge_nodes)
_equivalence = cached_jit(
    _equivalence_rows, static_argnames=("qcap", "mode", "x_cap", "xy_cap", "cell_cap")
)


def compiled_functions() -> dict:
    """The jitted units (for compile counting: ``f._cache_size()``)."""
    return {
        "count": _count,
        "split": _split,
        "merge": _merge,
        "equivalence": _equivalence,
    }


@dataclasses.dataclass(frozen=True)
class _Phase:
    """Candidate pairs of one phase, weakest first."""

    output: bool  # labels are outputs (True) or next states (False)
    q: np.ndarray  # int [n]
    x: np.ndarray  # int [n]
    groups: np.ndarray  # groups a split on the pair makes (its outputs or next states)
    weak: bool = False  # noise-level pairs (fewer than 2 groups of >= min_split_events events)


@dataclasses.dataclass(frozen=True)
class HostAnalysis:
    """Host copies of the Analysis numbers the loop needs (derived from the state's arrays)."""

    n_states: int
    n_trans: int
    n_equiv_rows: int  # distinct transitions that are not noise (the equivalence's rows)
    n_equiv_cells: int  # (row, state) cells the equivalence reads (Analysis.n_equiv_cells)
    n_nondet: int
    n_noise: int
    sum_nHY: float
    sum_nHQ: float
    phases: tuple[_Phase, ...]  # output phase (if any pair has 2 kept outputs), then next state
    weak: tuple[_Phase, ...]  # the same for the noise-level pairs
    partition: jax.Array = dataclasses.field(repr=False, compare=False)  # Analysis.partition [2 nb]
    n: int = 0  # real events (rows of each half of ``partition``)

    @functools.cached_property
    def fingerprint(self) -> str:
        """Hash of the canonical event partition (the valid rows of both halves). Computed when
        first asked: the loop asks only for accepted partitions and their candidates after the
        merge, not for every count (hashing 2N ids costs a few ms at 10^6 events)."""
        part = np.asarray(self.partition)
        nb = part.shape[0] // 2
        h = hashlib.sha256(part[: self.n])  # the two halves' bytes in a row, without a copy
        h.update(part[nb : nb + self.n])
        return h.hexdigest()


def _host_analysis(an: Analysis, n: int) -> HostAnalysis:
    """Host copy of ``an``; ``n`` = real events (the arrays may be padded, see ExtractContext)."""
    k = int(an.n_pairs)
    pq, px, pn = (np.asarray(a)[:k] for a in (an.pair_q, an.pair_x, an.pair_n))
    phases, weak = [], []
    for output, sig, groups, score in (
        (True, an.pair_ny_sig, an.pair_ny, an.pair_nHY),
        (False, an.pair_nq_sig, an.pair_nq, an.pair_nHQ),
    ):
        sig, groups = np.asarray(sig)[:k], np.asarray(groups)[:k]
        score = np.asarray(score)[:k]
        for is_weak, cand in (
            (False, np.flatnonzero(sig > 1)),
            (True, np.flatnonzero((groups > 1) & (sig < 2))),
        ):
            # Weakest first: largest n·H, ties by larger n, then lower q, then lower x (host
            # side: only the observed pairs, a few thousand, are sorted).
            o = cand[np.lexsort((px[cand], pq[cand], -pn[cand], -score[cand]))]
            if len(o):
                (weak if is_weak else phases).append(
                    _Phase(output, pq[o], px[o], groups[o], is_weak)
                )
    return HostAnalysis(
        n_states=int(an.n_states),
        n_trans=int(an.n_trans),
        n_equiv_rows=int(np.count_nonzero(np.asarray(an.t_first) & ~np.asarray(an.t_noise))),
        n_equiv_cells=int(an.n_equiv_cells),
        n_nondet=int(an.n_nondet),
        n_noise=int(an.n_noise),
        # Host sums in float64 over the observed pairs only: the same bits whatever the padding.
        sum_nHY=float(np.sum(np.asarray(an.pair_nHY)[:k], dtype=np.float64)),
        sum_nHQ=float(np.sum(np.asarray(an.pair_nHQ)[:k], dtype=np.float64)),
        phases=tuple(phases),
        weak=tuple(weak),
        partition=an.partition,
        n=n,
    )


def _candidates(h: HostAnalysis, cfg: ExtractConfig) -> list[tuple[_Phase, list[int]]]:
    """Candidate splits: (phase, indices into its pairs), at most ``max_split_tries`` per phase.

    Noise-level candidates first (one per phase: every weak state at once in ``"all"`` mode,
    the weakest pair in ``"weakest"`` mode; accepted only if they add no state, see ``step``),
    then the others. The output phase comes first (docs/cryssmex.md §4); with ``next_state_fallback`` its
    candidates exhausted (e.g. identical vectors with different outputs), the next-state
    phase is tried.
    """
    out = []
    take = slice(None) if cfg.next_state_fallback else slice(0, 1)
    phases = h.weak[take] + h.phases[take]
    for ph in phases:
        # One noise-level try per phase: on the robot's sparse pairs nearly every pair is weak,
        # and trying each on its own made an iteration cost up to 2 x max_split_tries merges.
        limit = 1 if ph.weak else cfg.max_split_tries
        singles = [[i] for i in range(len(ph.q))]
        if cfg.split == "weakest":
            out += [(ph, c) for c in singles[:limit]]
            continue
        # First index of every state (the weakest pair of each state), in weakest order.
        _, first_idx = np.unique(ph.q, return_index=True)
        first = sorted(int(i) for i in first_idx)
        cands = [first] + [c for c in singles if c != first]
        out += [(ph, c) for c in cands[:limit]]
    return out


@dataclasses.dataclass(frozen=True)
class ExtractState:
    """Everything one extraction needs to resume (a checkpoint is this plus the config).

    =============  =======================  ============================================
    quantizer      Quantizer                the CVQ (docs/cryssmex.md §3) at its capacity
    node           int32 [2 N_b]            leaf reached by every state vector, then every
                                            next-state vector, each half padded from N to
                                            the bucket N_b (``ExtractContext``; derived from the
                                            quantizer, kept so an iteration never
                                            re-quantizes; checkpoints store the [2N] rows)
    iteration      int                      accepted iterations so far
    best, since    int                      max |Q| so far; iterations since it rose (patience)
    seen           tuple[str, ...]          fingerprints of every accepted partition
    history        tuple[IterationRecord]   iteration 0 .. iteration
    analysis       Analysis                 the SSM of (quantizer, node): a cache, recomputed
                                            on restore, not saved
    host           HostAnalysis             host copy of ``analysis`` (cache, not saved)
    =============  =======================  ============================================
    """

    quantizer: Quantizer
    node: jax.Array
    iteration: int
    best: int
    since: int
    seen: tuple[str, ...]
    history: tuple[IterationRecord, ...]
    analysis: Analysis = dataclasses.field(compare=False, repr=False)
    host: HostAnalysis = dataclasses.field(compare=False, repr=False)


# Bytes: the CPU client takes a host buffer aligned to this as the device buffer, without a copy.
_HOST_ALIGN = 64


def _host_buffer(shape: tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised host array whose data start on a ``_HOST_ALIGN``-byte boundary."""
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    raw = np.empty(size + _HOST_ALIGN, np.uint8)
    start = -raw.ctypes.data % _HOST_ALIGN
    return raw[start : start + size].view(dtype).reshape(shape)


def _on_device(a: np.ndarray) -> jax.Array:
    """``a`` on the default device; on CPU an aligned ``a`` becomes the device buffer itself, so
    the 50 MB vector arrays of 10^6 events are not copied. ``a`` must not change afterwards."""
    return jax.device_put(a, may_alias=True)


@dataclasses.dataclass(frozen=True)
class ExtractContext:
    """Static context of one extraction: the events on the device, symbol ranks, the config.

    The event rows are padded from N to ``nb`` = :func:`bucket` (N) (zero vectors, symbol 0;
    masked by ``n_valid`` in every kernel) and the symbol value tables to a power of two, so
    event sets of similar size share the compiled units (module docstring). The vectors are
    multiplied by ``2**scale_exponent`` (``_scale``: exact; 0 for data of ordinary magnitude),
    so their squared distances neither overflow nor underflow float32.
    """

    cfg: ExtractConfig
    events: Events
    vectors: jax.Array  # float32 [2 nb, D]: states (N rows + padding), then next states (same)
    vectors_t: jax.Array  # float32 [D, 2 nb]: the same, feature-major (the split's descent)
    x: jax.Array  # int32 [nb]
    y: jax.Array  # int32 [nb]
    ranks: tuple  # dense symbol ranks (x_rank [nb], y_rank [nb], x_values, y_values (padded))
    nb: int  # padded event count
    n_valid: jax.Array  # int32 []: N, the real events
    scale_exponent: int = 0  # the vectors are the events' x 2**scale_exponent

    @classmethod
    def build(cls, events: Events, cfg: ExtractConfig, pad: bool = True) -> ExtractContext:
        """``pad=False``: no padding (nb = N; the tests compare it with the padded run)."""
        n, d = events.n_events, events.dim
        nb = bucket(n) if pad else n

        def rows(a, dtype=np.int32):
            out = _host_buffer((nb, *a.shape[1:]), dtype)
            out[:n], out[n:] = a, 0
            return out

        def table(v):
            size = _capacity(len(v), SYMBOLS_MIN, growth=2) if pad else len(v)
            return np.concatenate([v, np.full(size - len(v), v[-1], v.dtype)])

        xv, xr = np.unique(events.input, return_inverse=True)
        yv, yr = np.unique(events.output, return_inverse=True)
        # The symbols are int32 (Events), so are their value tables; the ranks are cast in rows.
        ranks = tuple(map(_on_device, (rows(xr), rows(yr), table(xv), table(yv))))
        k = exponent_for(max(np.abs(events.state).max(), np.abs(events.next_state).max()))
        vec = _host_buffer((2 * nb, d), np.float32)
        vec[:n], vec[nb : nb + n] = (rescale(v, k) for v in (events.state, events.next_state))
        vec[n:nb], vec[nb + n :] = 0, 0
        vec_t = _host_buffer((d, 2 * nb), np.float32)
        vec_t[...] = vec.T
        return cls(
            cfg=cfg,
            events=events,
            vectors=_on_device(vec),
            vectors_t=_on_device(vec_t),
            x=_on_device(rows(events.input)),
            y=_on_device(rows(events.output)),
            ranks=ranks,
            nb=nb,
            n_valid=jnp.asarray(n, jnp.int32),
            scale_exponent=k,
        )

    def machine(self, st: ExtractState) -> Machine:
        """The machine extracted at state ``st``."""
        return _to_machine(self, st)

    @property
    def n(self) -> int:
        return self.events.n_events

    def padded_nodes(self, node) -> jax.Array:
        """int32 [2N] leaves (a checkpoint's) -> the padded [2 nb] layout (padding at the root;
        it is masked, so where it sits does not matter)."""
        node = np.asarray(node, np.int32)
        out = np.zeros(2 * self.nb, np.int32)
        out[: self.n], out[self.nb : self.nb + self.n] = node[: self.n], node[self.n :]
        return jnp.asarray(out)

    def unpadded_nodes(self, node: jax.Array) -> np.ndarray:
        """int32 [2 nb] -> the [2N] leaves of the real state vectors, then next-state vectors."""
        node = np.asarray(node)
        return np.concatenate([node[: self.n], node[self.nb : self.nb + self.n]])

    def tcap(self, n_trans: int) -> int:
        """Rows of count's transition list for about ``n_trans`` distinct transitions: the
        least of nb / TCAP_STEP^k (k >= 0) that holds 2 x ``n_trans`` (a split rarely doubles
        them, so a recount is rare) and is at least ``MCAP_MIN`` (else nb, the hard bound).
        Anchored at the padded event count and x4 apart, so one event bucket has at most a
        few list lengths (see TCAP_STEP)."""
        c = self.nb
        while c // TCAP_STEP >= max(2 * n_trans, MCAP_MIN):
            c //= TCAP_STEP
        return c

    def count(
        self, quant: Quantizer, node: jax.Array, n_trans: int = 0
    ) -> tuple[Analysis, HostAnalysis]:
        """The analysis of (``quant``, ``node``); ``n_trans``: the distinct transitions expected
        (the previous analysis's), which sizes the transition list; counted again with a longer
        list when it overflowed (same result whatever the list's length)."""
        # Bound on the states, the packed key's factor: the quantizer's leaves (host copy of a
        # [cap] array), rounded up to a capacity so that runs share programs.
        # x2 here, not STATE_GROWTH: scap is also the packed key's state factor, and the
        # count's dense-table / sort choice depends on it (docs/design/capacities.md).
        scap = _capacity(int(np.count_nonzero(np.asarray(quant.kind) == LEAF)), QCAP_MIN)
        tcap = self.tcap(n_trans)
        while True:
            an = _count(
                quant,
                node,
                self.x,
                self.y,
                self.ranks,
                self.cfg.min_split_events,
                self.n_valid,
                np.float32(self.cfg.min_split_fraction),
                scap=scap,
                tcap=tcap,
            )
            n_found = int(an.n_trans)
            if n_found <= tcap:
                return an, _host_analysis(an, self.n)
            tcap = self.tcap(n_found)


def _record(iteration: int, h: HostAnalysis, tries: int, seconds: float) -> IterationRecord:
    return IterationRecord(
        iteration, h.n_states, h.sum_nHY, h.sum_nHQ, h.n_nondet, h.n_noise, tries, seconds
    )


def restore(
    ctx: ExtractContext, quant: Quantizer, node, iteration, best, since, seen, history
) -> ExtractState:
    """An ExtractState from its saved parts (``node`` int32 [2N]; the analysis is recomputed)."""
    node = ctx.padded_nodes(node)
    an, h = ctx.count(quant, node, ctx.nb // 2)
    return ExtractState(quant, node, iteration, best, since, tuple(seen), tuple(history), an, h)


def init(
    events: Events, cfg: ExtractConfig | None = None, *, pad: bool = True
) -> tuple[ExtractContext, ExtractState]:
    """The extraction's context and its state at iteration 0: one leaf, |Q| = 1
    (docs/cryssmex.md §4, first line). ``pad=False``: no event padding (``ExtractContext.build``)."""
    ctx = ExtractContext.build(events, ExtractConfig() if cfg is None else cfg, pad=pad)
    return ctx, _first_state(ctx)


def _first_state(ctx: ExtractContext) -> ExtractState:
    """The state of iteration 0 in ``ctx``: one leaf, the root (node 0), which every vector
    reaches without a comparison, so there is nothing to quantize, only to count."""
    t0 = time.perf_counter()
    quant = init_quantizer(max(ctx.cfg.initial_capacity, NODE_MIN), ctx.events.dim)
    node = jnp.zeros(2 * ctx.nb, jnp.int32)
    an, h = ctx.count(quant, node)
    rec = _record(0, h, 0, time.perf_counter() - t0)
    return ExtractState(quant, node, 0, h.n_states, 0, (h.fingerprint,), (rec,), an, h)


def _try_split(ctx: ExtractContext, st: ExtractState, phase: _Phase, cand: list[int]):
    """Split on the candidate pairs ``cand`` of ``phase``; (quantizer, leaves, moved?)."""
    quant, an, h = st.quantizer, st.analysis, st.host
    n_groups = int(sum(int(phase.groups[i]) for i in cand))
    need = int(quant.n_nodes) + n_groups
    if need > quant.capacity:
        quant = grow(quant, _capacity(need, quant.capacity, NODE_GROWTH))
    qcap = _state_capacity(h.n_states)
    sel = np.full(qcap, -1, np.int32)
    for i in cand:
        sel[int(phase.q[i])] = int(phase.x[i])
    # Labels as dense ranks (same order as the symbols), so the split sorts one packed key.
    label = ctx.ranks[1] if phase.output else an.next_q
    # Next states are < n_states <= qcap (same groups and ids for any bound, _quantizer.split).
    n_labels = int(ctx.ranks[3].shape[0]) if phase.output else qcap
    return _split(
        quant,
        ctx.vectors,
        ctx.vectors_t,
        st.node,
        an.q,
        ctx.x,
        label,
        jnp.asarray(sel),
        1,  # every group becomes a model vector: the noise rule picks pairs, not groups
        ctx.n_valid,
        gcap=quant.capacity,
        n_labels=n_labels,
        chunk=ctx.cfg.chunk_size,
    )


def _merge_step(ctx: ExtractContext, quant: Quantizer, node, an: Analysis, h: HostAnalysis):
    """The merge of ``an``'s equivalent states: (quantizer, leaves), or None when every state
    is a block of its own."""
    qcap = _state_capacity(h.n_states)
    mcap = int(an.t_first.shape[0])  # the equivalence's rows: the count's list (its tcap)
    if qcap * max(mcap, 2) >= 2**31:
        raise ValueError(
            f"extract: {h.n_states} states x {h.n_equiv_rows} distinct transitions exceed the "
            "int32 key range of the equivalence kernel"
        )
    x_cap, y_cap = int(ctx.ranks[2].shape[0]), int(ctx.ranks[3].shape[0])
    # The kernel reads only the observed (row, state) cells: ~10 % of qcap x mcap on the full
    # grid. Capped at the full table, so small runs keep one program per (qcap, mcap).
    ccap = min(_capacity(h.n_equiv_cells, CCAP_MIN, growth=2), qcap * mcap)
    # n(q) padded from the count's [scap] to [qcap] on the host (<= 1,024 ints), so the
    # equivalence is keyed by qcap alone, not by the count's scap too.
    n_q = np.zeros(qcap, np.int32)
    k = min(qcap, int(an.n_q.shape[0]))
    n_q[:k] = np.asarray(an.n_q)[:k]
    block, survivor, n_blocks = _equivalence(
        dataclasses.replace(an, n_q=jnp.asarray(n_q)),
        qcap=qcap,
        mode=ctx.cfg.merge,
        x_cap=x_cap,
        xy_cap=x_cap * y_cap,
        cell_cap=ccap,
    )
    n_blocks = int(n_blocks)
    if n_blocks < 0:  # cannot happen: ccap >= the cells counted in the same analysis
        raise RuntimeError(f"extract: {h.n_equiv_cells} equivalence cells exceed {ccap}")
    if n_blocks == h.n_states:
        return None  # every block one state, its own survivor: the merge would change nothing
    return _merge(quant, node, block, survivor)


def step(ctx: ExtractContext, st: ExtractState) -> tuple[ExtractState, str | None]:
    """One CrySSMEx iteration (docs/cryssmex.md §4): ``(next accepted state, None)``, or
    ``(st, stop reason)`` (one of ``STOP_REASONS``) when the loop ends at ``st``."""
    cfg, h = ctx.cfg, st.host
    if not h.phases:
        return st, "deterministic"
    if h.n_states > cfg.max_states:
        return st, "exploded"
    if st.since >= cfg.patience:
        return st, "patience"
    if st.iteration >= cfg.max_iterations:
        return st, "max_iterations"
    t0 = time.perf_counter()
    any_effective = False
    tries = 0
    for phase, cand in _candidates(h, cfg):
        tries += 1
        q1, node1, moved = _try_split(ctx, st, phase, cand)
        if not bool(moved):
            continue  # ineffective: the split moved no event
        any_effective |= not phase.weak
        an1, h1 = ctx.count(q1, node1, h.n_trans)
        merged = _merge_step(ctx, q1, node1, an1, h1)
        if merged is None:  # nothing merges: the same quantizer, leaves and analysis
            q2, node2, an2, h2 = q1, node1, an1, h1
        else:
            q2, node2 = merged
            an2, h2 = ctx.count(q2, node2, h1.n_trans)
        if h2.fingerprint in st.seen:
            continue  # split undone by merge: roll back, try the next candidate
        if phase.weak and h2.n_states > h.n_states:
            continue  # noise-level evidence may move vectors between states, never add one
        iteration = st.iteration + 1
        best, since = (h2.n_states, 0) if h2.n_states > st.best else (st.best, st.since + 1)
        rec = _record(iteration, h2, tries, time.perf_counter() - t0)
        nxt = ExtractState(
            q2,
            node2,
            iteration,
            best,
            since,
            (*st.seen, h2.fingerprint),
            (*st.history, rec),
            an2,
            h2,
        )
        return nxt, None
    return st, "split undone by merge" if any_effective else "no split possible"


def _to_machine(ctx: ExtractContext, st: ExtractState) -> Machine:
    quant, an = st.quantizer, st.analysis
    n = int(quant.n_nodes)
    first = np.asarray(an.t_first)
    t = Transitions(
        q=np.asarray(an.t_q)[first],
        x=np.asarray(an.t_x)[first],
        y=np.asarray(an.t_y)[first],
        next_q=np.asarray(an.t_next)[first],
        count=np.asarray(an.t_count)[first],
    )
    return Machine(
        kind=np.asarray(quant.kind)[:n],
        mv_start=np.asarray(quant.mv_start)[:n],
        mv_count=np.asarray(quant.mv_count)[:n],
        vectors=np.asarray(quant.vectors)[: n - 1],
        child=np.asarray(quant.child)[: n - 1],
        transitions=t,
        n_inputs=ctx.events.n_inputs,
        n_outputs=ctx.events.n_outputs,
        # The node capacity doubling from initial_capacity would have reached (the extractor's
        # arrays grow by NODE_GROWTH; the machine's own quantizer is sized by this): the same
        # number the doubling extractor wrote, so machine files keep their bytes.
        capacity=_capacity(n, ctx.cfg.initial_capacity, CAP_GROWTH),
        chunk_size=ctx.cfg.chunk_size,
        scale_exponent=ctx.scale_exponent,
    )


def extract(
    events: Events,
    cfg: ExtractConfig | None = None,
    checkpoint_dir=None,
    progress: Callable[[IterationRecord], Any] | None = None,
) -> ExtractResult:
    """Extract an SSM from ``events`` with CrySSMEx (Jacobsson 2006, §3.5; docs/cryssmex.md §4).

    The one impure loop over :func:`step`: times iterations, calls ``progress(record)`` once
    per iteration, and with ``checkpoint_dir`` saves every accepted state (orbax, last few
    kept); a later call on the same directory resumes from the latest step, giving exactly the
    machine of an uninterrupted run. A checkpoint from other events or another config raises
    ``ValueError`` saying what differs.
    """
    if not isinstance(events, Events):
        raise ValueError(
            f"extract: events must be a cryssmex_jax.Events, got {type(events).__name__}"
        )
    cfg = ExtractConfig() if cfg is None else cfg
    if not isinstance(cfg, ExtractConfig):
        raise ValueError(f"extract: cfg must be an ExtractConfig, got {type(cfg).__name__}")
    if progress is not None and not callable(progress):
        raise ValueError(f"extract: progress must be callable, got {type(progress).__name__}")
    release_if_crowded()  # a long-lived process (folds, sweeps) must not run out of mappings
    ctx = ExtractContext.build(events, cfg)
    ckpt = Checkpointer(checkpoint_dir) if checkpoint_dir is not None else None
    try:
        restored = ckpt.latest() if ckpt is not None else None
        if restored is not None:
            arrays, meta = restored
            check_compatible(
                meta,
                cfg.result_fields(),
                events.fingerprint,
                events.n_events,
                events.dim,
                ExtractConfig().result_fields(),
                ckpt.path,
            )
            st = restore(
                ctx,
                arrays["quantizer"],
                arrays["node"],
                int(meta["iteration"]),
                int(meta["best"]),
                int(meta["since"]),
                meta["seen"],
                [IterationRecord(**r) for r in meta["history"]],
            )
        else:
            st = _first_state(ctx)
            if progress is not None:
                progress(st.history[0])
        while True:
            st, reason = step(ctx, st)
            if reason is not None:
                break
            if ckpt is not None:
                saved = dataclasses.replace(st, node=ctx.unpadded_nodes(st.node))
                ckpt.save(saved, cfg.result_fields(), events.fingerprint, events.n_events)
            if progress is not None:
                progress(st.history[-1])
    finally:
        if ckpt is not None:
            ckpt.close()
    return ExtractResult(
        machine=_to_machine(ctx, st),
        converged=reason == "deterministic",
        stop_reason=reason,
        history=st.history,
        iterations=st.iteration,
    )
