"""Native MuJoCo backend: the same ``MjModel`` rolled out with ``mujoco.rollout`` (multi-threaded).

The finger is driven exactly as in the MJX backend: before physics step ``i`` (time ``i*dt``) the
mocap position is set to the line's point at ``(i+1)*dt``. ``mujoco.rollout`` takes it as an
open-loop "control" whose spec is ``mjSTATE_MOCAP_POS``. Full-physics states come back for every
step; only the frames at the sampling period are kept. This is the oracle the MJX backend is
tested against (float64, C MuJoCo).
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_polyflap._actions import finger_position
from mjx_polyflap._scene import FINGER_BODY, POLYFLAP_BODY


def initial_state(model: mujoco.MjModel, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Full-physics initial state ([nstate]) and qpos [7] with the finger at ``start`` [3]."""
    data = mujoco.MjData(model)
    data.mocap_pos[0] = start
    mujoco.mj_forward(model, data)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, state, spec)
    return state, data.qpos.copy()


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
    n_frames: int,
    substeps: int,
    *,
    n_threads: int | None = None,
    chunk: int = 64,
    progress=None,
) -> dict[str, np.ndarray]:
    """Roll out every push; returns ``qpos`` float [N, n_frames+1, 7], ``finger`` float
    [N, n_frames+1, 3], ``finite`` bool [N]."""
    assert model.body(POLYFLAP_BODY).id == 1 and model.body(FINGER_BODY).mocapid[0] == 0
    n = lines["start"].shape[0]
    n_steps = n_frames * substeps
    dt = float(model.opt.timestep)
    qpos = np.empty((n, n_frames + 1, model.nq))
    finger = np.empty((n, n_frames + 1, 3))
    finite = np.ones(n, dtype=bool)
    frame_idx = np.arange(1, n_frames + 1) * substeps - 1
    n_threads = n_threads or 1
    datas = [mujoco.MjData(model) for _ in range(n_threads)]
    spec = mujoco.mjtState.mjSTATE_MOCAP_POS.value
    with mj_rollout.Rollout(nthread=n_threads if n_threads > 1 else 0) as roll:
        for lo in range(0, n, chunk):
            hi = min(n, lo + chunk)
            sub = {k: v[lo:hi] for k, v in lines.items()}
            init = np.stack([initial_state(model, s)[0] for s in sub["start"]])
            ctrl = mocap_controls(sub, distance, dt, n_steps)
            state, _ = roll.rollout(model, datas, init, ctrl, control_spec=spec)
            # state columns: time, qpos (nq), qvel (nv), ...
            qpos[lo:hi, 0] = init[:, 1 : 1 + model.nq]
            qpos[lo:hi, 1:] = state[:, frame_idx, 1 : 1 + model.nq]
            finger[lo:hi, 0] = sub["start"]
            finger[lo:hi, 1:] = ctrl[:, frame_idx]
            finite[lo:hi] = np.isfinite(state).all(axis=(1, 2))
            if progress is not None:
                progress(hi - lo)
    return {"qpos": qpos, "finger": finger, "finite": finite}
