"""Native MuJoCo backend: the same ``MjModel`` rolled out with ``mujoco.rollout`` (multi-threaded).

The finger is driven exactly as in the MJX backend: before physics step ``i`` (time ``i*dt``) the
weld's mocap target is set to the line's point at ``(i+1)*dt``; the ball starts at rest on the
line's start. ``mujoco.rollout`` takes it as an
open-loop "control" whose spec is ``mjSTATE_MOCAP_POS``. Full-physics states come back for every
step; only the frames at the sampling period are kept. This is the oracle the MJX backend is
tested against (float64, C MuJoCo).
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_polyflap._actions import finger_position
from mjx_polyflap._scene import FINGER_JOINTS, N_QPOS, N_QVEL, POLYFLAP_BODY, TARGET_BODY

# Pushes per rollout call: larger calls join the thread pool less often; 128 x 3,000 steps x 20
# state values is a 61 MB buffer.
NATIVE_CHUNK = 128


def initial_state(model: mujoco.MjModel, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Full-physics initial state ([nstate]) and qpos [nq] with the ball and its target at
    ``start`` [3]."""
    data = mujoco.MjData(model)
    data.mocap_pos[0] = start
    data.qpos[7:10] = start
    mujoco.mj_forward(model, data)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    return state, data.qpos.copy()


def initial_states(model: mujoco.MjModel, starts: np.ndarray) -> np.ndarray:
    """:func:`initial_state`'s full-physics states [N, nstate] for ``starts`` [N, 3], from one
    MjData: the full-physics state holds only inputs (time, qpos, qvel, mocap, ...), which
    ``mj_forward`` does not change, so writing the ball and its target into one data and reading
    the state back gives the same bytes (tested) without 1 ms of MjData + mj_forward per push
    (3.7 s of the full grid)."""
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    out = np.empty((len(starts), mujoco.mj_stateSize(model, spec)))
    for i, s in enumerate(np.asarray(starts, np.float64)):
        data.mocap_pos[0] = s
        data.qpos[7:10] = s
        mujoco.mj_getState(model, data, out[i], spec)
    return out


def mocap_controls(lines: dict[str, np.ndarray], distance: float, dt: float, n_steps: int):
    """Mocap targets float [N, n_steps, 3]: row i is the line point at time (i+1)*dt."""
    t = (np.arange(1, n_steps + 1, dtype=np.float64) * dt)[None, :, None]  # [1, S, 1]
    return finger_position(
        lines["start"][:, None, :],
        lines["direction"][:, None, :],
        lines["duration"][:, None, None],
        distance,
        t,
    )  # [N, S, 3]


def run_native(
    model: mujoco.MjModel,
    lines: dict[str, np.ndarray],
    distance: float,
    n_frames: np.ndarray | int,
    substeps: int,
    *,
    n_threads: int | None = None,
    chunk: int = NATIVE_CHUNK,
    progress=None,
) -> dict[str, np.ndarray]:
    """Roll out every push for its own ``n_frames[i]`` frames (later frames repeat its last
    state); returns ``qpos`` float [N, F, 10], ``qvel`` float [N, F, 9] (F = max n_frames + 1)
    and ``finite`` bool [N]. Pushes are grouped by frame count so none runs longer than it
    records. ``chunk`` pushes per ``rollout`` call, into one reused state buffer."""
    assert model.body(POLYFLAP_BODY).id == 1 and model.body(TARGET_BODY).mocapid[0] == 0
    assert model.nq == N_QPOS and model.nv == N_QVEL
    assert model.jnt_qposadr[model.joint(FINGER_JOINTS[0]).id] == 7
    n = lines["start"].shape[0]
    frames = np.broadcast_to(np.asarray(n_frames, dtype=np.int64), (n,))
    f_max = int(frames.max(initial=1))
    dt = float(model.opt.timestep)
    qpos = np.empty((n, f_max + 1, model.nq))
    qvel = np.empty((n, f_max + 1, model.nv))
    finite = np.ones(n, dtype=bool)
    n_threads = n_threads or 1
    datas = [mujoco.MjData(model) for _ in range(n_threads)]
    spec = mujoco.mjtState.mjSTATE_MOCAP_POS.value
    nq, nv = model.nq, model.nv
    with mj_rollout.Rollout(nthread=n_threads if n_threads > 1 else 0) as roll:
        for nf in sorted(set(frames.tolist())):
            group = np.flatnonzero(frames == nf)
            n_steps = nf * substeps
            frame_idx = np.arange(1, nf + 1) * substeps - 1
            # Every physics step's state comes back; one buffer per frame count, reused by its
            # chunks (the last one's leading rows), instead of fresh pages every call.
            buf = np.empty((min(chunk, len(group)), n_steps, _state_size(model)))
            for lo in range(0, len(group), chunk):
                ids = group[lo : lo + chunk]
                sub = {k: v[ids] for k, v in lines.items()}
                init = initial_states(model, sub["start"])
                ctrl = mocap_controls(sub, distance, dt, n_steps)
                state = buf[: len(ids)]
                roll.rollout(model, datas, init, ctrl, control_spec=spec, state=state)
                # state columns: time, qpos (nq), qvel (nv), ...
                q = np.concatenate([init[:, None, 1 : 1 + nq], state[:, frame_idx, 1 : 1 + nq]], 1)
                v = np.concatenate(
                    [
                        init[:, None, 1 + nq : 1 + nq + nv],
                        state[:, frame_idx, 1 + nq : 1 + nq + nv],
                    ],
                    1,
                )
                qpos[ids] = np.concatenate([q, np.repeat(q[:, -1:], f_max - nf, axis=1)], 1)
                qvel[ids] = np.concatenate([v, np.repeat(v[:, -1:], f_max - nf, axis=1)], 1)
                finite[ids] = np.isfinite(state).all(axis=(1, 2))
                if progress is not None:
                    progress(len(ids))
    return {"qpos": qpos, "qvel": qvel, "finite": finite}


def _state_size(model: mujoco.MjModel) -> int:
    """Length of the full-physics state vector."""
    return mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS.value)
