"""``simulate``: every selected push as one batched simulation, MJX or native ``mujoco.rollout``.

Backend: ``SimConfig.backend="auto"`` (default) runs native ``mujoco.rollout`` (C MuJoCo, float64,
multi-threaded) when JAX has only CPU devices, where it is several times faster than MJX
(``benchmarks/bench_sim.py``), and MJX when an accelerator is present; the choice and its reason
are logged (logger ``mjx_polyflap``) and stored in the dataset's metadata (``"backend"``).

The batched MJX simulation is fixed-shape local batches of ONE compiled program per device:
pushes are grouped by speed, each group cut into local batches of ``batch_size`` pushes (at most
``SimConfig.chunk_size``; the last batch of a group padded with copies of its first push), and
the batches are dealt to ``jax.devices()`` in turn (``_sharded_call``, ``_executable``). Every
batch simulates exactly its speed's frames (``n_active``, a runtime argument: one compile serves
all speeds). Results are bit-identical for 1 and 2 devices because the batches are cut before
they are dealt.

Solver settings (``SceneConfig.solver_iterations`` / ``ls_iterations``, used by both backends)
and MJX precision (``SimConfig.mjx_dtype``) are the ones under which MJX agrees best with native
MuJoCo on outcomes, per-step labels and label sequences; the measurements:
docs/design/mjx-solver.md.

MJX internals rely on implicit rank and dtype promotion, which the strict test settings reject,
so the MJX calls are wrapped in ``jax.numpy_rank_promotion("allow")`` +
``jax.numpy_dtype_promotion("standard")`` here (and only here).

Arm kinematics: the finger's recorded frames are known before the physics runs (the line), so
batched IK (``_ik.solve_ik``) runs first; actions whose path exceeds ``REACH_TOLERANCE`` at any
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

from mjx_polyflap import _ik
from mjx_polyflap._actions import (
    Actions,
    finger_position,
    push_lines,
    sample_order,
    select_actions,
)
from mjx_polyflap._config import ScenarioConfig
from mjx_polyflap._dataset import Dataset, build_dataset
from mjx_polyflap._labels import base_penetration, frames_per_speed, poses_from_qpos
from mjx_polyflap._native import run_native
from mjx_polyflap._rollout import batched_rollout
from mjx_polyflap._scene import N_QPOS, N_QVEL, build_model

log = logging.getLogger("mjx_polyflap")
LINE_KEYS = ("start", "direction", "duration")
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
    """The one jitted unit: ``jit(vmap(rollout))`` for fixed (distance, frames, substeps); it is
    lowered and compiled once per local batch shape (``_executable``), not called directly."""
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


# (scene, dtype, distance, n_frames, substeps, batch) -> {device id: jax.stages.Compiled}: one
# XLA compile per (shape, device).
_EXECUTABLES: dict[tuple, dict[int, jax.stages.Compiled]] = {}


def _executable(scene, dtype: str, distance, n_frames, substeps, batch: int, device):
    """The compiled batched rollout for a local batch of ``batch`` pushes on ``device``: lowered
    and compiled once per (shape, device) with JAX's public AOT API and kept, so every chunk of a
    run reuses it. Each device compiles its own copy: loading one binary onto other devices
    needs JAX internals (``jax._src``, a custom unpickler around ``serialize_executable``), and a
    cache-loaded XLA CPU executable re-serialised that way failed at run time (measured), which is
    too fragile for a library; the persistent compilation cache serves every device in later
    processes. Call inside ``_mjx_numerics(dtype)``."""
    key = (scene, dtype, distance, n_frames, substeps, batch)
    exes = _EXECUTABLES.setdefault(key, {})
    if device.id in exes:
        return exes[device.id]
    mx, d0 = _device_model(scene, device.id, dtype)
    where = jax.sharding.SingleDeviceSharding(device)
    spec = [
        jax.ShapeDtypeStruct((batch, 3), np.dtype(dtype), sharding=where),  # start
        jax.ShapeDtypeStruct((batch, 3), np.dtype(dtype), sharding=where),  # direction
        jax.ShapeDtypeStruct((batch,), np.dtype(dtype), sharding=where),  # duration
        jax.ShapeDtypeStruct((), np.int32, sharding=where),  # n_active
    ]
    exe = _compiled_batch(distance, n_frames, substeps).lower(mx, d0, *spec).compile()
    exes[device.id] = exe
    return exe


def batch_size(counts, chunk_size: int) -> int:
    """Pushes per local batch: the smallest size that needs no more batches than ``chunk_size``
    does for groups of ``counts`` pushes (one group per speed), so padding is minimal at the
    fewest batches (128 pushes in groups 42/33/53, chunk_size 32: 27, 162 simulated pushes
    instead of 192). Depends on the pushes only, never on the device count."""
    counts = [int(c) for c in counts if c > 0]
    n_batches = sum(math.ceil(c / chunk_size) for c in counts)
    return next(
        b for b in range(1, chunk_size + 1) if sum(math.ceil(c / b) for c in counts) <= n_batches
    )


def chunk_plan(speeds: np.ndarray, chunk: int) -> list[tuple[int, np.ndarray]]:
    """Chunks of at most ``chunk`` push indices, each of ONE speed: [(speed, indices), ...] in
    speed order, indices ascending (so the plan, hence the result, is deterministic)."""
    plan = []
    for sp in sorted(set(np.asarray(speeds).tolist())):
        ids = np.flatnonzero(speeds == sp)
        plan += [(sp, ids[lo : lo + chunk]) for lo in range(0, len(ids), chunk)]
    return plan


def _sharded_call(exes, models, batches, devices):
    """Run one local batch per device: ``batches`` [(n_active, start, direction, duration)] numpy
    arrays, batch j on ``devices[j]`` with that device's executable (dispatch is asynchronous,
    so the devices run in parallel); returns the outputs as numpy, in order.

    Every device executes the SAME single-device binary on a local batch of the same size, and
    the batches are cut before they are dealt to devices, so the results are bit-identical for
    any device count (a sharded global batch compiles an SPMD program whose fusion order differs:
    docs/design/mjx-solver.md, "Per-device programs").
    """
    outs = []
    for (n_active, *arrays), device in zip(batches, devices, strict=False):
        args = [jax.device_put(a, device) for a in (*arrays, np.int32(n_active))]
        outs.append(exes[device.id](*models[device.id], *args))
    return [tuple(np.asarray(x) for x in out) for out in outs]


def run_mjx(
    config: ScenarioConfig,
    lines: dict[str, np.ndarray],
    speeds: np.ndarray,
    n_frames: int,
    substeps: int,
    *,
    devices=None,
    progress=None,
    batch: int | None = None,
) -> dict[str, np.ndarray]:
    """MJX backend: qpos float64 [N, n_frames+1, 10], qvel [N, n_frames+1, 9] (computed in
    ``SimConfig.mjx_dtype``), finite bool [N]; push i simulates its speed's frames, later frames
    repeat its last state. Local batches (one speed each, ``batch_size`` pushes, the last of a
    speed padded with copies of its first push) are dealt to the devices in turn; ``batch``
    overrides the size (a sample's top-up rounds reuse the first round's compile)."""
    devices = list(jax.devices() if devices is None else devices)
    dtype = config.simulation.mjx_dtype
    fps = frames_per_speed(config.push)
    n = lines["start"].shape[0]
    speeds = np.asarray(speeds)
    size = batch or batch_size(np.bincount(speeds, minlength=3), config.simulation.chunk_size)
    plan = chunk_plan(speeds, size)
    qpos = np.empty((n, n_frames + 1, N_QPOS))
    qvel = np.empty((n, n_frames + 1, N_QVEL))
    finite = np.empty(n, dtype=bool)
    used = devices[: len(plan)]
    with _mjx_numerics(dtype):  # x64 (if asked) must cover device_put, lowering and run
        models = {d.id: _device_model(config.scene, d.id, dtype) for d in used}
        exes = {
            d.id: _executable(
                config.scene, dtype, config.push.distance, n_frames, substeps, size, d
            )
            for d in used
        }
        for lo in range(0, len(plan), len(devices)):
            round_ = plan[lo : lo + len(devices)]
            batches = []
            for sp, ids in round_:
                idx = np.concatenate([ids, np.full(size - len(ids), ids[0])])  # pad: first push
                batches.append(
                    (fps[sp], *(np.asarray(lines[k][idx], np.dtype(dtype)) for k in LINE_KEYS))
                )  # n_active, start [size, 3], direction [size, 3], duration [size]
            for (_, ids), (q, v, ok) in zip(
                round_, _sharded_call(exes, models, batches, devices), strict=True
            ):
                qpos[ids] = q.astype(np.float64)[: len(ids)]
                qvel[ids] = v.astype(np.float64)[: len(ids)]
                finite[ids] = ok[: len(ids)]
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


def _simulate_round(config, actions, n_frames, batch, devices, bar):
    """IK, physics and exclusions of ``actions`` (every array over F = ``n_frames`` + 1 frames):
    a dict of the kept pushes' ``keep`` (bool [N] over ``actions``), ``lines``, ``qpos``,
    ``qvel``, ``joints``, ``ik_error``, and ``excluded`` [(action, reason)] in exclusion order.
    ``bar``: the progress bar (or None); the actions out of reach leave its total."""
    progress = bar.update if bar is not None else None
    scene, push = config.scene, config.push
    substeps = round(push.sample_period / scene.timestep)
    fps = frames_per_speed(push)
    excluded: list[tuple[tuple[int, int, int], str]] = []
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
        excluded += [(actions[i], "unreachable") for i in np.flatnonzero(bad)]
        keep &= ~bad
        if bar is not None and bad.any():
            bar.total -= int(bad.sum())
            bar.refresh()
    else:
        joints = np.zeros((*finger_pos.shape[:2], 5))
        ik_error = np.zeros(finger_pos.shape[:2])

    backend, why = resolve_backend(config.simulation.backend, devices)
    log.info("simulate: %d pushes on %s (%s)", int(keep.sum()), backend, why)
    idx = np.flatnonzero(keep)
    sim_lines = {k: v[idx] for k, v in lines.items()}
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
            progress=progress,
            batch=batch,
        )
    else:
        raw = run_native(
            build_model(scene),
            sim_lines,
            push.distance,
            np.asarray(fps)[actions.speed[idx]],
            substeps,
            n_threads=config.simulation.n_threads or os.cpu_count(),
            progress=progress,
        )

    ok = raw["finite"] & np.isfinite(raw["qpos"]).all(axis=(1, 2))
    ok &= np.isfinite(raw["qvel"]).all(axis=(1, 2))
    excluded += [(actions[i], "non-finite") for i in idx[~ok]]
    if config.scene.arm_base and ok.any():
        # The base collider stops a polyflap slid against it, but the welded finger can jam one
        # between itself and the base and squeeze it in (measured: up to 3 mm with MuJoCo's
        # default contact impedance). Such pushes are excluded, named, never recorded.
        poses = poses_from_qpos(raw["qpos"][..., :7])
        pressed = ok & (base_penetration(poses, scene).max(axis=1) > BASE_TOLERANCE)
        excluded += [(actions[i], "arm base") for i in idx[pressed]]
        ok &= ~pressed
    keep[idx[~ok]] = False
    good = idx[ok]
    return {
        "backend": backend,
        "keep": keep,
        "lines": {k: v[good] for k, v in lines.items()},
        "qpos": raw["qpos"][ok],
        "qvel": raw["qvel"][ok],
        "joints": joints[good],
        "ik_error": ik_error[good],
        "excluded": excluded,
    }


# {pushes} / {are}: "push" / "is" for one excluded action, "pushes" / "are" for several.
_EXCLUSION_WARNINGS = {
    "unreachable": "{k} of {n} {actions} {are} out of the arm's reach (IK error > {tol} m) and "
    "{are} excluded: {which}",
    "non-finite": "{k} {pushes} went non-finite and {are} flagged as failed: {which}",
    "arm base": "{k} {pushes} pressed the polyflap more than {base:g} mm into the arm's base "
    "(jammed by the finger) and {are} excluded: {which}",
}


def _warn_excluded(excluded, n_drawn: int, replaced: str) -> None:
    """One warning per exclusion reason, naming every excluded action once (a sample's top-up
    rounds add to the same lists instead of warning again)."""
    for reason, template in _EXCLUSION_WARNINGS.items():
        which = [a for a, r in excluded if r == reason]
        if which:
            one = len(which) == 1
            msg = template.format(
                k=len(which),
                n=n_drawn,
                actions="action" if n_drawn == 1 else "actions",
                pushes="push" if one else "pushes",
                are="is" if one else "are",
                tol=_ik.REACH_TOLERANCE,
                base=BASE_TOLERANCE * 1e3,
                which=which,
            )
            warnings.warn(msg + replaced, stacklevel=3)


def _pad_frames(a: np.ndarray, frames: int) -> np.ndarray:
    """``a`` [N, F, ...] cut or edge-padded (last state repeated) to ``frames`` frames."""
    if a.shape[1] >= frames:
        return a[:, :frames]
    return np.concatenate([a, np.repeat(a[:, -1:], frames - a.shape[1], axis=1)], axis=1)


def simulate(
    config: ScenarioConfig, actions: Actions | None = None, *, progress: bool = True, devices=None
) -> Dataset:
    """Simulate every push of ``actions`` (default ``select_actions(config.actions)``) and record
    the dataset of the seed paper's push experiment (poses f_t, p_t, tilt θ, motor features,
    input symbols x_t, output labels y_t, outcome class).

    ``actions=None`` with ``ActionConfig.mode="sample"`` samples from the ADMISSIBLE actions:
    the grid is drawn in the seeded order of ``sample_order`` and its first ``n`` actions that
    are reachable, finite and not jammed against the arm's base are recorded (an excluded draw
    is replaced by the next one, so the dataset holds exactly ``n`` pushes unless the grid runs
    out; the first ``n`` draws are ``select_actions``' sample). Excluded actions are named in one
    warning per reason and listed in ``Dataset.excluded``.

    ``devices``: MJX devices to deal the batches to (default all ``jax.devices()``).
    ``progress``: tqdm bar over the pushes simulated, updated per batch (an action out of reach
    leaves its total); a top-up round that replaces excluded draws has a bar of its own.
    """
    if not isinstance(config, ScenarioConfig):
        raise ValueError(
            f"config must be an mjx_polyflap.ScenarioConfig, got {type(config).__name__}"
        )
    sample = actions is None and config.actions.mode == "sample"
    drawn = []  # grid indices of each round's actions (mode "sample")
    if sample:
        grid, order = sample_order(config.actions)
        want = config.actions.n
        drawn.append(np.sort(order[:want]))  # grid order, exactly select_actions' sample
        actions = grid[drawn[0]]
    actions = select_actions(config.actions) if actions is None else actions
    if not isinstance(actions, Actions):
        raise ValueError(f"actions must be mjx_polyflap.Actions, got {type(actions).__name__}")
    fps = frames_per_speed(config.push)
    n_frames = max((fps[s] for s in set(actions.speed.tolist())), default=1)
    # One MJX batch size for every round of a sample, so top-up rounds reuse the first compile.
    batch = batch_size(np.bincount(actions.speed, minlength=3), config.simulation.chunk_size)

    def new_bar(total: int, desc: str):
        if not progress:
            return None
        from tqdm.auto import tqdm  # lazy: only with a bar

        return tqdm(total=total, desc=desc, unit="push")

    bar = new_bar(len(actions), "simulate")
    parts = []
    try:
        parts.append(_simulate_round(config, actions, n_frames, batch, devices, bar))
        if sample:
            taken = want
            while (got := sum(int(p["keep"].sum()) for p in parts)) < want and taken < len(order):
                more = order[taken : taken + want - got]  # the next draws replace the excluded
                taken += len(more)
                drawn.append(more)
                if bar is not None:  # a bar of its own: the first one ends at its total
                    bar.close()
                    bar = new_bar(len(more), "simulate (replacing excluded)")
                extra = grid[more]
                nf = max(n_frames, *(fps[s] for s in set(extra.speed.tolist())))
                parts.append(_simulate_round(config, extra, nf, batch, devices, bar))
    finally:
        if bar is not None:
            bar.close()

    excluded = [e for p in parts for e in p["excluded"]]
    n_drawn = len(actions) + sum(len(d) for d in drawn[1:])  # every action simulated or tried
    replaced = ""
    if sample and excluded:
        replaced = (
            f" (mode 'sample': replaced by the next actions of the seeded draw, so the dataset "
            f"holds {sum(int(p['keep'].sum()) for p in parts)} of the n={want} pushes asked for)"
        )
    _warn_excluded(excluded, n_drawn, replaced)
    kept = _concat_rounds(parts, drawn, actions, grid if sample else None, fps, n_frames)
    return build_dataset(config=config, excluded=excluded, backend=parts[0]["backend"], **kept)


def _concat_rounds(parts, drawn, actions, grid, fps, n_frames):
    """The kept pushes of every round as one record set (``build_dataset`` keywords): for a
    sample in grid order (rounds concatenated, then sorted by grid index) over the longest kept
    speed's frames, else in ``actions`` order over ``n_frames`` (as before samples had rounds)."""
    if grid is None:
        acts = actions[np.flatnonzero(parts[0]["keep"])]
        order = np.arange(len(acts))
    else:
        codes = np.concatenate([d[p["keep"]] for d, p in zip(drawn, parts, strict=True)])
        order = np.argsort(codes, kind="stable")
        acts = grid[codes[order]]
    frames = n_frames
    if grid is not None:
        frames = max((fps[s] for s in set(acts.speed.tolist())), default=n_frames)
    cat = {}
    for k in ("qpos", "qvel", "joints", "ik_error"):
        cat[k] = np.concatenate([_pad_frames(p[k], frames + 1) for p in parts])[order]
    cat["lines"] = {
        k: np.concatenate([p["lines"][k] for p in parts])[order] for k in parts[0]["lines"]
    }
    return {"actions": acts, **cat}
