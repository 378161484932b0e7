"""``simulate``: every selected push as one batched MJX simulation (or native ``mujoco.rollout``).

The MJX path is ``jit(vmap(rollout))`` (``_rollout.py``), jitted once per (frames, substeps) at
this driver and run on every shard of the batch (see ``_sharded_call``). The batch is split into fixed-size chunks of
``SimConfig.chunk_size`` pushes per device (the last chunk padded with copies of its first push)
so every chunk reuses one compiled executable; each chunk's batch axis is sharded over all
``jax.devices()`` with ``NamedSharding`` and each device runs the vmapped program on its shard.
Results are bit-identical for 1 and 2 devices because every device runs the same single-device
program on the same local batch size. A tqdm bar counts pushes
per chunk.

Solver settings (``SceneConfig.solver_iterations`` / ``ls_iterations``) were chosen by outcome
agreement of MJX (float32) with native MuJoCo (float64) on the same model: 120 seeded-sampled full
pushes (seed 1) at a 90° fold, ``benchmarks/bench_sim.py --agreement --sample 120``:

    iterations/ls_iterations   4/8     6/12    8/16
    outcome agreement          97.5 %  99.2 %  100 %

4/8 misses the 98 % bar. 6/12 passes it by one push; 8/16 (the default) is the cheapest setting
with a margin, and the test (``tests/test_sim_agreement.py``, another 128-push sample) keeps the
check. Cost under vmap grows with iterations x ls_iterations (scenario.md).

MJX internals rely on implicit rank and dtype promotion, which the strict test settings
(``jax_numpy_rank_promotion="raise"``, ``jax_numpy_dtype_promotion="strict"``) reject, so the MJX
calls are wrapped in ``jax.numpy_rank_promotion("allow")`` + ``jax.numpy_dtype_promotion("standard")``
here (and only here).

Arm kinematics: the finger's recorded frames are known before the physics runs (the line), so
batched IK (ARM's ``_ik.solve_ik``) runs first; actions whose path exceeds ``REACH_TOLERANCE`` at any
frame are excluded with a warning naming how many and which, never simulated. Pushes whose state
goes non-finite are excluded after simulation the same way (recorded in ``Dataset.excluded``).
"""

from __future__ import annotations

import contextlib
import functools
import math
import warnings

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_polyflap._actions import Actions, push_lines, select_actions
from mjx_polyflap._config import Config
from mjx_polyflap._dataset import Dataset, build_dataset
from mjx_polyflap._native import run_native
from mjx_polyflap._records import frames_per_speed
from mjx_polyflap._rollout import batched_rollout
from mjx_polyflap._scene import build_model


def _mjx_numerics():
    """MJX needs implicit rank/dtype promotion (see module docstring)."""
    stack = contextlib.ExitStack()
    stack.enter_context(jax.numpy_rank_promotion("allow"))
    stack.enter_context(jax.numpy_dtype_promotion("standard"))
    return stack


@functools.cache
def _compiled_batch(distance: float, n_frames: int, substeps: int):
    """The one jitted unit: ``jit(vmap(rollout))`` for fixed (distance, frames, substeps); XLA
    compiles it once per device it is called on (inputs committed to that device)."""
    return jax.jit(
        functools.partial(batched_rollout, distance=distance, n_frames=n_frames, substeps=substeps)
    )


@functools.cache
def _device_model(scene, device_id: int):
    """mjx Model and initial Data of the scene on one device (cached)."""
    from mjx_polyflap._rollout import mjx

    model = build_model(scene)
    device = {d.id: d for d in jax.devices()}[device_id]
    with _mjx_numerics():
        mx = mjx.put_model(model)
        d0 = mjx.make_data(mx)
        mx, d0 = jax.device_put((mx, d0), device)
    return mx, d0


@functools.cache
def _mesh(device_ids: tuple[int, ...]) -> Mesh:
    by_id = {d.id: d for d in jax.devices()}
    return Mesh(np.array([by_id[i] for i in device_ids]), ("batch",))


def chunk_layout(n: int, chunk_size: int, n_devices: int) -> tuple[int, int]:
    """(padded chunk size, number of chunks) for n pushes: ``chunk_size`` pushes per device, so a
    chunk holds ``chunk_size * n_devices``; the last chunk is padded."""
    size = chunk_size * n_devices
    return size, max(1, math.ceil(n / size))


def _sharded_call(fn, models, args: list[jax.Array], sharding: NamedSharding):
    """Run ``fn`` on every addressable shard of the batch-sharded ``args`` on that shard's device
    (asynchronously, so the devices run in parallel) and reassemble batch-sharded outputs.

    Each device executes the SAME single-device program on a local batch of the same size, so
    the results are bit-identical for any device count. (``jit`` of the sharded global batch, or
    ``shard_map``, compiles a different SPMD program for 2 partitions than for 1, and XLA's
    different fusion order gave 1e-8 differences that contact dynamics grew to 1e-3 m, measured.)
    """
    shards = [sorted(a.addressable_shards, key=lambda s: s.index[0].start or 0) for a in args]
    outs = []
    for j, shard in enumerate(shards[0]):
        mx, d0 = models[shard.device.id]
        outs.append(fn(mx, d0, *(sh[j].data for sh in shards)))
    n = args[0].shape[0]
    return tuple(
        jax.make_array_from_single_device_arrays(
            (n, *outs[0][k].shape[1:]), sharding, [o[k] for o in outs]
        )
        for k in range(len(outs[0]))
    )


def run_mjx(
    config: Config,
    lines: dict[str, np.ndarray],
    n_frames: int,
    substeps: int,
    *,
    devices=None,
    progress=None,
) -> dict[str, np.ndarray]:
    """MJX backend: qpos float64 [N, n_frames+1, 7] (from float32), finite bool [N]."""
    devices = list(jax.devices() if devices is None else devices)
    device_ids = tuple(d.id for d in devices)
    mesh = _mesh(device_ids)
    models = {i: _device_model(config.scene, i) for i in device_ids}
    fn = _compiled_batch(config.push.distance, n_frames, substeps)
    n = lines["start"].shape[0]
    size, n_chunks = chunk_layout(n, config.simulation.chunk_size, len(devices))
    batch_sharding = NamedSharding(mesh, PartitionSpec("batch"))
    qpos = np.empty((n, n_frames + 1, 7))
    finite = np.empty(n, dtype=bool)
    for c in range(n_chunks):
        lo, hi = c * size, min(n, (c + 1) * size)
        idx = np.arange(lo, lo + size)
        idx = np.where(idx < hi, idx, lo)  # pad with copies of the chunk's first push
        args = [
            jax.device_put(np.asarray(lines[k][idx], np.float32), batch_sharding)
            for k in ("start", "direction", "duration")
        ]  # [size, 3], [size, 3], [size], batch axis sharded over the mesh
        with _mjx_numerics():
            q, ok = _sharded_call(fn, models, args, batch_sharding)
        qpos[lo:hi] = np.asarray(q, dtype=np.float64)[: hi - lo]
        finite[lo:hi] = np.asarray(ok)[: hi - lo]
        if progress is not None:
            progress(hi - lo)
    return {"qpos": qpos, "finite": finite}


def _solve_ik(targets: np.ndarray):
    """ARM's batched IK on unique targets; (joints [..., 5], error [...], tolerance) or None."""
    try:
        from mjx_polyflap import _ik
    except ImportError as e:  # ARM's module not present yet: keep going, say so
        warnings.warn(
            f"mjx_polyflap._ik unavailable ({e}); joints/ik_error are zeros", stacklevel=3
        )
        return None
    flat = targets.reshape(-1, 3)
    uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
    joints, err = _ik.solve_ik(uniq)
    inverse = inverse.reshape(-1)
    return (
        joints[inverse].reshape((*targets.shape[:-1], joints.shape[-1])),
        err[inverse].reshape(targets.shape[:-1]),
        float(_ik.REACH_TOLERANCE),
    )


def simulate(
    config: Config, actions: Actions | None = None, *, progress: bool = True, devices=None
) -> Dataset:
    """Simulate every push of ``actions`` (default ``select_actions(config.actions)``) and record
    the dataset of the seed paper's push experiment (poses f_t, p_t, tilt θ, motor features,
    input symbols x_t, output labels y_t, outcome class).

    ``devices``: MJX devices to shard over (default all ``jax.devices()``). ``progress``: tqdm bar
    over pushes, updated per chunk.
    """
    if not isinstance(config, Config):
        raise ValueError(f"config must be an mjx_polyflap.Config, got {type(config).__name__}")
    actions = select_actions(config.actions) if actions is None else actions
    if not isinstance(actions, Actions):
        raise ValueError(f"actions must be mjx_polyflap.Actions, got {type(actions).__name__}")
    scene, push = config.scene, config.push
    substeps = round(push.sample_period / scene.timestep)
    fps = frames_per_speed(push)
    excluded: list[tuple[tuple[int, int, int], str]] = []

    n_frames = max((fps[s] for s in set(actions.speed.tolist())), default=1)
    lines = push_lines(scene, push, actions)
    # Finger frames are the line at the sample times (frame 0 = start).
    t = np.arange(n_frames + 1) * push.sample_period  # [F+1]
    frac = np.minimum(t[None, :] / lines["duration"][:, None], 1.0)  # [N, F+1]
    finger_pos = lines["start"][:, None, :] + lines["direction"][:, None, :] * (
        push.distance * frac[..., None]
    )  # [N, F+1, 3]

    keep = np.ones(len(actions), dtype=bool)
    ik = _solve_ik(finger_pos) if len(actions) else None
    if ik is not None:
        joints, ik_error, tol = ik
        bad = ik_error.max(axis=1) > tol
        if bad.any():
            which = [actions[i] for i in np.flatnonzero(bad)]
            warnings.warn(
                f"{len(which)} of {len(actions)} actions are out of the arm's reach (IK error > "
                f"{tol} m) and are excluded: {which}",
                stacklevel=2,
            )
            excluded += [(a, "unreachable") for a in which]
        keep &= ~bad
    else:
        joints = np.zeros((*finger_pos.shape[:2], 5))
        ik_error = np.zeros(finger_pos.shape[:2])

    idx = np.flatnonzero(keep)
    sim_lines = {k: v[idx] for k, v in lines.items()}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(idx), desc=f"simulate ({config.simulation.backend})", unit="push")
    try:
        cb = bar.update if bar is not None else None
        if len(idx) == 0:
            raw = {"qpos": np.zeros((0, n_frames + 1, 7)), "finite": np.zeros(0, dtype=bool)}
        elif config.simulation.backend == "mjx":
            raw = run_mjx(config, sim_lines, n_frames, substeps, devices=devices, progress=cb)
        else:
            import os

            raw = run_native(
                build_model(scene),
                sim_lines,
                push.distance,
                n_frames,
                substeps,
                n_threads=config.simulation.n_threads or os.cpu_count(),
                chunk=config.simulation.chunk_size,
                progress=cb,
            )
    finally:
        if bar is not None:
            bar.close()

    ok = raw["finite"] & np.isfinite(raw["qpos"]).all(axis=(1, 2))
    if not ok.all():
        which = [actions[i] for i in idx[~ok]]
        warnings.warn(
            f"{len(which)} pushes went non-finite and are flagged as failed: {which}", stacklevel=2
        )
        excluded += [(a, "non-finite") for a in which]
    good = idx[ok]
    return build_dataset(
        config=config,
        actions=actions[good],
        lines={k: v[good] for k, v in lines.items()},
        qpos=raw["qpos"][ok],
        finger_pos=finger_pos[good],
        joints=joints[good],
        ik_error=ik_error[good],
        excluded=excluded,
    )
