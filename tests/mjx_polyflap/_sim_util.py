"""Shared helpers of the sim tests: small fixed configs and cached simulations (so each compiled
function and each native grid is computed once per test run)."""

from __future__ import annotations

import functools
import warnings

import numpy as np

import mjx_polyflap as mp

# A short protocol (fast pushes, brief settling) for the JAX-contract tests: 8 recorded frames
# of 0.1 s at the fastest speed. Real physics, just shorter.
SHORT_PUSH = mp.PushConfig(durations=(0.8, 0.7, 0.6), settle=0.2)
SHORT_ACTIONS = mp.Actions.from_list([(4, 2, 90), (13, 2, 80), (7, 2, 100), (1, 2, 90)])
CHUNK = 2  # pushes per device: one compiled executable per mesh for the short-protocol tests


def short_config(backend: str = "mjx") -> mp.ScenarioConfig:
    """The short protocol; ``backend`` explicit (the default config's "auto" is native on CPU).
    MJX in float32 here: these are the JAX-contract tests of the rollout (its float64 default
    is exercised by the agreement tests), and float32 compiles and runs faster."""
    return mp.ScenarioConfig(
        push=SHORT_PUSH,
        actions=mp.ActionConfig(mode="list", actions=tuple(SHORT_ACTIONS.to_list())),
        simulation=mp.SimConfig(backend=backend, chunk_size=CHUNK, mjx_dtype="float32"),
    )


_COMPILED: list[str] = []  # names of the functions XLA compiled while _RECORDING[0]
_RECORDING = [False]


def _on_event(name: str, _secs: float, **kw) -> None:
    if _RECORDING[0] and name == "/jax/core/compile/backend_compile_duration":
        _COMPILED.append(str(kw.get("fun_name", "")))


@functools.cache
def _short_mjx_two_devices() -> mp.Dataset:
    import jax

    jax.monitoring.register_event_duration_secs_listener(_on_event)
    _RECORDING[0] = True
    try:
        return mp.simulate(short_config(), progress=False, devices=jax.devices()[:2])
    finally:
        _RECORDING[0] = False


def short_mjx_compiles() -> list[str]:
    """Names of the functions XLA compiled while ``short_mjx(2)`` ran, first of the MJX short
    runs (``short_mjx(1)`` runs after it)."""
    _short_mjx_two_devices()
    return list(_COMPILED)


@functools.cache
def short_mjx(n_devices: int) -> mp.Dataset:
    """The short protocol on MJX over the first ``n_devices`` devices (2 simulated first)."""
    import jax

    two = _short_mjx_two_devices()
    if n_devices == 2:
        return two
    return mp.simulate(short_config(), progress=False, devices=jax.devices()[:n_devices])


@functools.cache
def short_native() -> mp.Dataset:
    return mp.simulate(short_config("mujoco"), progress=False)


def grid_config(
    fold: float = 90.0, step: int = 10, backend: str = "mujoco", positions=tuple(range(18))
) -> mp.ScenarioConfig:
    """``positions`` (default all 18) x 3 speeds x angles 60..120 every ``step`` deg, full
    protocol."""
    return mp.ScenarioConfig(
        scene=mp.SceneConfig(fold_angle_deg=fold),
        actions=mp.ActionConfig(positions=positions, angles=tuple(range(60, 121, step))),
        simulation=mp.SimConfig(backend=backend, chunk_size=64, n_threads=2),
    )


@functools.cache
def native_grid(fold: float = 90.0, step: int = 10, positions=tuple(range(18))) -> mp.Dataset:
    """The native grid; the one expected warning (pushes jammed against the arm's base, excluded
    and named) is let through, any other is raised."""
    return _quiet_simulate(grid_config(fold, step, positions=positions))


def agreement_actions() -> mp.Actions:
    """A seeded 128-push sample of the full grid (two 64-push MJX chunks on 2 devices)."""
    return mp.select_actions(mp.ActionConfig(mode="sample", n=128, seed=7))


def _quiet_simulate(config: mp.ScenarioConfig) -> mp.Dataset:
    """simulate, letting through only the expected warning (pushes jammed against the arm's
    base: excluded and named); any other warning is raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = mp.simulate(config, progress=False)
    for w in caught:
        if "into the arm's base" not in str(w.message):
            raise w.message
    return ds


def subset(ds: mp.Dataset, idx: np.ndarray) -> mp.Dataset:
    """The pushes ``idx`` of ``ds`` (every per-push array indexed)."""
    import dataclasses

    per_push = {
        f.name: getattr(ds, f.name)[idx]
        for f in dataclasses.fields(ds)
        if isinstance(getattr(ds, f.name), np.ndarray) and not f.name.startswith("excluded")
    }
    return dataclasses.replace(ds, actions=ds.actions[idx], **per_push)


@functools.cache
def agreement_pair() -> tuple[mp.Dataset, mp.Dataset]:
    """MJX (default float64) and native on the 128-push sample, restricted to the pushes both
    recorded (a push one engine jams against the arm's base is excluded there)."""
    acts = agreement_actions()
    base = dict(
        actions=mp.ActionConfig(mode="list", actions=tuple(acts.to_list())),
    )
    mjx = _quiet_simulate(
        mp.ScenarioConfig(**base, simulation=mp.SimConfig(backend="mjx", chunk_size=32))
    )
    native = _quiet_simulate(
        mp.ScenarioConfig(**base, simulation=mp.SimConfig(backend="mujoco", n_threads=2))
    )
    both = set(mjx.actions.to_list()) & set(native.actions.to_list())
    assert len(both) >= len(acts) - 8, (mjx.excluded, native.excluded)
    keep = [np.array([a in both for a in ds.actions.to_list()]) for ds in (mjx, native)]
    return subset(mjx, np.flatnonzero(keep[0])), subset(native, np.flatnonzero(keep[1]))


def position_code(front: bool, height: int, side: int) -> int:
    return side + 3 * height + 9 * (0 if front else 1)


def outcome_counts(ds: mp.Dataset, mask: np.ndarray) -> np.ndarray:
    return np.bincount(ds.outcome[mask], minlength=len(mp.OUTCOMES))


def _box_points(ds: mp.Dataset) -> np.ndarray:
    """World points on both flap boxes (corners and a 5 x 5 grid of each mid-plane) for every
    frame: float [N, F, P, 3]."""
    from mjx_polyflap import _labels, _scene

    g = _scene.flap_geometry(ds.config.scene)
    pts = []
    for c, h, rot in (
        (g["lying_pos"], g["lying_half"], np.eye(3)),
        (g["stand_pos"], g["stand_half"], _scene.rot_x(float(g["stand_beta"]))),
    ):
        u = np.linspace(-1, 1, 5)
        corners = [[a, b, e] for a in (-1, 1) for b in (-1, 1) for e in (-1, 1)]
        thin = int(np.argmin(h))
        grid = [[a, b, 0.0] for a in u for b in u]
        grid = [np.insert(np.delete(p, 2), thin, 0.0) for p in grid]
        local = c + (np.array(corners + [list(p) for p in grid]) * h) @ rot.T  # [P, 3]
        pts.append(local)
    local = np.concatenate(pts)  # [P, 3], polyflap body frame
    r = _labels.rpy_to_matrix(ds.poses[..., 3:6])  # [N, F, 3, 3]
    return ds.poses[..., None, :3] + np.einsum("nfij,pj->nfpi", r, local)


def flap_table_penetration(ds: mp.Dataset) -> np.ndarray:
    """Depth (m, >= 0) of the polyflap's lowest box corner below the table, [N, F]."""
    return np.maximum(-_box_points(ds)[..., 2].min(axis=-1), 0.0)


def ball_flap_penetration(ds: mp.Dataset) -> np.ndarray:
    """Depth (m, >= 0) of the finger ball inside either flap box, [N, F] (exact sphere-box
    signed distance in each box's frame)."""
    from mjx_polyflap import _labels, _scene

    g = _scene.flap_geometry(ds.config.scene)
    r_body = _labels.rpy_to_matrix(ds.poses[..., 3:6])  # [N, F, 3, 3]
    ball = ds.finger[..., :3]
    depth = np.zeros(ball.shape[:2])
    for c, h, rot in (
        (g["lying_pos"], g["lying_half"], np.eye(3)),
        (g["stand_pos"], g["stand_half"], _scene.rot_x(float(g["stand_beta"]))),
    ):
        rel = np.einsum("nfji,nfj->nfi", r_body, ball - ds.poses[..., :3]) - c  # body frame
        p = np.abs(rel @ rot) - h  # box frame, |p| - half
        outside = np.linalg.norm(np.maximum(p, 0.0), axis=-1)
        inside = np.minimum(p.max(axis=-1), 0.0)
        depth = np.maximum(depth, ds.config.scene.finger_radius - (outside + inside))
    return np.maximum(depth, 0.0)


def tracking_error(ds: mp.Dataset) -> np.ndarray:
    """|simulated ball centre - commanded line point| at every recorded frame (m), [N, F]."""
    from mjx_polyflap._actions import finger_position

    lines = mp.push_lines(ds.config.scene, ds.config.push, ds.actions)
    t = np.arange(ds.finger.shape[1]) * ds.config.push.sample_period
    target = finger_position(
        lines["start"][:, None],
        lines["direction"][:, None],
        lines["duration"][:, None, None],
        ds.config.push.distance,
        t[None, :, None],
    )
    return np.linalg.norm(ds.finger[..., :3] - target, axis=-1)


def depth_inside_base(ds: mp.Dataset) -> np.ndarray:
    """How deep (m, >= 0) any point of the polyflap is inside the arm's base capsule, [N, F]."""
    from mjx_polyflap import _scene

    pts = _box_points(ds)
    a, b = np.array(_scene.BASE_FROM_TO[:3]), np.array(_scene.BASE_FROM_TO[3:])
    s = np.clip(((pts - a) @ (b - a)) / ((b - a) @ (b - a)), 0.0, 1.0)
    dist = np.linalg.norm(pts - (a + s[..., None] * (b - a)), axis=-1)
    return np.maximum(_scene.BASE_RADIUS - dist, 0.0).max(axis=-1)
