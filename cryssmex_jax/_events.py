"""Events: the event set Ω of CrySSMEx (Jacobsson 2006, §3.1; project spec §1).

An event ``ω = (s, x, y, s')`` is the state vector before a step, the input
symbol, the output symbol and the state vector after. Sequences
``s_0, (x_1, y_1, s_1), …`` give one event per step.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence

import numpy as np

_F32_MAX = float(np.finfo(np.float32).max)


def _as_symbols(values, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array of symbols, got shape {arr.shape}")
    if arr.size and arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ValueError(
                f"{name}: symbols must be non-negative integers, got non-integer values"
            )
    elif arr.size and arr.dtype.kind not in "iub":
        raise ValueError(f"{name}: symbols must be non-negative integers, got dtype {arr.dtype}")
    if arr.size and arr.min() < 0:
        raise ValueError(f"{name}: symbols must be non-negative integers, got {arr.min()}")
    if arr.size and arr.max() >= 2**31 - 1:
        raise ValueError(f"{name}: symbol {arr.max()} is out of range 0..2**31-2")
    return arr.astype(np.int32)


def _as_vectors(values, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{name}: state vectors must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(
            f"{name}: expected a 2-D array [N, D] of state vectors, got shape {arr.shape}"
        )
    if arr.dtype.kind == "f":
        # Checked before the cast: a float64 beyond float32's range would become inf.
        bad = ~np.isfinite(arr)
        if np.any(bad):
            r, c = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"{name}: state vectors contain NaN or inf (first at row {r}); component {c} "
                f"is {float(arr[r, c])!r}"
            )
        bad = np.abs(arr) > _F32_MAX
        if np.any(bad):
            r, c = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"{name}: row {r}, component {c} is {float(arr[r, c])!r}, beyond float32 "
                f"(state vectors are float32: |v| <= {_F32_MAX:.7g})"
            )
    return arr.astype(np.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Events:
    """A flat event set: ``state [N, D]``, ``input [N]``, ``output [N]``, ``next_state [N, D]``.

    Validated on construction: NaN/inf vectors, mismatched lengths, negative or
    non-integer symbols, an empty set and differing ``D`` raise ``ValueError``.
    """

    state: np.ndarray  # float32 [n_events, D]
    input: np.ndarray  # int32 [n_events]
    output: np.ndarray  # int32 [n_events]
    next_state: np.ndarray  # float32 [n_events, D]

    def __post_init__(self) -> None:
        s = _as_vectors(self.state, "Events.state")
        sn = _as_vectors(self.next_state, "Events.next_state")
        x = _as_symbols(self.input, "Events.input")
        y = _as_symbols(self.output, "Events.output")
        n = s.shape[0]
        if n == 0:
            raise ValueError("Events: the event set is empty (need at least 1 event)")
        for name, arr in (("next_state", sn), ("input", x), ("output", y)):
            if arr.shape[0] != n:
                raise ValueError(
                    f"Events.{name}: length {arr.shape[0]} differs from Events.state length {n}"
                )
        if sn.shape[1] != s.shape[1]:
            raise ValueError(
                f"Events.next_state: dimension D={sn.shape[1]} differs from Events.state D={s.shape[1]}"
            )
        if s.shape[1] == 0:
            raise ValueError("Events.state: dimension D must be >= 1, got 0")
        for name, arr in (("state", s), ("next_state", sn), ("input", x), ("output", y)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def from_sequences(
        cls,
        states: Sequence,
        inputs: Sequence,
        outputs: Sequence,
    ) -> Events:
        """Pool sequences into events: ``states[i]`` float [T_i+1, D], ``inputs[i]``/``outputs[i]`` int [T_i].

        Sequence ``i`` yields the events ``(s_{t-1}, x_t, y_t, s_t)`` for ``t = 1..T_i``
        (project spec §1). Errors name the offending sequence index.
        """
        if not (len(states) == len(inputs) == len(outputs)):
            raise ValueError(
                f"Events.from_sequences: {len(states)} state sequences, {len(inputs)} input "
                f"sequences and {len(outputs)} output sequences; the counts must match"
            )
        if len(states) == 0:
            raise ValueError("Events.from_sequences: no sequences given (the event set is empty)")
        parts_s, parts_sn, parts_x, parts_y = [], [], [], []
        dim = None
        for i, (st, xs, ys) in enumerate(zip(states, inputs, outputs, strict=True)):
            try:
                st = _as_vectors(st, f"states[{i}]")
                xs = _as_symbols(xs, f"inputs[{i}]")
                ys = _as_symbols(ys, f"outputs[{i}]")
            except ValueError as err:
                raise ValueError(f"sequence {i}: {err}") from None
            except Exception as err:  # ragged nested lists
                raise ValueError(f"sequence {i}: could not read it as arrays ({err})") from None
            if dim is None:
                dim = st.shape[1]
            elif st.shape[1] != dim:
                raise ValueError(
                    f"sequence {i}: state dimension D={st.shape[1]} differs from D={dim} of sequence 0"
                )
            t = xs.shape[0]
            if ys.shape[0] != t or st.shape[0] != t + 1:
                raise ValueError(
                    f"sequence {i}: {st.shape[0]} states, {t} inputs, {ys.shape[0]} outputs; "
                    f"need T+1 states for T inputs and T outputs"
                )
            parts_s.append(st[:-1])
            parts_sn.append(st[1:])
            parts_x.append(xs)
            parts_y.append(ys)
        return cls(
            np.concatenate(parts_s),
            np.concatenate(parts_x),
            np.concatenate(parts_y),
            np.concatenate(parts_sn),
        )

    @property
    def n_events(self) -> int:
        return int(self.state.shape[0])

    @property
    def dim(self) -> int:
        return int(self.state.shape[1])

    @property
    def n_inputs(self) -> int:
        """``max input + 1`` (symbols may be sparse)."""
        return int(self.input.max()) + 1

    @property
    def n_outputs(self) -> int:
        """``max output + 1``."""
        return int(self.output.max()) + 1

    @property
    def fingerprint(self) -> str:
        """SHA-256 over shapes and bytes of all four arrays (identifies the event set)."""
        h = hashlib.sha256()
        for arr in (self.state, self.input, self.output, self.next_state):
            h.update(str(arr.shape).encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()

    def __len__(self) -> int:
        return self.n_events
