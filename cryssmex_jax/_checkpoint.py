"""Orbax checkpoints of the extraction: one step per accepted iteration.

A step is exactly an :class:`~cryssmex_jax._extract.ExtractState` plus the config, as two
items written atomically together by ``orbax.checkpoint.CheckpointManager``: ``state`` — the
state's arrays (the :class:`Quantizer` pytree at its capacity and the leaf of every event
vector) — and ``meta`` — JSON with the state's counters (iteration, best, since), the
partitions seen so far (for the split-undone-by-merge check), the history, the capacity, the
config and the event-set fingerprint. Restore reads ``meta`` first and restores ``state``
against ``jax.eval_shape`` of arrays of the stored capacity; the state's analysis (a cache) is
recomputed from the restored arrays.

A step that cannot be restored (data failing orbax's checksum, metadata that is not JSON or
lacks a field, an orbax step record ``_CHECKPOINT_METADATA`` that is not a JSON object, missing
files) is damaged: :meth:`Checkpointer.latest` logs one warning line
naming its directory, deletes it (so the resumed run can write that step again) and falls back
to the step before; with no intact step the extraction starts over. The manager is opened with
``lightweight_initialize``, so orbax itself never reads the step records (it would log a record it
cannot parse through absl and go on); :meth:`Checkpointer._restore` checks the record of the step
it restores instead.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp
import tensorstore as ts

from cryssmex_jax._quantizer import init_quantizer

MAX_TO_KEEP = 3
_log = logging.getLogger(__name__)
# The fields of a step's JSON record (Checkpointer.save).
_META_KEYS = (
    "iteration",
    "best",
    "since",
    "seen",
    "history",
    "capacity",
    "dim",
    "n_events",
    "events",
    "config",
)
# orbax's record of a step (its items' handlers, timestamps), a JSON object in the step directory.
_STEP_RECORD = "_CHECKPOINT_METADATA"


class Checkpointer:
    """Thin wrapper over ``ocp.CheckpointManager`` for :func:`cryssmex_jax.extract`."""

    def __init__(self, directory: str | os.PathLike):
        path = os.path.abspath(os.fspath(directory))
        if os.path.exists(path) and not os.path.isdir(path):
            raise ValueError(f"checkpoint_dir {path}: a file, not a directory")
        self.path = path
        # lightweight_initialize: the step records are not read on opening (only their times and
        # metrics would be, which nothing here uses); a damaged one would be logged by absl.
        self._mgr = ocp.CheckpointManager(
            path,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=MAX_TO_KEEP, create=True, lightweight_initialize=True
            ),
        )

    def latest(self) -> tuple[dict, dict] | None:
        """The latest intact ({"quantizer", "node"}, meta), or None when no step is intact (or
        none exists). Damaged steps after it are deleted, each with one warning line."""
        for step in sorted(self._mgr.all_steps(), reverse=True):
            try:
                return self._restore(step)
            except Exception as err:  # any unreadable step is skipped, never fatal
                path = self._step_dir(step)
                reason = " ".join(str(err).split())[:200] or type(err).__name__
                _log.warning(
                    "checkpoint %s is damaged (%s); falling back to the step before", path, reason
                )
                self._mgr.delete(step)
        return None

    def _restore(self, step: int) -> tuple[dict, dict]:
        _check_step_record(self._step_dir(step))
        meta = self._mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        missing = [k for k in _META_KEYS if not isinstance(meta, dict) or k not in meta]
        if missing:
            raise ValueError(f"its metadata lacks {missing[0]!r}")
        cap, dim, n = int(meta["capacity"]), int(meta["dim"]), int(meta["n_events"])
        abstract = jax.eval_shape(
            lambda: {
                "quantizer": init_quantizer(cap, dim),
                "node": jnp.zeros(2 * n, jnp.int32),
            }
        )
        _read_arrays(os.path.join(self._step_dir(step), "state"), abstract)
        state = self._mgr.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
        )["state"]
        return state, meta

    def _step_dir(self, step: int) -> str:
        return os.path.join(os.fspath(self._mgr.directory), str(step))

    def save(self, st, config_fields: dict, events_fp: str, n_events: int) -> None:
        """Save ExtractState ``st`` (its arrays + counters) with the config and event identity."""
        meta = {
            "iteration": st.iteration,
            "best": st.best,
            "since": st.since,
            "seen": list(st.seen),
            "history": [dataclasses.asdict(r) for r in st.history],
            "capacity": st.quantizer.capacity,
            "dim": int(st.quantizer.vectors.shape[1]),
            "n_events": n_events,
            "events": events_fp,
            "config": config_fields,
        }
        arrays = {"quantizer": st.quantizer, "node": st.node}
        self._mgr.save(
            st.iteration,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(arrays), meta=ocp.args.JsonSave(meta)
            ),
        )

    def close(self) -> None:
        self._mgr.wait_until_finished()
        self._mgr.close()


def _check_step_record(step_dir: str) -> None:
    """Raise unless the step's ``_CHECKPOINT_METADATA`` is a JSON object."""
    try:
        with open(os.path.join(step_dir, _STEP_RECORD), encoding="utf-8") as f:
            record = json.loads(f.read())
    except OSError as err:
        raise ValueError(f"its {_STEP_RECORD} is unreadable ({err.strerror})") from None
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        raise ValueError(f"its {_STEP_RECORD} is not JSON ({err})") from None
    if not isinstance(record, dict):
        raise ValueError(f"its {_STEP_RECORD} is not a JSON object")


def _read_arrays(state_dir: str, abstract) -> None:
    """Read every array of a step's ``state`` item with tensorstore (orbax's storage: zarr arrays
    in an OCDBT database, one per pytree path, e.g. ``quantizer.kind``), raising on the first
    that fails its checksum or cannot be decoded.

    Why before orbax's restore: orbax reads the arrays in concurrent asyncio tasks; when one fails
    the others' errors are never retrieved, and asyncio prints them (tracebacks) when the tasks
    are collected. A synchronous read of a few kilobytes to megabytes finds the damage first."""
    for path, _ in jax.tree_util.tree_flatten_with_path(abstract)[0]:
        # DictKey .key / GetAttrKey .name (the Quantizer's fields): orbax's "quantizer.kind".
        name = ".".join(str(k.key if hasattr(k, "key") else k.name) for k in path)
        spec = {
            "driver": "zarr",
            "kvstore": {
                "driver": "ocdbt",
                "base": {"driver": "file", "path": state_dir + os.sep},
                "path": f"{name}/",
            },
        }
        try:
            ts.open(spec, open=True).result().read().result()
        except Exception as err:
            raise ValueError(f"array {name!r} is unreadable ({err})") from None


def check_compatible(
    meta: dict,
    config_fields: dict,
    events_fp: str,
    n_events: int,
    dim: int,
    defaults: dict | None = None,
    directory: str = "",
) -> None:
    """Refuse a checkpoint from other events or another config, saying what differs and naming
    ``directory``, the checkpoints'. A field the checkpoint's config lacks (saved before the
    field existed) counts as its value in ``defaults``, the config's defaults."""
    problems = []
    if meta.get("events") != events_fp:
        problems.append(
            f"event set differs (checkpoint: {meta.get('n_events')} events, fingerprint "
            f"{str(meta.get('events'))[:12]}…; now: {n_events} events, fingerprint {events_fp[:12]}…)"
        )
    if meta.get("dim") != dim:
        problems.append(f"state dimension differs (checkpoint D={meta.get('dim')}, now D={dim})")
    stored = {**(defaults or {}), **meta.get("config", {})}
    for key in sorted(set(stored) | set(config_fields)):
        if stored.get(key) != config_fields.get(key):
            problems.append(
                f"config field {key!r} differs (checkpoint {stored.get(key)!r}, now {config_fields.get(key)!r})"
            )
    if problems:
        raise ValueError(
            f"checkpoint_dir {directory}: checkpoint does not belong to this extraction: "
            + "; ".join(problems)
            + " (give another checkpoint_dir, or delete this one to start over)"
        )
