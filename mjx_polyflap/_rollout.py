"""MJX rollout of ONE push, and the one place it is vmapped.

``rollout`` simulates one push: a ``lax.scan`` over recorded frames with an inner ``fori_loop``
over the physics substeps of one sampling period, so only frames are kept in memory. The mocap
target of the finger weld is a pure function of the step index (the line point at time
``(i+1)*dt``, the same rule as the native backend). ``n_active`` (a runtime scalar shared by the
whole batch, not a static shape) is the number of frames actually simulated: later frames repeat
the last state through an un-batched ``lax.cond``, so a chunk of fast pushes does not pay for the
slow pushes' duration and one compiled program serves every speed. ``batched_rollout`` is
``vmap(rollout)``; the driver (``_simulate.py``) compiles it once per chunk shape and runs that
executable on every device.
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

BALL_QPOS = slice(7, 10)  # ball slide joints = ball centre in world coordinates (see _scene)


def rollout(
    model: mjx.Model,
    data0: mjx.Data,
    start: jax.Array,
    direction: jax.Array,
    duration: jax.Array,
    n_active: jax.Array | int | None = None,
    *,
    distance: float,
    n_frames: int,
    substeps: int,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One push. ``start``/``direction`` float [3], ``duration`` float [], ``n_active`` int []
    (frames to simulate, default all ``n_frames``; later frames repeat the last state).

    Returns ``qpos`` float [n_frames + 1, nq] and ``qvel`` float [n_frames + 1, nv] (frame 0 =
    initial) and ``finite`` bool [] (False if position or velocity ever went non-finite).
    """
    n_active = n_frames if n_active is None else n_active
    dt = model.opt.timestep
    qpos0 = data0.qpos.at[BALL_QPOS].set(start.astype(data0.qpos.dtype))
    d = data0.replace(qpos=qpos0, mocap_pos=start[None, :].astype(data0.mocap_pos.dtype))

    def substep(i, d):
        t = jnp.asarray(i + 1).astype(dt.dtype) * dt  # asarray: i is a Python int under disable_jit
        target = finger_position(start, direction, duration, distance, t)
        d = d.replace(mocap_pos=target[None, :].astype(d.mocap_pos.dtype))
        return mjx.step(model, d)

    def advance(f, d):
        return lax.fori_loop(f * substeps, (f + 1) * substeps, substep, d)

    def frame(carry, f):
        d, ok = carry
        d = lax.cond(f < n_active, advance, lambda _, d: d, f, d)
        ok = ok & jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        return (d, ok), (d.qpos, d.qvel)

    frames = jnp.arange(n_frames, dtype=jnp.int32)
    (_, ok), (qpos, qvel) = lax.scan(frame, (d, jnp.array(True)), frames)
    qpos = jnp.concatenate([d.qpos[None, :], qpos], axis=0)  # [n_frames + 1, nq]
    qvel = jnp.concatenate([d.qvel[None, :], qvel], axis=0)  # [n_frames + 1, nv]
    return qpos, qvel, ok


def batched_rollout(
    model, data0, start, direction, duration, n_active, *, distance, n_frames, substeps
):
    """``vmap`` of :func:`rollout` over the batch axis of start/direction/duration ([B, 3], [B, 3],
    [B]); model, initial data and ``n_active`` (int []) are shared, so the frame ``cond`` stays a
    real branch. Returns qpos [B, n_frames+1, nq], qvel [B, n_frames+1, nv], finite [B]."""
    fn = functools.partial(rollout, distance=distance, n_frames=n_frames, substeps=substeps)
    return jax.vmap(fn, in_axes=(None, None, 0, 0, 0, None))(
        model, data0, start, direction, duration, n_active
    )
