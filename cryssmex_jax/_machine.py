"""The extracted machine: CVQ arrays + sparse transition counts (spec §2, §3, §5).

Host-side (NumPy) object. ``quantize`` runs the compiled DAG descent of
:mod:`cryssmex_jax._quantizer` (jitted here, at the public entry point).
"""

from __future__ import annotations

import copy
import json

import jax
import jax.numpy as jnp
import numpy as np

from cryssmex_jax._compiled import cached_jit
from cryssmex_jax._forward import Transitions, forward
from cryssmex_jax._normalize import Normalizer
from cryssmex_jax._quantizer import LEAF, Quantizer, pad_rows
from cryssmex_jax._quantizer import quantize as _quantize_kernel

_FORMAT = "cryssmex_jax.Machine"
_VERSION = 1


@cached_jit(static_argnames="chunk")
def _quantize_jit(quant: Quantizer, vectors: jax.Array, chunk: int) -> jax.Array:
    return _quantize_kernel(quant, vectors, chunk)


class Machine:
    """A substochastic sequential machine ``⟨Q, X, Y, P⟩`` with its state quantizer (spec §2–§3).

    ``P(q', y | q, x) = n(q, x, y, q') / n(q, x)`` from :attr:`transitions`;
    unobserved ``(q, x)`` rows carry no mass.

    :attr:`normalizer` (identity unless set with :meth:`with_normalizer`) maps raw state vectors
    to the space the quantizer was extracted in; every public method that takes or returns
    state vectors (``quantize``, ``predict_outputs``, ``model_vectors``) works in RAW units.
    """

    def __init__(
        self,
        *,
        kind: np.ndarray,
        mv_start: np.ndarray,
        mv_count: np.ndarray,
        vectors: np.ndarray,
        child: np.ndarray,
        transitions: Transitions,
        n_inputs: int,
        n_outputs: int,
        capacity: int,
        chunk_size: int = 16384,
    ):
        self._kind = np.asarray(kind, np.int32)
        self._mv_start = np.asarray(mv_start, np.int32)
        self._mv_count = np.asarray(mv_count, np.int32)
        self._vectors = np.asarray(vectors, np.float32)
        self._child = np.asarray(child, np.int32)
        for a in (self._kind, self._mv_start, self._mv_count, self._vectors, self._child):
            a.setflags(write=False)
        self.transitions = transitions
        self.n_inputs = int(n_inputs)
        self.n_outputs = int(n_outputs)
        self.capacity = int(capacity)
        self.chunk_size = int(chunk_size)
        live = self._kind == LEAF
        self.n_states = int(live.sum())
        self._leaf_state = np.where(live, np.cumsum(live) - 1, -1)
        self._state_node = np.flatnonzero(live)
        n_nodes = self._kind.shape[0]
        if self.capacity < n_nodes:
            raise ValueError(f"Machine: capacity {capacity} < number of nodes {n_nodes}")
        t = transitions
        if len(t) and (t.q.max() >= self.n_states or t.next_q.max() >= self.n_states):
            raise ValueError("Machine: transitions refer to a state >= n_states")
        self._pair_start, self._pair_end = t.pair_start, t.pair_end
        self._pair_n = t.pair_total
        self._pair_q = t.q[self._pair_start]
        self._pair_x = t.x[self._pair_start]
        self._normalizer = Normalizer.identity(self.dim)

    # ----------------------------------------------------------------- normaliser
    @property
    def normalizer(self) -> Normalizer:
        """Raw state vector -> quantizer space (``v_norm = (v - offset) / scale``)."""
        return self._normalizer

    def with_normalizer(self, normalizer: Normalizer | None) -> Machine:
        """This machine with ``normalizer`` (None = identity): the quantizer's model vectors are
        taken to live in its normalised space, so raw vectors go through it before quantizing."""
        n = Normalizer.identity(self.dim) if normalizer is None else normalizer
        if not isinstance(n, Normalizer):
            raise ValueError(f"with_normalizer: expected a cx.Normalizer, got {type(n).__name__}")
        if n.dim != self.dim:
            raise ValueError(
                f"with_normalizer: the normaliser has {n.dim} components, the machine {self.dim}"
            )
        m = copy.copy(self)
        m._normalizer = n
        return m

    # ----------------------------------------------------------------- properties
    @property
    def dim(self) -> int:
        return int(self._vectors.shape[1])

    @property
    def n_nodes(self) -> int:
        return int(self._kind.shape[0])

    @property
    def is_deterministic(self) -> bool:
        """Every observed ``(q, x)`` has exactly one ``(y, q')`` with mass (spec §2)."""
        return bool(np.all(self._pair_end - self._pair_start == 1))

    def quantizer(self) -> Quantizer:
        """The CVQ as a :class:`Quantizer` pytree at :attr:`capacity` (arrays padded)."""
        cap, n = self.capacity, self.n_nodes
        return Quantizer(
            kind=pad_rows(self._kind, cap),
            mv_start=pad_rows(self._mv_start, cap),
            mv_count=pad_rows(self._mv_count, cap),
            vectors=pad_rows(self._vectors, cap),
            child=pad_rows(self._child, cap),
            n_nodes=jnp.asarray(n, jnp.int32),
            n_mv=jnp.asarray(n - 1, jnp.int32),
        )

    # ----------------------------------------------------------------- using it
    def quantize(self, vectors) -> np.ndarray:
        """Λ(v): raw [N, D] -> int [N], nearest model vector at each node down to a leaf (spec §3),
        after :attr:`normalizer`."""
        v = np.asarray(vectors)
        if v.ndim == 2 and v.shape[1] == self.dim and not self._normalizer.is_identity:
            v = self._normalizer.apply(v)
        v = np.asarray(v, np.float32)
        if v.ndim != 2 or v.shape[1] != self.dim:
            raise ValueError(f"quantize: expected vectors [N, {self.dim}], got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("quantize: vectors contain NaN or inf")
        if v.shape[0] == 0:
            return np.zeros(0, np.int64)
        return np.asarray(_quantize_jit(self.quantizer(), jnp.asarray(v), self.chunk_size)).astype(
            np.int64
        )

    def _pair_index(self, q: int, x: int) -> int:
        """Index of observed pair (q, x), or -1."""
        if x >= self.n_inputs or len(self._pair_q) == 0:
            return -1
        i = np.searchsorted(
            self._pair_q * (self.n_inputs + 1) + self._pair_x, q * (self.n_inputs + 1) + x
        )
        if i < len(self._pair_q) and self._pair_q[i] == q and self._pair_x[i] == x:
            return int(i)
        return -1

    def transition(self, q: int, x: int) -> np.ndarray:
        """float64 [n_outputs, n_states]: ``p(q', y | q, x)``; all zero for an unobserved pair (spec §2)."""
        q, x = int(q), int(x)
        if not 0 <= q < self.n_states:
            raise ValueError(f"transition: state q={q} out of range 0..{self.n_states - 1}")
        if x < 0:
            raise ValueError(f"transition: input x={x} must be >= 0")
        out = np.zeros((self.n_outputs, self.n_states))
        i = self._pair_index(q, x)
        if i >= 0:
            sl = slice(self._pair_start[i], self._pair_end[i])
            t = self.transitions
            out[t.y[sl], t.next_q[sl]] = t.count[sl] / self._pair_n[i]
        return out

    def predict_outputs(self, start_vector, inputs) -> np.ndarray:
        """float64 [T, n_outputs]: output distributions along ``inputs`` from ``start_vector`` (spec §5).

        ``P(y) ∝ Σ_q P(q) Σ_q' p(q', y | q, x)``; ``P'(q') ∝ Σ_q P(q) Σ_y p(q', y | q, x)``.
        A row is all 0 where the machine has no mass (unobserved transition); the
        state distribution is renormalised over the mass that remains. One sequence of
        :func:`cryssmex_jax.forward` in open loop.
        """
        s = np.asarray(start_vector, np.float64).reshape(1, -1)
        xs = np.asarray(inputs)
        if xs.ndim != 1 or (xs.size and xs.dtype.kind not in "iu"):
            raise ValueError("predict_outputs: inputs must be a 1-D integer array")
        if xs.size and xs.min() < 0:
            raise ValueError(f"predict_outputs: input symbol {xs.min()} is negative")
        b0 = np.zeros((1, self.n_states))
        b0[0, self.quantize(s)[0]] = 1.0
        out, _, _ = forward(self.transitions, b0, xs[None, :], n_outputs=self.n_outputs)
        return out[0]

    def model_vectors(self, q: int) -> np.ndarray:
        """[k, D]: the model vectors whose pointer leads to state ``q``'s leaf (spec §5), in raw
        units (float32 as stored with the identity normaliser, else float64 through its inverse)."""
        q = int(q)
        if not 0 <= q < self.n_states:
            raise ValueError(f"model_vectors: state q={q} out of range 0..{self.n_states - 1}")
        n_mv = self.n_nodes - 1
        hits = np.flatnonzero(self._child[:n_mv] == self._state_node[q])
        if self._normalizer.is_identity:
            return self._vectors[hits].copy()
        return self._normalizer.invert(self._vectors[hits].astype(np.float64))

    # ----------------------------------------------------------------- serialisation
    def to_dict(self) -> dict:
        t = self.transitions
        d = {
            "format": _FORMAT,
            "version": _VERSION,
            "n_states": self.n_states,
            "n_inputs": self.n_inputs,
            "n_outputs": self.n_outputs,
            "dim": self.dim,
            "capacity": self.capacity,
            "chunk_size": self.chunk_size,
            "kind": self._kind.tolist(),
            "mv_start": self._mv_start.tolist(),
            "mv_count": self._mv_count.tolist(),
            # float32 -> Python float is exact, and repr round-trips: lossless.
            "vectors": self._vectors.astype(np.float64).tolist(),
            "child": self._child.tolist(),
            "transitions": {
                "q": t.q.tolist(),
                "x": t.x.tolist(),
                "y": t.y.tolist(),
                "next_q": t.next_q.tolist(),
                "count": t.count.tolist(),
            },
        }
        # Only a non-identity normaliser is written: machines without one keep their bytes,
        # and files without the key load as identity.
        if not self._normalizer.is_identity:
            d["normalizer"] = self._normalizer.to_dict()
        return d

    def to_json(self) -> str:
        """Lossless JSON text (sorted keys; same machine -> same bytes)."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> Machine:
        """Inverse of :meth:`to_json`; raises ``ValueError`` on a malformed document."""
        try:
            d = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"Machine.from_json: not JSON ({err})") from None
        if not isinstance(d, dict) or d.get("format") != _FORMAT:
            raise ValueError(f"Machine.from_json: 'format' must be {_FORMAT!r}")
        if d.get("version") != _VERSION:
            raise ValueError(f"Machine.from_json: unsupported version {d.get('version')!r}")
        try:
            vectors = np.asarray(d["vectors"], np.float32).reshape(-1, int(d["dim"]))
            m = cls(
                kind=np.asarray(d["kind"], np.int32),
                mv_start=np.asarray(d["mv_start"], np.int32),
                mv_count=np.asarray(d["mv_count"], np.int32),
                vectors=vectors,
                child=np.asarray(d["child"], np.int32),
                transitions=Transitions(
                    **{k: d["transitions"][k] for k in ("q", "x", "y", "next_q", "count")}
                ),
                n_inputs=d["n_inputs"],
                n_outputs=d["n_outputs"],
                capacity=d["capacity"],
                chunk_size=d["chunk_size"],
            )
            if "normalizer" in d:
                m = m.with_normalizer(Normalizer.from_dict(d["normalizer"]))
        except KeyError as err:
            raise ValueError(f"Machine.from_json: missing key {err}") from None
        if m.n_states != d["n_states"]:
            raise ValueError(
                f"Machine.from_json: n_states {d['n_states']} does not match the quantizer"
            )
        return m

    def to_dot(self, kind: str = "mealy") -> str:
        """Graphviz text. ``"mealy"``: edges ``x / y (p)``; ``"moore"``: the output attached to
        the state reached (states labelled with the outputs observed on entry), edges ``x (p)``."""
        if kind not in ("mealy", "moore"):
            raise ValueError(f"to_dot: kind={kind!r}; allowed values are 'mealy', 'moore'")
        t = self.transitions
        prob = t.prob
        lines = [f"digraph {kind} {{", "  rankdir=LR;", "  node [shape=circle];"]
        for q in range(self.n_states):
            label = f"q{q}"
            if kind == "moore":
                ys = sorted(set(t.y[t.next_q == q].tolist()))
                label += "\\n" + ("/".join(f"y{y}" for y in ys) if ys else "-")
            lines.append(f'  q{q} [label="{label}"];')
        if kind == "mealy":
            for i in range(len(t)):
                lines.append(
                    f'  q{t.q[i]} -> q{t.next_q[i]} [label="x{t.x[i]} / y{t.y[i]} ({prob[i]:.3g})"];'
                )
        else:
            # Aggregate over outputs: one edge per (q, x, q').
            agg: dict[tuple[int, int, int], float] = {}
            for i in range(len(t)):
                k = (int(t.q[i]), int(t.x[i]), int(t.next_q[i]))
                agg[k] = agg.get(k, 0.0) + float(prob[i])
            for (q, x, qn), p in agg.items():
                lines.append(f'  q{q} -> q{qn} [label="x{x} ({p:.3g})"];')
        lines.append("}")
        return "\n".join(lines) + "\n"

    def __repr__(self) -> str:
        return (
            f"Machine(n_states={self.n_states}, n_inputs={self.n_inputs}, "
            f"n_outputs={self.n_outputs}, deterministic={self.is_deterministic})"
        )
