"""Orbax checkpoints of the extraction: one step per accepted iteration.

A step is exactly an :class:`~cryssmex_jax._extract.ExtractState` plus the config, as two
items written atomically together by ``orbax.checkpoint.CheckpointManager``: ``state`` — the
state's arrays (the :class:`Quantizer` pytree at its capacity and the leaf of every event
vector) — and ``meta`` — JSON with the state's counters (iteration, best, since), the
partitions seen so far (for the split-undone-by-merge check), the history, the capacity, the
config and the event-set fingerprint. Restore reads ``meta`` first and restores ``state``
against ``jax.eval_shape`` of arrays of the stored capacity; the state's analysis (a cache) is
recomputed from the restored arrays.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp

from cryssmex_jax._quantizer import init_quantizer

MAX_TO_KEEP = 3


class Checkpointer:
    """Thin wrapper over ``ocp.CheckpointManager`` for :func:`cryssmex_jax.extract`."""

    def __init__(self, directory: str | os.PathLike):
        path = os.path.abspath(os.fspath(directory))
        self._mgr = ocp.CheckpointManager(
            path,
            options=ocp.CheckpointManagerOptions(max_to_keep=MAX_TO_KEEP, create=True),
        )

    def latest(self) -> tuple[dict, dict] | None:
        """The latest ({"quantizer", "node"}, meta), or None for an empty directory."""
        step = self._mgr.latest_step()
        if step is None:
            return None
        meta = self._mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        cap, dim, n = int(meta["capacity"]), int(meta["dim"]), int(meta["n_events"])
        abstract = jax.eval_shape(
            lambda: {
                "quantizer": init_quantizer(cap, dim),
                "node": jnp.zeros(2 * n, jnp.int32),
            }
        )
        state = self._mgr.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
        )["state"]
        return state, meta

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


def check_compatible(
    meta: dict, config_fields: dict, events_fp: str, n_events: int, dim: int
) -> None:
    """Refuse a checkpoint from other events or another config, saying what differs."""
    problems = []
    if meta.get("events") != events_fp:
        problems.append(
            f"event set differs (checkpoint: {meta.get('n_events')} events, fingerprint "
            f"{str(meta.get('events'))[:12]}…; now: {n_events} events, fingerprint {events_fp[:12]}…)"
        )
    if meta.get("dim") != dim:
        problems.append(f"state dimension differs (checkpoint D={meta.get('dim')}, now D={dim})")
    stored = meta.get("config", {})
    for key in sorted(set(stored) | set(config_fields)):
        if stored.get(key) != config_fields.get(key):
            problems.append(
                f"config field {key!r} differs (checkpoint {stored.get(key)!r}, now {config_fields.get(key)!r})"
            )
    if problems:
        raise ValueError("checkpoint does not belong to this extraction: " + "; ".join(problems))
