"""``simulate``: every selected push as one batched simulation, MJX or native ``mujoco.rollout``.

Backend: ``SimConfig.backend="auto"`` (default) runs native ``mujoco.rollout`` (C MuJoCo, float64,
multi-threaded) when JAX has only CPU devices, because on a CPU it is several times faster than
MJX (``benchmarks/bench_sim.py``), and MJX when an accelerator (GPU/TPU) is present; the choice
and its reason are logged (logger ``mjx_polyflap``, level INFO) and stored in the dataset's
metadata (``"backend"``).

The batched MJX simulation is fixed-shape chunks of ONE compiled program, run on every device:
pushes are grouped by speed, each group split into chunks of ``SimConfig.chunk_size`` pushes per
device (the last chunk of a group padded with copies of its first push); a chunk's batch axis is
split over ``jax.devices()``, each device running the vmapped ``rollout`` on its local shard
(see ``_sharded_call``). Every chunk simulates exactly its speed's frames (``n_active``, a
runtime argument: no push runs longer than its duration + settle, and one compile serves all
speeds). Results are bit-identical for 1 and 2 devices because every device runs the same
single-device program on the same local batch size.

Solver settings (``SceneConfig.solver_iterations`` / ``ls_iterations``, used by BOTH backends)
and MJX precision (``SimConfig.mjx_dtype``) were chosen by outcome AND per-step label agreement of
MJX with native MuJoCo (float64) on the same model, on samples the tests do not use
(``benchmarks/bench_sim.py --agreement``; 2 CPU devices, loaded machine):

    sample      MJX          iterations/ls   outcomes   labels/step   identical seqs   steps/s
    seed 1/120  float32      8/4             97.5 %     97.0 %        75.8 %           2.4k
    seed 1/120  float32      8/16            96.7 %     96.0 %        75.0 %           1.8k
    seed 3/128  float32      8/16            97.7 %     99.1 %        78.9 %           -
    seed 3/128  float64      8/16            98.4 %     99.4 %        82.8 %           -

In float32 the line-search length does not change agreement systematically (8/4 vs 8/16 differ
by one push and run 1.3x faster): what separates the engines is float32 rounding in the contact
solve (the resting creep, ``_records.py``) and the chaotic growth of any difference at contact
transitions. Float64 MJX (the default) removes the creep and gives the best label agreement;
8/16 stays the default because float64 was only measured there (earlier outcome-only sweep,
float32: 4/8 97.5 %, 6/12 99.2 %, 8/16 100 % of 120 pushes). Cost under vmap grows with
iterations x ls_iterations (scenario.md).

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
import logging
import math
import os
import warnings

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_polyflap import _ik
from mjx_polyflap._actions import Actions, finger_position, push_lines, select_actions
from mjx_polyflap._config import Config
from mjx_polyflap._dataset import Dataset, build_dataset
from mjx_polyflap._native import run_native
from mjx_polyflap._records import base_penetration, frames_per_speed, poses_from_qpos
from mjx_polyflap._rollout import batched_rollout
from mjx_polyflap._scene import N_QPOS, N_QVEL, build_model

log = logging.getLogger("mjx_polyflap")
BASE_TOLERANCE = 5e-4  # m, deepest allowed polyflap-in-base contact (the flap/table bound)


def resolve_backend(requested: str, devices=None) -> tuple[str, str]:
    """(backend, reason): ``"auto"`` -> ``"mujoco"`` if every JAX device is a CPU, else
    ``"mjx"``; an explicit backend is kept."""
    if requested != "auto":
        return requested, f"SimConfig.backend={requested!r}"
    devices = list(jax.devices() if devices is None else devices)
    platforms = sorted({d.platform for d in devices})
    if platforms == ["cpu"]:
        return "mujoco", (
            "backend 'auto': JAX has only CPU devices, where native mujoco.rollout is faster "
            "than MJX"
        )
    return "mjx", f"backend 'auto': JAX has accelerator devices ({', '.join(platforms)})"


def _mjx_numerics(dtype: str = "float32"):
    """MJX needs implicit rank/dtype promotion (see module docstring); ``dtype="float64"`` also
    enables 64-bit JAX types inside the context only (``jax.enable_x64``, thread-local: JAX's
    global configuration is not changed)."""
    stack = contextlib.ExitStack()
    stack.enter_context(jax.numpy_rank_promotion("allow"))
    stack.enter_context(jax.numpy_dtype_promotion("standard"))
    if dtype == "float64":
        stack.enter_context(jax.enable_x64(True))
    return stack


@functools.cache
def _compiled_batch(distance: float, n_frames: int, substeps: int):
    """The one jitted unit: ``jit(vmap(rollout))`` for fixed (distance, frames, substeps); XLA
    compiles it once per device it is called on (inputs committed to that device)."""
    return jax.jit(
        functools.partial(batched_rollout, distance=distance, n_frames=n_frames, substeps=substeps)
    )


@functools.cache
def _device_model(scene, device_id: int, dtype: str = "float32"):
    """mjx Model and initial Data of the scene on one device, in ``dtype`` (cached)."""
    from mjx_polyflap._rollout import mjx

    model = build_model(scene)
    device = {d.id: d for d in jax.devices()}[device_id]
    with _mjx_numerics(dtype):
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


def _sharded_call(fn, models, args: list[jax.Array], sharding: NamedSharding, n_active):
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
        active = jax.device_put(n_active, shard.device)
        outs.append(fn(mx, d0, *(sh[j].data for sh in shards), active))
    n = args[0].shape[0]
    return tuple(
        jax.make_array_from_single_device_arrays(
            (n, *outs[0][k].shape[1:]), sharding, [o[k] for o in outs]
        )
        for k in range(len(outs[0]))
    )


def chunk_plan(speeds: np.ndarray, chunk: int) -> list[tuple[int, np.ndarray]]:
    """Chunks of at most ``chunk`` push indices, each of ONE speed: [(speed, indices), ...] in
    speed order, indices ascending (so the plan, hence the result, is deterministic)."""
    plan = []
    for sp in sorted(set(np.asarray(speeds).tolist())):
        ids = np.flatnonzero(speeds == sp)
        plan += [(sp, ids[lo : lo + chunk]) for lo in range(0, len(ids), chunk)]
    return plan


def run_mjx(
    config: Config,
    lines: dict[str, np.ndarray],
    speeds: np.ndarray,
    n_frames: int,
    substeps: int,
    *,
    devices=None,
    progress=None,
) -> dict[str, np.ndarray]:
    """MJX backend: qpos float64 [N, n_frames+1, 10], qvel [N, n_frames+1, 9] (computed in
    ``SimConfig.mjx_dtype``),
    finite bool [N]; push i simulates its speed's frames, later frames repeat its last state."""
    devices = list(jax.devices() if devices is None else devices)
    device_ids = tuple(d.id for d in devices)
    mesh = _mesh(device_ids)
    dtype = config.simulation.mjx_dtype
    models = {i: _device_model(config.scene, i, dtype) for i in device_ids}
    fn = _compiled_batch(config.push.distance, n_frames, substeps)
    fps = frames_per_speed(config.push)
    n = lines["start"].shape[0]
    size, _ = chunk_layout(n, config.simulation.chunk_size, len(devices))
    batch_sharding = NamedSharding(mesh, PartitionSpec("batch"))
    qpos = np.empty((n, n_frames + 1, N_QPOS))
    qvel = np.empty((n, n_frames + 1, N_QVEL))
    finite = np.empty(n, dtype=bool)
    for sp, ids in chunk_plan(speeds, size):
        idx = np.concatenate([ids, np.full(size - len(ids), ids[0])])  # pad with the first push
        with _mjx_numerics(dtype):  # x64 (if asked) must cover device_put, trace and run
            args = [
                jax.device_put(np.asarray(lines[k][idx], np.dtype(dtype)), batch_sharding)
                for k in ("start", "direction", "duration")
            ]  # [size, 3], [size, 3], [size], batch axis sharded over the mesh
            q, v, ok = _sharded_call(fn, models, args, batch_sharding, np.int32(fps[sp]))
        qpos[ids] = np.asarray(q, dtype=np.float64)[: len(ids)]
        qvel[ids] = np.asarray(v, dtype=np.float64)[: len(ids)]
        finite[ids] = np.asarray(ok)[: len(ids)]
        if progress is not None:
            progress(len(ids))
    return {"qpos": qpos, "qvel": qvel, "finite": finite}


def _solve_ik(targets: np.ndarray):
    """Katana IK (``_ik.solve_ik``) on the unique targets: (joints [..., 5], error [...])."""
    flat = targets.reshape(-1, 3)
    uniq, inverse = np.unique(flat, axis=0, return_inverse=True)
    joints, err = _ik.solve_ik(uniq)
    inverse = inverse.reshape(-1)
    return (
        joints[inverse].reshape((*targets.shape[:-1], joints.shape[-1])),
        err[inverse].reshape(targets.shape[:-1]),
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
    # The commanded finger (the line) at the sample times (frame 0 = start): the IK targets.
    t = np.arange(n_frames + 1) * push.sample_period  # [F+1]
    finger_pos = finger_position(
        lines["start"][:, None, :],
        lines["direction"][:, None, :],
        lines["duration"][:, None, None],
        push.distance,
        t[None, :, None],
    )  # [N, F+1, 3]

    keep = np.ones(len(actions), dtype=bool)
    if len(actions):
        joints, ik_error = _solve_ik(finger_pos)
        bad = ik_error.max(axis=1) > _ik.REACH_TOLERANCE
        if bad.any():
            which = [actions[i] for i in np.flatnonzero(bad)]
            warnings.warn(
                f"{len(which)} of {len(actions)} actions are out of the arm's reach (IK error > "
                f"{_ik.REACH_TOLERANCE} m) and are excluded: {which}",
                stacklevel=2,
            )
            excluded += [(a, "unreachable") for a in which]
        keep &= ~bad
    else:
        joints = np.zeros((*finger_pos.shape[:2], 5))
        ik_error = np.zeros(finger_pos.shape[:2])

    backend, why = resolve_backend(config.simulation.backend, devices)
    log.info("simulate: %d pushes on %s (%s)", int(keep.sum()), backend, why)
    idx = np.flatnonzero(keep)
    sim_lines = {k: v[idx] for k, v in lines.items()}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(idx), desc=f"simulate ({backend})", unit="push")
    try:
        cb = bar.update if bar is not None else None
        if len(idx) == 0:
            raw = {
                "qpos": np.zeros((0, n_frames + 1, N_QPOS)),
                "qvel": np.zeros((0, n_frames + 1, N_QVEL)),
                "finite": np.zeros(0, dtype=bool),
            }
        elif backend == "mjx":
            raw = run_mjx(
                config,
                sim_lines,
                actions.speed[idx],
                n_frames,
                substeps,
                devices=devices,
                progress=cb,
            )
        else:
            raw = run_native(
                build_model(scene),
                sim_lines,
                push.distance,
                np.asarray(fps)[actions.speed[idx]],
                substeps,
                n_threads=config.simulation.n_threads or os.cpu_count(),
                chunk=config.simulation.chunk_size,
                progress=cb,
            )
    finally:
        if bar is not None:
            bar.close()

    ok = raw["finite"] & np.isfinite(raw["qpos"]).all(axis=(1, 2))
    ok &= np.isfinite(raw["qvel"]).all(axis=(1, 2))
    if not ok.all():
        which = [actions[i] for i in idx[~ok]]
        warnings.warn(
            f"{len(which)} pushes went non-finite and are flagged as failed: {which}", stacklevel=2
        )
        excluded += [(a, "non-finite") for a in which]
    if config.scene.arm_base and ok.any():
        # The base collider stops a polyflap slid against it, but the welded finger can jam one
        # between itself and the base and squeeze it in (measured: up to 3 mm with MuJoCo's
        # default contact impedance). Such pushes are excluded, named, never recorded.
        poses = poses_from_qpos(raw["qpos"][..., :7])
        pressed = ok & (base_penetration(poses, scene).max(axis=1) > BASE_TOLERANCE)
        if pressed.any():
            which = [actions[i] for i in idx[pressed]]
            warnings.warn(
                f"{len(which)} pushes pressed the polyflap more than {BASE_TOLERANCE * 1e3:g} mm "
                f"into the arm's base (jammed by the finger) and are excluded: {which}",
                stacklevel=2,
            )
            excluded += [(a, "arm base") for a in which]
            ok &= ~pressed
    good = idx[ok]
    return build_dataset(
        config=config,
        actions=actions[good],
        lines={k: v[good] for k, v in lines.items()},
        qpos=raw["qpos"][ok],
        qvel=raw["qvel"][ok],
        joints=joints[good],
        ik_error=ik_error[good],
        excluded=excluded,
        backend=backend,
    )
