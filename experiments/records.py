"""Typed records handed from stage to stage (and written as the run directory's JSON files).

Each record is a frozen dataclass with ``to_dict`` (what the JSON file holds) and
``from_dict`` (read back on resume); stages pass these, never loose dicts.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Any

import numpy as np

import cryssmex_jax as cx

__all__ = ["EventsRecord", "ExtractionRecord", "history_dict"]


def _fields(cls: type, d: dict[str, Any]) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)} in the stored record")
    return d


@dataclasses.dataclass(frozen=True)
class EventsRecord:
    """``events.json``: the train/held-out split and what the training events look like.

    dataset_hash / events_hash: what the split was built from (a change discards the extraction).
    train: the pushes the reported machine is extracted from (all pushes);
    held_out: pushes never used for that machine (none: the k-fold evaluation holds out every
    push once, in ``folds``, each fold extracting its own machine);
    folds: the held-out push indices of each fold of ``[evaluation] folds`` (() when 0).
    splits: the folds of the other ``[evaluation] split`` kinds: kind, index, group (label),
    table and test (held-out push indices) each; written only when there are any.
    n_symbols_in_one_push_only, mean_pushes_per_symbol: how often an input symbol recurs across
    training pushes (the encoding point of the report).
    """

    dataset_hash: str
    events_hash: str
    train: tuple[int, ...]
    held_out: tuple[int, ...]
    n_train_pushes: int
    n_held_out_pushes: int
    n_events: int
    state_components: tuple[str, ...]
    n_input_symbols: int
    n_inputs_observed: int
    n_symbols_in_one_push_only: int
    mean_pushes_per_symbol: float
    n_outputs_observed: int
    n_train_events_input_max: int
    folds: tuple[tuple[int, ...], ...] = ()
    splits: tuple[dict[str, Any], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d = {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
        d["folds"] = [list(f) for f in self.folds]
        if not self.splits:
            del d["splits"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EventsRecord:
        d = dict(_fields(cls, d))
        for k in ("train", "held_out", "state_components"):
            d[k] = tuple(d[k])
        d["folds"] = tuple(tuple(f) for f in d.get("folds", ()))
        d["splits"] = tuple(dict(f) for f in d.get("splits", ()))
        return cls(**d)


def history_dict(rec: cx.IterationRecord) -> dict[str, Any]:
    """One iteration record as plain JSON values (NumPy scalars -> Python numbers)."""
    return {
        f.name: (v.item() if isinstance(v, np.generic) else v)
        for f in dataclasses.fields(rec)
        for v in (getattr(rec, f.name),)
    }


@dataclasses.dataclass(frozen=True)
class ExtractionRecord:
    """``extraction.json``: how the extraction ended, and its per-iteration history.

    machine_sha256: sha256 of the machine.json text written beside it ("" when not recorded),
    so a machine.json that is not this extraction's (damaged, or another run's) is recognised.
    """

    converged: bool
    stop_reason: str
    iterations: int
    n_states: int
    n_inputs: int
    n_outputs: int
    is_deterministic: bool
    history: tuple[cx.IterationRecord, ...]
    machine_sha256: str = ""

    @classmethod
    def of(cls, result: cx.ExtractResult, machine_json: str | None = None) -> ExtractionRecord:
        """The record of `result`; `machine_json`: the machine.json text saved beside it."""
        m = result.machine
        return cls(
            converged=bool(result.converged),
            stop_reason=str(result.stop_reason),
            iterations=result.iterations,
            n_states=int(m.n_states),
            n_inputs=int(m.n_inputs),
            n_outputs=int(m.n_outputs),
            is_deterministic=bool(m.is_deterministic),
            history=tuple(result.history),
            machine_sha256="" if machine_json is None else _sha256(machine_json),
        )

    @property
    def stop_text(self) -> str:
        """How the extraction ended, for a reader: the stop reason, except that a machine which
        stopped "deterministic" under the noise rule but still has stochastic (state, input)
        pairs says so (the rule set their rare transitions aside: docs/cryssmex.md §4)."""
        if self.stop_reason != "deterministic" or self.is_deterministic or not self.history:
            return self.stop_reason
        last = self.history[-1]
        return (
            f"deterministic up to the noise rule: {last.n_noise:,} events on "
            f"{last.n_nondeterministic:,} stochastic (state, input) pairs below the split floor"
        )

    def matches(self, machine_json: str, machine: cx.Machine) -> bool:
        """Whether `machine` (parsed from `machine_json`) is the machine this record describes."""
        if self.machine_sha256 and self.machine_sha256 != _sha256(machine_json):
            return False
        return (machine.n_states, machine.n_inputs, machine.n_outputs) == (
            self.n_states,
            self.n_inputs,
            self.n_outputs,
        )

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["history"] = [history_dict(r) for r in self.history]
        if not self.machine_sha256:
            del d["machine_sha256"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ExtractionRecord:
        d = dict(_fields(cls, d))
        d["history"] = tuple(cx.IterationRecord(**r) for r in d["history"])
        return cls(**d)


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()
