"""The extracted machine: CVQ arrays + sparse transition counts (docs/cryssmex.md §2, §3, §5).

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
from cryssmex_jax._errors import InputError, MachineError
from cryssmex_jax._forward import Transitions
from cryssmex_jax._normalize import Normalizer
from cryssmex_jax._quantizer import DEAD, INTERNAL, LEAF, Quantizer, pad_rows
from cryssmex_jax._quantizer import quantize as _quantize_kernel
from cryssmex_jax._scale import component_limit, rescale

_FORMAT = "cryssmex_jax.Machine"
_VERSION = 2
# Versions from_json reads: 1 wrote the normaliser and the scale exponent only away from their
# defaults (identity, 0), so a file without them reads as those; 2 writes and requires both.
_READ_VERSIONS = (1, _VERSION)
# The keys every version requires.
_KEYS = (
    "capacity",
    "child",
    "chunk_size",
    "dim",
    "format",
    "kind",
    "mv_count",
    "mv_start",
    "n_inputs",
    "n_outputs",
    "n_states",
    "transitions",
    "vectors",
    "version",
)
# Keys version 2 requires and version 1 may omit.
_V2_KEYS = ("normalizer", "scale_exponent")
_TRANSITION_KEYS = ("count", "next_q", "q", "x", "y")
_MAX_EXPONENT = 300  # |scale_exponent|: 2**k stays a finite, normal float64


@cached_jit(static_argnames="chunk")
def _quantize_jit(quant: Quantizer, vectors: jax.Array, chunk: int) -> jax.Array:
    return _quantize_kernel(quant, vectors, chunk)


class Machine:
    """A substochastic sequential machine ``⟨Q, X, Y, P⟩`` with its state quantizer (docs/cryssmex.md §2–§3).

    ``P(q', y | q, x) = n(q, x, y, q') / n(q, x)`` from :attr:`transitions`;
    unobserved ``(q, x)`` rows carry no mass.

    :attr:`normalizer` (identity unless set with :meth:`with_normalizer`) maps raw state vectors
    to the space the quantizer was extracted in; every public method that takes or returns
    state vectors (``quantize``, ``model_vectors``, ``cx.predict``) works in RAW units.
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
        scale_exponent: int = 0,
    ):
        self._kind = np.asarray(kind, np.int32)
        self._mv_start = np.asarray(mv_start, np.int32)
        self._mv_count = np.asarray(mv_count, np.int32)
        # Checked as given (float64: exact for float32 input), so a value beyond float32 is named
        # as it is, not as the inf of its cast.
        given = np.asarray(vectors, np.float64)
        with np.errstate(over="ignore"):
            self._vectors = given.astype(np.float32)
        self._child = np.asarray(child, np.int32)
        for a in (self._kind, self._mv_start, self._mv_count, self._vectors, self._child):
            a.setflags(write=False)
        self.transitions = transitions
        self.n_inputs = int(n_inputs)
        self.n_outputs = int(n_outputs)
        self.capacity = int(capacity)
        self.chunk_size = int(chunk_size)
        self.scale_exponent = int(scale_exponent)
        live = self._kind == LEAF
        self.n_states = int(live.sum())
        self._leaf_state = np.where(live, np.cumsum(live) - 1, -1)
        self._state_node = np.flatnonzero(live)
        self._check_arrays(given)
        t = transitions
        self._pair_start, self._pair_end = t.pair_start, t.pair_end
        self._pair_n = t.pair_total
        self._pair_q = t.q[self._pair_start]
        self._pair_x = t.x[self._pair_start]
        self._normalizer = Normalizer.identity(self.dim)

    def _check_arrays(self, given: np.ndarray) -> None:
        """Shapes, index ranges, finiteness and an acyclic quantizer (the descent must end at a
        live leaf for every vector); raises :class:`MachineError` naming the array and value
        (the model vectors' values as ``given``, float64)."""
        kind, start, count, vec, child = (
            self._kind,
            self._mv_start,
            self._mv_count,
            self._vectors,
            self._child,
        )
        n = kind.shape[0] if kind.ndim == 1 else 0
        if kind.ndim != 1 or n == 0:
            raise MachineError(
                f"Machine: kind must be int[n_nodes] with n_nodes >= 1, got {kind.shape}"
            )
        for name, a, size in (
            ("mv_start", start, n),
            ("mv_count", count, n),
            ("child", child, n - 1),
        ):
            if a.shape != (size,):
                raise MachineError(f"Machine: {name} must have shape ({size},), got {a.shape}")
        if vec.ndim != 2 or vec.shape[0] != n - 1 or vec.shape[1] < 1:
            raise MachineError(
                f"Machine: vectors must have shape ({n - 1}, D >= 1), got {vec.shape}"
            )
        bad = ~np.isin(kind, (INTERNAL, LEAF, DEAD))
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise MachineError(f"Machine: kind[{i}] = {int(kind[i])} is not a node kind (1, 2, 3)")
        if kind[0] == DEAD:
            raise MachineError("Machine: the root node (kind[0]) is a dead leaf")
        if self.n_states == 0:
            raise MachineError("Machine: the quantizer has no live leaf (no state)")
        if not np.all(np.isfinite(given)):
            r, c = (int(i) for i in np.argwhere(~np.isfinite(given))[0])
            raise MachineError(f"Machine: vectors[{r}][{c}] = {float(given[r, c])!r} is not finite")
        lim = component_limit(vec.shape[1])
        if given.size and np.abs(given).max() > lim:
            r, c = (int(i) for i in np.argwhere(np.abs(given) > lim)[0])
            raise MachineError(
                f"Machine: vectors[{r}][{c}] = {float(given[r, c])!r} exceeds {lim:.3g} (float32 "
                "squared distances would overflow)"
            )
        inner = np.flatnonzero(kind == INTERNAL)
        lo, k = start[inner].astype(np.int64), count[inner].astype(np.int64)
        bad = (k < 1) | (lo < 0) | (lo + k > n - 1)
        if np.any(bad):
            i = int(inner[np.flatnonzero(bad)[0]])
            raise MachineError(
                f"Machine: node {i} has model vectors {int(start[i])}..{int(start[i]) + int(count[i]) - 1}, "
                f"outside 0..{n - 2}"
            )
        bad = (child < 0) | (child >= n)
        bad[~bad] = kind[child[~bad]] == DEAD
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise MachineError(
                f"Machine: child[{i}] = {int(child[i])} is not a live node (0..{n - 1}, not dead)"
            )
        # Kahn's algorithm on the edges node -> child of its model vectors: a cycle would make
        # the descent loop for ever.
        mv = (
            np.concatenate([np.arange(a, a + b) for a, b in zip(lo, k, strict=True)])
            if len(inner)
            else np.zeros(0, np.int64)
        )
        indeg = np.bincount(child[mv], minlength=n)
        out = dict(zip(inner.tolist(), np.split(child[mv], np.cumsum(k)[:-1]), strict=False))
        todo = [int(i) for i in np.flatnonzero(indeg == 0)]
        done = 0
        while todo:
            i = todo.pop()
            done += 1
            for c in out.get(i, ()):
                indeg[c] -= 1
                if indeg[c] == 0:
                    todo.append(int(c))
        if done < n:
            raise MachineError("Machine: the quantizer's child pointers form a cycle")
        if self.capacity < n:
            raise MachineError(f"Machine: capacity {self.capacity} < number of nodes {n}")
        if self.chunk_size < 1:
            raise MachineError(f"Machine: chunk_size {self.chunk_size} must be >= 1")
        if self.n_inputs < 1 or self.n_outputs < 1:
            raise MachineError(
                f"Machine: n_inputs {self.n_inputs} and n_outputs {self.n_outputs} must be >= 1"
            )
        if abs(self.scale_exponent) > _MAX_EXPONENT:
            raise MachineError(
                f"Machine: scale_exponent {self.scale_exponent} is outside -{_MAX_EXPONENT}..{_MAX_EXPONENT}"
            )
        t = self.transitions
        if not isinstance(t, Transitions):
            raise MachineError(
                f"Machine: transitions must be a cx.Transitions, got {type(t).__name__}"
            )
        for name, a, size in (
            ("q", t.q, self.n_states),
            ("next_q", t.next_q, self.n_states),
            ("x", t.x, self.n_inputs),
            ("y", t.y, self.n_outputs),
        ):
            if len(t) and a.max() >= size:
                i = int(np.argmax(a))
                raise MachineError(
                    f"Machine: transitions.{name}[{i}] = {int(a[i])} is out of range 0..{size - 1}"
                )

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
        """Every observed ``(q, x)`` has exactly one ``(y, q')`` with mass (docs/cryssmex.md §2)."""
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
        """Λ(v): raw [N, D] -> int [N], nearest model vector at each node down to a leaf (docs/cryssmex.md §3),
        after :attr:`normalizer` and the extractor's exact ``2**scale_exponent`` (``_scale``).

        Raises :class:`InputError` for a row with a NaN / inf component or one so large that its
        squared distances overflow float32 (naming the row, component and value)."""
        raw = np.asarray(vectors)
        if raw.ndim != 2 or raw.shape[1] != self.dim or raw.dtype.kind not in "fiub":
            hint = (
                " (one vector: pass it as [1, D], v[None, :])" if raw.shape == (self.dim,) else ""
            )
            raise InputError(
                f"quantize: expected numeric vectors [N, {self.dim}], got {raw.dtype} "
                f"{raw.shape}{hint}"
            )
        v = raw if self._normalizer.is_identity else self._normalizer.apply(raw)
        a = np.abs(np.asarray(v, np.float64)) * 2.0**self.scale_exponent
        lim = component_limit(self.dim)
        bad = ~(a <= lim)  # NaN too
        if np.any(bad):
            r, c = (int(i) for i in np.argwhere(bad)[0])
            val, norm = float(raw[r, c]), float(np.asarray(v, np.float64)[r, c])
            if not np.isfinite(norm):
                raise InputError(f"quantize: row {r}, component {c} is {val!r}: not finite")
            where = "" if self._normalizer.is_identity else f" ({norm:.3g} after the normaliser)"
            raise InputError(
                f"quantize: row {r}, component {c} is {val!r}{where}: beyond "
                f"±{lim * 2.0**-self.scale_exponent:.3g}, where float32 squared distances overflow"
            )
        v = rescale(v, self.scale_exponent)
        if v.shape[0] == 0:
            return np.zeros(0, np.int64)
        return np.asarray(_quantize_jit(self.quantizer(), jnp.asarray(v), self.chunk_size)).astype(
            np.int64
        )

    @property
    def input_symbols(self) -> np.ndarray:
        """int64 [k]: the input symbols the machine observed (sorted)."""
        return self.transitions.input_symbols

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
        """float64 [n_outputs, n_states]: ``p(q', y | q, x)``; all zero for an unobserved pair (docs/cryssmex.md §2)."""
        q, x = int(q), int(x)
        if not 0 <= q < self.n_states:
            raise InputError(f"transition: state q={q} out of range 0..{self.n_states - 1}")
        if x < 0:
            raise InputError(f"transition: input x={x} must be >= 0")
        out = np.zeros((self.n_outputs, self.n_states))
        i = self._pair_index(q, x)
        if i >= 0:
            sl = slice(self._pair_start[i], self._pair_end[i])
            t = self.transitions
            out[t.y[sl], t.next_q[sl]] = t.count[sl] / self._pair_n[i]
        return out

    def model_vectors(self, q: int) -> np.ndarray:
        """[k, D]: the model vectors whose pointer leads to state ``q``'s leaf (docs/cryssmex.md §5), in raw
        units (float32 as stored with the identity normaliser and no rescaling, else float64
        through their inverses)."""
        q = int(q)
        if not 0 <= q < self.n_states:
            raise InputError(f"model_vectors: state q={q} out of range 0..{self.n_states - 1}")
        n_mv = self.n_nodes - 1
        hits = np.flatnonzero(self._child[:n_mv] == self._state_node[q])
        if self._normalizer.is_identity and self.scale_exponent == 0:
            return self._vectors[hits].copy()
        v = self._vectors[hits].astype(np.float64) * 2.0**-self.scale_exponent
        return self._normalizer.invert(v)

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
            # null: the identity (a raw vector is quantized as it is).
            "normalizer": None if self._normalizer.is_identity else self._normalizer.to_dict(),
            "scale_exponent": self.scale_exponent,
        }
        return d

    def to_json(self) -> str:
        """Lossless JSON text (sorted keys; same machine -> same bytes)."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> Machine:
        """Inverse of :meth:`to_json`. Every key, type, shape and index is checked: a malformed
        document raises :class:`MachineError` (a ``ValueError``) with one line naming the key.

        Reads the current version and version 1, where ``normalizer`` and ``scale_exponent``
        may be absent (identity, 0)."""
        try:
            d = json.loads(text)
        except (json.JSONDecodeError, TypeError) as err:
            raise MachineError(f"Machine.from_json: not JSON ({err})") from None
        if not isinstance(d, dict):
            raise MachineError(f"Machine.from_json: expected a JSON object, got {type(d).__name__}")
        if d.get("format") != _FORMAT:  # first: another kind of document is not a machine
            raise MachineError(
                f"Machine.from_json: 'format' must be {_FORMAT!r}, got {d.get('format')!r}"
            )
        version = d.get("version")
        if type(version) is not int or version not in _READ_VERSIONS:  # not true, not 1.0
            raise MachineError(
                f"Machine.from_json: unsupported version {version!r} (reads {list(_READ_VERSIONS)})"
            )
        required = _KEYS if version == 1 else sorted(_KEYS + _V2_KEYS)
        missing = [k for k in required if k not in d]
        unknown = sorted(set(d) - set(_KEYS) - set(_V2_KEYS))
        if missing or unknown:
            what = f"missing key {missing[0]!r}" if missing else f"unknown key {unknown[0]!r}"
            raise MachineError(f"Machine.from_json: {what}")
        ints = {
            k: _int(d, k)
            for k in ("n_states", "n_inputs", "n_outputs", "dim", "capacity", "chunk_size")
        }
        t = d["transitions"]
        if not isinstance(t, dict) or sorted(t) != list(_TRANSITION_KEYS):
            keys = sorted(t) if isinstance(t, dict) else type(t).__name__
            raise MachineError(
                f"Machine.from_json: 'transitions' must have exactly the keys {list(_TRANSITION_KEYS)}, got {keys}"
            )
        vectors = _array(d["vectors"], "vectors", float)  # float64: checked before float32
        n_mv = len(d["vectors"]) if isinstance(d["vectors"], list) else 0
        if vectors.shape != (n_mv, ints["dim"]) and not (n_mv == 0 and vectors.size == 0):
            raise MachineError(
                f"Machine.from_json: 'vectors' must be [n_nodes - 1, dim={ints['dim']}], got shape {vectors.shape}"
            )
        try:
            table = Transitions(
                **{
                    k: _array(t[k], f"transitions.{k}", None if k == "count" else int)
                    for k in _TRANSITION_KEYS
                }
            )
        except MachineError:
            raise
        except ValueError as err:
            raise MachineError(f"Machine.from_json: 'transitions': {err}") from None
        m = cls(
            kind=_array(d["kind"], "kind", int),
            mv_start=_array(d["mv_start"], "mv_start", int),
            mv_count=_array(d["mv_count"], "mv_count", int),
            vectors=vectors.reshape(-1, ints["dim"]),
            child=_array(d["child"], "child", int),
            transitions=table,
            n_inputs=ints["n_inputs"],
            n_outputs=ints["n_outputs"],
            capacity=ints["capacity"],
            chunk_size=ints["chunk_size"],
            scale_exponent=_int(d, "scale_exponent") if "scale_exponent" in d else 0,
        )
        if m.n_states != ints["n_states"]:
            raise MachineError(
                f"Machine.from_json: 'n_states' is {ints['n_states']}, the quantizer has {m.n_states} live leaves"
            )
        if d.get("normalizer") is not None:
            try:
                norm = Normalizer.from_dict(d["normalizer"])
            except ValueError as err:
                raise MachineError(f"Machine.from_json: 'normalizer': {err}") from None
            if norm.dim != m.dim:
                raise MachineError(
                    f"Machine.from_json: 'normalizer' has {norm.dim} components, the vectors {m.dim}"
                )
            m = m.with_normalizer(norm)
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


def _int(d: dict, key: str) -> int:
    """``d[key]`` as an int (a JSON integer, not a bool or float)."""
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise MachineError(f"Machine.from_json: {key!r} must be an integer, got {v!r}")
    return v


def _array(v, key: str, kind) -> np.ndarray:
    """A JSON list as an array: ``kind`` int (int32 values), float (finite values), None (numbers)."""
    if not isinstance(v, list):
        raise MachineError(f"Machine.from_json: {key!r} must be a list, got {type(v).__name__}")
    try:
        a = np.asarray(v)
    except ValueError:
        raise MachineError(f"Machine.from_json: {key!r} is a ragged list") from None
    if a.size == 0:
        return np.zeros(a.shape, np.int64 if kind is int else np.float64)
    if a.dtype.kind not in ("iu" if kind is int else "iuf"):
        raise MachineError(
            f"Machine.from_json: {key!r} must hold {'integers' if kind is int else 'numbers'}, got {a.dtype}"
        )
    if kind is int and (a.min() < -(2**31) or a.max() >= 2**31):
        raise MachineError(f"Machine.from_json: {key!r} has values outside int32")
    return a
