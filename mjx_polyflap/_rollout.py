"""MJX rollout of ONE push, and the one place it is vmapped and sharded.

``rollout`` simulates one push: a ``lax.scan`` over recorded frames with an inner ``fori_loop``
over the physics substeps of one sampling period, so only frames are kept in memory. The mocap
finger target is a pure function of the step index (the line point at time ``(i+1)*dt``, the same
rule as the native backend). ``batched_rollout`` is ``vmap(rollout)``; the driver jits it once per
(frames, substeps) and feeds it fixed-size chunks whose batch axis is sharded over a device mesh
with ``NamedSharding``.
"""

from __future__ import annotations

import contextlib
import functools
import io

import jax
import jax.numpy as jnp
from jax import lax

# mujoco-mjx 3.17 announces its absent optional Warp backend with a bare print() on import
# ("Failed to import warp: ..."), on every run of every command; swallow only that import's stdout.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

from mjx_polyflap._actions import finger_position

# Counts traces of `rollout` (each trace precedes one compilation); tests assert a second call
# with the same shapes does not trace (hence does not compile) again.
TRACE_COUNT = [0]


def rollout(
    model: mjx.Model,
    data0: mjx.Data,
    start: jax.Array,
    direction: jax.Array,
    duration: jax.Array,
    *,
    distance: float,
    n_frames: int,
    substeps: int,
) -> tuple[jax.Array, jax.Array]:
    """One push. ``start``/``direction`` float [3], ``duration`` float [].

    Returns ``qpos`` float [n_frames + 1, nq] (frame 0 = initial) and ``finite`` bool [] (False if
    position or velocity ever went non-finite).
    """
    TRACE_COUNT[0] += 1
    dt = model.opt.timestep
    d = data0.replace(mocap_pos=start[None, :].astype(data0.mocap_pos.dtype))

    def substep(i, d):
        t = jnp.asarray(i + 1).astype(dt.dtype) * dt  # asarray: i is a Python int under disable_jit
        target = finger_position(start, direction, duration, distance, t)
        d = d.replace(mocap_pos=target[None, :].astype(d.mocap_pos.dtype))
        return mjx.step(model, d)

    def frame(carry, f):
        d, ok = carry
        d = lax.fori_loop(f * substeps, (f + 1) * substeps, substep, d)
        ok = ok & jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        return (d, ok), d.qpos

    (_, ok), qpos = lax.scan(frame, (d, jnp.array(True)), jnp.arange(n_frames, dtype=jnp.int32))
    qpos = jnp.concatenate([d.qpos[None, :], qpos], axis=0)  # [n_frames + 1, nq]
    return qpos, ok


def batched_rollout(model, data0, start, direction, duration, *, distance, n_frames, substeps):
    """``vmap`` of :func:`rollout` over the batch axis of start/direction/duration ([B, 3], [B, 3],
    [B]); model and initial data are shared. Returns qpos [B, n_frames+1, nq], finite [B]."""
    fn = functools.partial(rollout, distance=distance, n_frames=n_frames, substeps=substeps)
    return jax.vmap(fn, in_axes=(None, None, 0, 0, 0))(model, data0, start, direction, duration)
