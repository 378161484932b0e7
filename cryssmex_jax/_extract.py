"""The CrySSMEx loop (Jacobsson 2006, §3.5; project spec §4), host side.

``extract`` is the one impure wrapper: it times iterations, checkpoints, calls
the progress callback and drives the compiled units — ``_analyze`` (quantize +
count + entropies + candidate order), ``_split``, ``_equivalence`` and
``_merge`` — each jitted once per capacity. Capacities (quantizer nodes,
states, distinct transitions, split groups) are powers of two and grow by
doubling, so the number of compiles is logarithmic in the final size.

One iteration:

1. Output phase if some observed ``(q, x)`` has more than one output, else the
   next-state phase; candidates are the nondeterministic pairs of that phase,
   weakest first (largest ``n·H``, ties by larger ``n``, lower ``q``, lower ``x``).
   When every output-phase candidate fails, the next-state candidates are tried
   (a stochastic output on identical vectors must not block the rest).
2. Try candidate splits in order (``"all"``: first every candidate state split
   on its own weakest pair, then single pairs; ``"weakest"``: single pairs). A
   split that does not change the event partition is ineffective; one whose
   following merge gives back a partition seen before is "undone by merge" and
   rolled back. The first candidate that survives is the iteration.
3. Stop: ``"deterministic"`` (converged), ``"no split possible"`` (every
   candidate ineffective), ``"split undone by merge"``, ``"exploded"`` (|Q| >
   ``max_states``), ``"patience"`` (no new maximum of |Q| in ``patience``
   iterations), ``"max_iterations"``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cryssmex_jax._checkpoint import Checkpointer, check_compatible
from cryssmex_jax._config import ExtractConfig
from cryssmex_jax._equivalence import equivalence_blocks
from cryssmex_jax._events import Events
from cryssmex_jax._histogram import Analysis, analyze
from cryssmex_jax._machine import Machine, Transitions
from cryssmex_jax._quantizer import Quantizer, grow, init_quantizer, merge, split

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
    seconds: float = dataclasses.field(default=0.0, compare=False)  # wall time of the iteration


@dataclasses.dataclass(frozen=True)
class ExtractResult:
    """What :func:`extract` returns."""

    machine: Machine
    converged: bool  # True iff the machine is deterministic
    stop_reason: str  # one of STOP_REASONS
    history: tuple[IterationRecord, ...]
    iterations: int


# Capacity floors: small problems share one compiled program per unit.
QCAP_MIN = 32  # states
MCAP_MIN = 512  # distinct transitions


def _next_pow2(n: int, floor: int = 2) -> int:
    c = floor
    while c < n:
        c *= 2
    return c


# The compiled units (jit at the driver, none inside the kernels).
_analyze = jax.jit(analyze, static_argnames="chunk")
_split = jax.jit(split, static_argnames=("gcap", "n_labels"))
_merge = jax.jit(merge)


@functools.partial(jax.jit, static_argnames=("qcap", "mcap", "mode"))
def _equivalence(an: Analysis, qcap: int, mcap: int, mode: str):
    (rows,) = jnp.nonzero(an.t_first, size=mcap, fill_value=an.t_first.shape[0])
    n = an.t_first.shape[0]
    valid = rows < n
    r = jnp.clip(rows, 0, n - 1)
    return equivalence_blocks(
        an.t_q[r], an.t_x[r], an.t_y[r], an.t_next[r], valid, an.n_q, an.n_states, qcap, mode
    )


def compiled_functions() -> dict:
    """The jitted units (for compile counting: ``f._cache_size()``)."""
    return {"analyze": _analyze, "split": _split, "merge": _merge, "equivalence": _equivalence}


@dataclasses.dataclass(frozen=True)
class _Phase:
    """Candidate pairs of one phase, weakest first."""

    output: bool  # labels are outputs (True) or next states (False)
    q: np.ndarray  # int [n]
    x: np.ndarray  # int [n]
    groups: np.ndarray  # groups a split on the pair makes (#outputs or #next states)


@dataclasses.dataclass(frozen=True)
class _Host:
    """Host copies of the Analysis numbers the loop needs."""

    n_states: int
    n_pairs: int
    n_trans: int
    n_nondet: int
    sum_nHY: float
    sum_nHQ: float
    phases: tuple[_Phase, ...]  # output phase (if any pair has several outputs), then next state
    fingerprint: str  # hash of the canonical event partition


def _host(an: Analysis) -> _Host:
    k = int(an.n_pairs)
    pq, px, pn = (np.asarray(a)[:k] for a in (an.pair_q, an.pair_x, an.pair_n))
    phases = []
    for output, groups, score in (
        (True, an.pair_ny, an.pair_nHY),
        (False, an.pair_nq, an.pair_nHQ),
    ):
        groups, score = np.asarray(groups)[:k], np.asarray(score)[:k]
        cand = np.flatnonzero(groups > 1)
        # Weakest first: largest n·H, ties by larger n, then lower q, then lower x (host side:
        # only the observed pairs, a few thousand, are sorted).
        o = cand[np.lexsort((px[cand], pq[cand], -pn[cand], -score[cand]))]
        if len(o):
            phases.append(_Phase(output, pq[o], px[o], groups[o]))
    return _Host(
        n_states=int(an.n_states),
        n_pairs=int(an.n_pairs),
        n_trans=int(an.n_trans),
        n_nondet=int(an.n_nondet),
        sum_nHY=float(an.sum_nHY),
        sum_nHQ=float(an.sum_nHQ),
        phases=tuple(phases),
        fingerprint=hashlib.sha256(np.asarray(an.partition).tobytes()).hexdigest(),
    )


def _candidates(h: _Host, mode: str, limit: int) -> list[tuple[_Phase, list[int]]]:
    """Candidate splits: (phase, indices into its pairs), at most ``limit`` per phase.

    The output phase comes first (spec §4); its candidates exhausted (e.g. identical vectors
    with different outputs), the next-state phase is tried.
    """
    out = []
    for ph in h.phases:
        singles = [[i] for i in range(len(ph.q))]
        if mode == "weakest":
            out += [(ph, c) for c in singles[:limit]]
            continue
        seen_states: set[int] = set()
        first: list[int] = []
        for i in range(len(ph.q)):
            if int(ph.q[i]) not in seen_states:
                seen_states.add(int(ph.q[i]))
                first.append(i)
        cands = [first] + [c for c in singles if c != first]
        out += [(ph, c) for c in cands[:limit]]
    return out


class _Run:
    """Mutable loop state of one extraction (host side)."""

    def __init__(self, events: Events, cfg: ExtractConfig):
        self.cfg = cfg
        self.events = events
        self.s = jnp.asarray(events.state)
        self.sn = jnp.asarray(events.next_state)
        self.x = jnp.asarray(events.input)
        self.y = jnp.asarray(events.output)
        # Dense symbol ranks, once per event set (packed sort keys, see _histogram.analyze).
        xv, xr = np.unique(events.input, return_inverse=True)
        yv, yr = np.unique(events.output, return_inverse=True)
        self.ranks = tuple(jnp.asarray(a.astype(np.int32)) for a in (xr, yr, xv, yv))

    def analyze(self, quant: Quantizer) -> tuple[Analysis, _Host]:
        an = _analyze(
            quant, self.s, self.x, self.y, self.sn, chunk=self.cfg.chunk_size, ranks=self.ranks
        )
        return an, _host(an)

    def try_split(self, quant, an, h, phase, cand):
        """Split on the candidate pairs ``cand`` of ``phase``; returns the split quantizer."""
        n_groups = int(sum(int(phase.groups[i]) for i in cand))
        need = int(quant.n_nodes) + n_groups
        if need > quant.capacity:
            quant = grow(quant, _next_pow2(need, quant.capacity))
        qcap = _next_pow2(h.n_states, QCAP_MIN)
        sel = np.full(qcap, -1, np.int32)
        for i in cand:
            sel[int(phase.q[i])] = int(phase.x[i])
        # Labels as dense ranks (same order as the symbols), so the split sorts one packed key.
        label = self.ranks[1] if phase.output else an.next_q
        n_labels = int(self.ranks[3].shape[0]) if phase.output else quant.capacity
        # Events must be in original order for the split: an.q is per event.
        quant = _split(
            quant,
            self.s,
            an.q,
            self.x,
            label,
            jnp.asarray(sel),
            gcap=quant.capacity,
            n_labels=n_labels,
        )
        return quant

    def merge(self, quant, an, h):
        qcap = _next_pow2(h.n_states, QCAP_MIN)
        mcap = _next_pow2(h.n_trans, MCAP_MIN)
        if qcap * max(mcap, 2) >= 2**31:
            raise ValueError(
                f"extract: {h.n_states} states x {h.n_trans} distinct transitions exceed the "
                "int32 key range of the equivalence kernel"
            )
        block, survivor, _ = _equivalence(an, qcap=qcap, mcap=mcap, mode=self.cfg.merge)
        return _merge(quant, block, survivor)


def _machine(run: _Run, quant: Quantizer, an: Analysis) -> Machine:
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
        n_inputs=run.events.n_inputs,
        n_outputs=run.events.n_outputs,
        capacity=quant.capacity,
        chunk_size=run.cfg.chunk_size,
    )


def _record(iteration: int, h: _Host, seconds: float) -> IterationRecord:
    return IterationRecord(iteration, h.n_states, h.sum_nHY, h.sum_nHQ, h.n_nondet, seconds)


def extract(
    events: Events,
    cfg: ExtractConfig | None = None,
    checkpoint_dir=None,
    progress: Callable[[IterationRecord], None] | None = None,
) -> ExtractResult:
    """Extract an SSM from ``events`` with CrySSMEx (Jacobsson 2006, §3.5; spec §4).

    With ``checkpoint_dir``, every iteration's state is saved (orbax, last
    few kept) and a later call on the same directory resumes from the latest
    step, giving exactly the machine of an uninterrupted run. A checkpoint from
    other events or another config raises ``ValueError`` saying what differs.
    ``progress(record)`` is called once per iteration.
    """
    if not isinstance(events, Events):
        raise ValueError(
            f"extract: events must be a cryssmex_jax.Events, got {type(events).__name__}"
        )
    cfg = ExtractConfig() if cfg is None else cfg
    if not isinstance(cfg, ExtractConfig):
        raise ValueError(f"extract: cfg must be an ExtractConfig, got {type(cfg).__name__}")
    run = _Run(events, cfg)
    ckpt = Checkpointer(checkpoint_dir) if checkpoint_dir is not None else None
    try:
        return _loop(run, cfg, ckpt, progress)
    finally:
        if ckpt is not None:
            ckpt.close()


def _loop(run: _Run, cfg: ExtractConfig, ckpt: Checkpointer | None, progress) -> ExtractResult:
    events = run.events
    fp = events.fingerprint if ckpt is not None else ""
    restored = ckpt.latest() if ckpt is not None else None
    t0 = time.perf_counter()
    if restored is not None:
        quant, meta = restored
        check_compatible(meta, cfg.result_fields(), fp, events.n_events, events.dim)
        iteration = int(meta["iteration"])
        history = [IterationRecord(**r) for r in meta["history"]]
        seen = list(meta["seen"])
        best, since = int(meta["best"]), int(meta["since"])
        an, h = run.analyze(quant)
    else:
        quant = init_quantizer(cfg.initial_capacity, events.dim)
        an, h = run.analyze(quant)
        iteration, best, since = 0, h.n_states, 0
        history = [_record(0, h, time.perf_counter() - t0)]
        seen = [h.fingerprint]
        if progress is not None:
            progress(history[0])

    while True:
        if h.n_nondet == 0:
            reason = "deterministic"
            break
        if h.n_states > cfg.max_states:
            reason = "exploded"
            break
        if since >= cfg.patience:
            reason = "patience"
            break
        if iteration >= cfg.max_iterations:
            reason = "max_iterations"
            break
        t0 = time.perf_counter()
        accepted = None
        any_effective = False
        for phase, cand in _candidates(h, cfg.split, cfg.max_split_tries):
            q1 = run.try_split(quant, an, h, phase, cand)
            an1, h1 = run.analyze(q1)
            if h1.fingerprint == h.fingerprint:
                continue  # ineffective: the split moved no event
            any_effective = True
            q2 = run.merge(q1, an1, h1)
            an2, h2 = run.analyze(q2)
            if h2.fingerprint in seen:
                continue  # split undone by merge: roll back, try the next candidate
            accepted = (q2, an2, h2)
            break
        if accepted is None:
            reason = "split undone by merge" if any_effective else "no split possible"
            break
        quant, an, h = accepted
        iteration += 1
        seen.append(h.fingerprint)
        if h.n_states > best:
            best, since = h.n_states, 0
        else:
            since += 1
        rec = _record(iteration, h, time.perf_counter() - t0)
        history.append(rec)
        if ckpt is not None:
            meta = {
                "iteration": iteration,
                "history": [dataclasses.asdict(r) for r in history],
                "seen": seen,
                "best": best,
                "since": since,
                "capacity": quant.capacity,
                "dim": events.dim,
                "n_events": events.n_events,
                "events": fp,
                "config": cfg.result_fields(),
            }
            ckpt.save(iteration, quant, meta)
        if progress is not None:
            progress(rec)

    machine = _machine(run, quant, an)
    return ExtractResult(
        machine=machine,
        converged=reason == "deterministic",
        stop_reason=reason,
        history=tuple(history),
        iterations=iteration,
    )
