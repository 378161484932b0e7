"""Shared helpers of the sim tests: small fixed configs and cached simulations (so each compiled
function and each native grid is computed once per test session)."""

from __future__ import annotations

import functools

import numpy as np

import mjx_polyflap as mp

# A short protocol (fast pushes, brief settling) for the JAX-contract tests: 8 recorded frames
# of 0.1 s at the fastest speed. Real physics, just shorter.
SHORT_PUSH = mp.PushConfig(durations=(0.8, 0.7, 0.6), settle=0.2)
SHORT_ACTIONS = mp.Actions.from_list([(4, 2, 90), (13, 2, 80), (7, 2, 100), (1, 2, 90)])
CHUNK = 2  # pushes per device: one compiled executable per mesh for the short-protocol tests


def short_config(backend: str = "mjx") -> mp.Config:
    return mp.Config(
        push=SHORT_PUSH,
        actions=mp.ActionConfig(mode="list", actions=tuple(SHORT_ACTIONS.to_list())),
        simulation=mp.SimConfig(backend=backend, chunk_size=CHUNK),
    )


@functools.cache
def short_mjx(n_devices: int) -> mp.Dataset:
    import jax

    return mp.simulate(short_config(), progress=False, devices=jax.devices()[:n_devices])


@functools.cache
def short_native() -> mp.Dataset:
    return mp.simulate(short_config("mujoco"), progress=False)


def grid_config(fold: float = 90.0, step: int = 10, backend: str = "mujoco") -> mp.Config:
    """18 positions x 3 speeds x angles 60..120 every ``step`` deg, full protocol."""
    return mp.Config(
        scene=mp.SceneConfig(fold_angle_deg=fold),
        actions=mp.ActionConfig(angles=tuple(range(60, 121, step))),
        simulation=mp.SimConfig(backend=backend, chunk_size=64, n_threads=2),
    )


@functools.cache
def native_grid(fold: float = 90.0, step: int = 10) -> mp.Dataset:
    return mp.simulate(grid_config(fold, step), progress=False)


def agreement_actions() -> mp.Actions:
    """A seeded 128-push sample of the full grid (two 64-push MJX chunks on 2 devices)."""
    return mp.select_actions(mp.ActionConfig(mode="sample", n=128, seed=7))


@functools.cache
def agreement_pair() -> tuple[mp.Dataset, mp.Dataset]:
    acts = agreement_actions()
    base = dict(
        actions=mp.ActionConfig(mode="list", actions=tuple(acts.to_list())),
    )
    mjx = mp.simulate(mp.Config(**base, simulation=mp.SimConfig(chunk_size=32)), progress=False)
    native = mp.simulate(
        mp.Config(**base, simulation=mp.SimConfig(backend="mujoco", n_threads=2)), progress=False
    )
    return mjx, native


def position_code(front: bool, height: int, side: int) -> int:
    return side + 3 * height + 9 * (0 if front else 1)


def outcome_counts(ds: mp.Dataset, mask: np.ndarray) -> np.ndarray:
    return np.bincount(ds.outcome[mask], minlength=len(mp.OUTCOMES))
