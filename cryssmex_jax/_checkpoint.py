"""Orbax checkpoints of the extraction state (one step per iteration).

Each step holds two items, written atomically together by
``orbax.checkpoint.CheckpointManager``: ``state`` — the :class:`Quantizer`
pytree at its capacity — and ``meta`` — JSON with the iteration counter,
history, the partitions seen so far (for the split-undone-by-merge check),
the patience counters, the capacity, and the config and event-set
fingerprints. Restore reads ``meta`` first and restores ``state`` against
``jax.eval_shape`` of a quantizer at the stored capacity.
"""

from __future__ import annotations

import os

import jax
import orbax.checkpoint as ocp

from cryssmex_jax._quantizer import Quantizer, init_quantizer

MAX_TO_KEEP = 3


class Checkpointer:
    """Thin wrapper over ``ocp.CheckpointManager`` for :func:`cryssmex_jax.extract`."""

    def __init__(self, directory: str | os.PathLike):
        path = os.path.abspath(os.fspath(directory))
        self._mgr = ocp.CheckpointManager(
            path,
            options=ocp.CheckpointManagerOptions(max_to_keep=MAX_TO_KEEP, create=True),
        )

    def latest(self) -> tuple[Quantizer, dict] | None:
        """The latest (quantizer, meta), or None for an empty directory."""
        step = self._mgr.latest_step()
        if step is None:
            return None
        meta = self._mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        cap, dim = int(meta["capacity"]), int(meta["dim"])
        abstract = jax.eval_shape(lambda: init_quantizer(cap, dim))
        state = self._mgr.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract))
        )["state"]
        return state, meta

    def save(self, step: int, quant: Quantizer, meta: dict) -> None:
        self._mgr.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(quant), meta=ocp.args.JsonSave(meta)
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
