"""Push actions ``(start_position, speed, angle)`` and the finger line they command.

Start positions 0..17: ``pos = side + 3 * height + 9 * (0 if front else 1)`` with side 0/1/2 =
left/middle/right (-side_offset / 0 / +side_offset along the fold line, body x), height 0/1/2 =
low/centre/top (``PushConfig.heights``), and front = the lying-flap side of the standing flap.

The finger starts ``start_offset`` away from the standing flap's mid-plane at its own height, along
the flap's horizontal normal (front: towards -y of the body frame, over the lying flap; back:
towards +y). The push direction Θ is measured in the horizontal plane from the line joining the
start point to the centre of the standing flap (the paper: "in the direction to the center of the
standing polyflap side"): Θ = 90° points straight at that centre, also from the side starts, and
other angles rotate it about the vertical by ``Θ - 90°`` (counter-clockwise positive); why not
the flap normal: docs/scenario.md ("Actions"). The ball's
target moves ``distance`` along that line at constant speed in ``durations[speed]`` s (speed
``distance / duration`` m/s), then stays at rest.

Front pushes at centre/top height tilt the polyflap about its fold line (it falls over onto the
standing flap's face); pushes from behind drive the standing flap towards the lying flap, which
needs more torque than friction allows, so the polyflap slides (docs/scenario.md).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from mjx_polyflap._config import (
    ANGLE_MAX,
    ANGLE_MIN,
    N_POSITIONS,
    N_SPEEDS,
    ActionConfig,
    PushConfig,
    SceneConfig,
    check_action_values,
)


@dataclasses.dataclass(frozen=True, eq=False)
class Actions:
    """A batch of N push actions (numpy int64 arrays of shape ``[N]``)."""

    start_position: np.ndarray  # int [N], 0..17
    speed: np.ndarray  # int [N], 0..2
    angle: np.ndarray  # int [N], deg, 60..120

    def __post_init__(self):
        arrs = []
        for name, lo, hi in (
            ("start_position", 0, N_POSITIONS - 1),
            ("speed", 0, N_SPEEDS - 1),
            ("angle", ANGLE_MIN, ANGLE_MAX),
        ):
            a = np.asarray(getattr(self, name))
            if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
                raise ValueError(
                    f"Actions.{name} must be a 1-D integer array, got {a.dtype}{a.shape}"
                )
            a = a.astype(np.int64)
            bad = a[(a < lo) | (a > hi)]
            if bad.size:
                raise ValueError(
                    f"Actions.{name} value {int(bad[0])} is out of range; allowed [{lo}, {hi}]"
                )
            a.setflags(write=False)
            object.__setattr__(self, name, a)
            arrs.append(a)
        if len({a.shape for a in arrs}) != 1:
            raise ValueError(f"Actions arrays differ in length: {[a.shape for a in arrs]}")

    @classmethod
    def from_list(cls, actions) -> Actions:
        """From ``[(pos, speed, angle), ...]``; each value checked against its range."""
        actions = [tuple(a) for a in actions]
        for a in actions:
            if len(a) != 3:
                raise ValueError(f"action {a!r} must be (start_position, speed, angle)")
            check_action_values(*a)
        arr = np.array(actions, dtype=np.int64).reshape(-1, 3)
        return cls(arr[:, 0], arr[:, 1], arr[:, 2])

    def to_list(self) -> list[tuple[int, int, int]]:
        return [self[i] for i in range(len(self))]

    def __len__(self) -> int:
        return int(self.start_position.shape[0])

    def __getitem__(self, i):
        if isinstance(i, (int, np.integer)):
            return (int(self.start_position[i]), int(self.speed[i]), int(self.angle[i]))
        return Actions(self.start_position[i], self.speed[i], self.angle[i])

    def __eq__(self, other) -> bool:
        return isinstance(other, Actions) and all(
            np.array_equal(getattr(self, f), getattr(other, f))
            for f in ("start_position", "speed", "angle")
        )

    def __repr__(self) -> str:
        return f"Actions(n={len(self)})"


def select_actions(config: ActionConfig) -> Actions:
    """The grid / sub-grid (product of ``positions x speeds x angles`` in that nesting order), the
    explicit ``actions`` list, or ``n`` distinct grid actions drawn with ``seed`` (the first ``n``
    of ``sample_order``, sorted by grid order, so the same seed gives the same dataset)."""
    if config.mode == "list":
        return Actions.from_list(config.actions)
    if config.mode == "sample":
        grid, order = sample_order(config)
        return grid[np.sort(order[: config.n])]
    return Actions.from_list(itertools.product(config.positions, config.speeds, config.angles))


def sample_order(config: ActionConfig) -> tuple[Actions, np.ndarray]:
    """(grid, order): the (sub-)grid of ``config`` and a seeded order of all its indices, int
    [len(grid)], for mode "sample": first the ``n`` indices that ``choice(len(grid), n,
    replace=False)`` draws with ``seed`` (the sample as before), then the rest in a seeded random
    order (the same generator, continued). A uniformly random ordering of the grid, so the first
    ``n`` admissible actions of it, which ``simulate`` records, are a uniform sample of the
    admissible actions."""
    grid = Actions.from_list(itertools.product(config.positions, config.speeds, config.angles))
    rng = np.random.default_rng(config.seed)
    first = rng.choice(len(grid), size=config.n, replace=False)
    rest = np.setdiff1d(np.arange(len(grid)), first)
    return grid, np.concatenate([first, rest[rng.permutation(len(rest))]])


def decode_position(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``pos -> (side 0..2, height 0..2, back 0/1)``."""
    pos = np.asarray(pos)
    return pos % 3, (pos // 3) % 3, pos // 9


def flap_centre_offset(scene: SceneConfig) -> float:
    """Body-frame y of the standing flap's centre (m): ``-cos(fold) * flap_size / 2``."""
    return -math.cos(math.radians(scene.fold_angle_deg)) * scene.flap_size / 2


def push_lines(scene: SceneConfig, push: PushConfig, actions: Actions) -> dict[str, np.ndarray]:
    """World-frame finger lines of each push (see module docstring).

    Returns ``start`` float [N, 3] (ball centre at t=0, m), ``direction`` float [N, 3] (unit,
    horizontal), ``duration`` float [N] (s).
    """
    side, height, back = decode_position(actions.start_position)
    yaw = math.radians(scene.yaw_deg)
    ex = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # along the fold line
    ey = np.array([-math.sin(yaw), math.cos(yaw), 0.0])  # body +y (away from the lying flap)
    ez = np.array([0.0, 0.0, 1.0])
    fold = math.radians(scene.fold_angle_deg)
    h = np.asarray(push.heights)[height]  # [N]
    lean = -h * math.cos(fold) / math.sin(fold)  # [N], flap mid-plane offset along ey at height h
    sign = np.where(back == 1, 1.0, -1.0)  # back: +ey side; front: -ey (lying-flap) side
    base = (
        np.asarray(scene.position)[None, :]
        + (side - 1)[:, None] * push.side_offset * ex[None, :]
        + (lean + sign * push.start_offset)[:, None] * ey[None, :]
        + h[:, None] * ez[None, :]
    )  # [N, 3]
    centre = np.asarray(scene.position) + flap_centre_offset(scene) * ey  # [3], body frame -> world
    to_flap = centre[None, :] - base  # [N, 3], horizontal part: start -> standing-flap centre
    to_flap[:, 2] = 0.0
    to_flap /= np.linalg.norm(to_flap, axis=1, keepdims=True)
    rot = np.radians(actions.angle.astype(np.float64) - 90.0)  # [N]
    c, s = np.cos(rot), np.sin(rot)
    direction = np.stack(
        [
            c * to_flap[:, 0] - s * to_flap[:, 1],
            s * to_flap[:, 0] + c * to_flap[:, 1],
            np.zeros_like(c),
        ],
        axis=-1,
    )
    duration = np.asarray(push.durations)[actions.speed]
    return {"start": base, "direction": direction, "duration": duration}


def finger_position(start, direction, duration, distance, t):
    """Ball centre at time ``t`` (works for numpy and jax arrays, one push): the straight line at
    constant speed, clamped at the end point. ``start``/``direction`` [3], ``duration``/``t`` []."""
    frac = (t / duration).clip(max=1.0)  # array method: works for numpy and jax alike
    return start + direction * (distance * frac)
