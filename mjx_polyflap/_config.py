"""Frozen, validated configuration of the polyflap push scenario.

Every default is the value of ``docs/scenario.md``; every field has its unit in the comment
beside it. ``__post_init__`` raises ``ValueError`` naming the field, the bad value and the allowed
range. All fields are plain TOML-compatible types (int, float, str, bool, tuples of them); lists
are converted to tuples so a config built from a TOML table is hashable and comparable.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np

from typed_config import from_table, to_plain

N_POSITIONS = 18  # {front, back} x {low, centre, top} x {left, middle, right}
N_SPEEDS = 3  # 0 = low (slowest) .. 2 = high
SPEED_NAMES = ("low", "medium", "high")  # of speeds 0, 1, 2
ANGLE_MIN = 60  # deg
ANGLE_MAX = 120  # deg


def check_action_values(pos, speed, angle) -> None:
    """Raise ``ValueError`` naming the bad action value and its allowed range."""
    for name, v, lo, hi in (
        ("start_position", pos, 0, N_POSITIONS - 1),
        ("speed", speed, 0, N_SPEEDS - 1),
        ("angle", angle, ANGLE_MIN, ANGLE_MAX),
    ):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"action {name}={v!r} must be an integer in [{lo}, {hi}]")
        if not lo <= int(v) <= hi:
            raise ValueError(f"action {name}={v!r} is out of range; allowed [{lo}, {hi}]")


def _check_range(cls: str, name: str, value: float, lo: float, hi: float, *, lo_open=False):
    ok = (value > lo if lo_open else value >= lo) and value <= hi
    if not ok or (isinstance(value, float) and not math.isfinite(value)):
        bracket = "(" if lo_open else "["
        raise ValueError(f"{cls}.{name}={value!r} is out of range; allowed {bracket}{lo}, {hi}]")


def _check_type(cls: str, name: str, value: Any, types: tuple[type, ...]):
    if isinstance(value, bool) and bool not in types:
        raise ValueError(
            f"{cls}.{name}={value!r} must be of type {'/'.join(t.__name__ for t in types)}"
        )
    if not isinstance(value, types):
        raise ValueError(
            f"{cls}.{name}={value!r} must be of type {'/'.join(t.__name__ for t in types)}"
        )


def _as_tuple(obj: Any, name: str, conv=None) -> None:
    value = getattr(obj, name)
    if isinstance(value, list):
        value = tuple(value)
    if conv is not None and isinstance(value, tuple):
        value = tuple(conv(v) for v in value)
    object.__setattr__(obj, name, value)


def _float(v: Any) -> Any:
    return float(v) if isinstance(v, int) and not isinstance(v, bool) else v


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """The world: table, L-shaped polyflap, ball finger, integrator and MJX solver settings.

    ``solver_iterations`` / ``ls_iterations`` are the Newton solver limits used by BOTH backends (the
    native oracle uses the same MjModel). 16/4 runs Newton to convergence, and the line search
    needs no more than 4 steps (docs/design/mjx-solver.md has the measurements).
    """

    fold_angle_deg: float = 90.0  # deg, angle between the two flaps, (45, 150]
    flap_size: float = 0.1  # m, edge length of each square flap
    flap_thickness: float = 0.002  # m
    mass: float = 0.03  # kg, whole polyflap (half per flap)
    friction: float = 0.5  # 1, sliding friction of polyflap/table/finger contacts
    position: tuple[float, float, float] = (0.2, 0.2, 0.0)  # m, fold-line centre in arm frame
    yaw_deg: float = 0.0  # deg, rotation of the polyflap about the vertical
    finger_radius: float = 0.015  # m, ball at the end of the finger rod
    timestep: float = 0.002  # s, physics step
    # s, contact time constant (MuJoCo solref[0]; MuJoCo's default 0.02). 0.004 = 2 dt, the
    # stiffest stable (why: docs/design/mjx-solver.md).
    contact_timeconst: float = 0.004
    finger_mass: float = 0.1  # kg, the dynamic ball (its weld makes tracking mass-independent)
    finger_timeconst: float = 0.004  # s, weld time constant of the ball to its target (>= 2 dt)
    arm_base: bool = True  # the Katana base (plate + column) as a static collider
    # Solver settings of both engines (chosen by MJX-native agreement: docs/design/mjx-solver.md)
    solver_iterations: int = 16  # 1, Newton iterations (MuJoCo `iterations`)
    ls_iterations: int = 4  # 1, line-search iterations (MuJoCo `ls_iterations`)

    def __post_init__(self):
        c = "SceneConfig"
        for f in ("fold_angle_deg", "flap_size", "flap_thickness", "mass", "friction", "yaw_deg"):
            object.__setattr__(self, f, _float(getattr(self, f)))
        for f in (
            "finger_radius",
            "timestep",
            "finger_mass",
            "finger_timeconst",
            "contact_timeconst",
        ):
            object.__setattr__(self, f, _float(getattr(self, f)))
        _as_tuple(self, "position", _float)
        for f in (
            "fold_angle_deg",
            "flap_size",
            "flap_thickness",
            "mass",
            "friction",
            "yaw_deg",
            "finger_radius",
            "timestep",
            "finger_mass",
            "finger_timeconst",
            "contact_timeconst",
        ):
            _check_type(c, f, getattr(self, f), (float,))
        _check_range(c, "fold_angle_deg", self.fold_angle_deg, 45.0, 150.0, lo_open=True)
        _check_range(c, "flap_size", self.flap_size, 0.0, 1.0, lo_open=True)
        _check_range(c, "flap_thickness", self.flap_thickness, 0.0, 0.05, lo_open=True)
        _check_range(c, "mass", self.mass, 0.0, 10.0, lo_open=True)
        _check_range(c, "friction", self.friction, 0.0, 5.0, lo_open=True)
        _check_range(c, "yaw_deg", self.yaw_deg, -360.0, 360.0)
        _check_range(c, "finger_radius", self.finger_radius, 0.0, 0.1, lo_open=True)
        _check_range(c, "timestep", self.timestep, 0.0, 0.02, lo_open=True)
        _check_range(c, "finger_mass", self.finger_mass, 0.0, 10.0, lo_open=True)
        _check_range(c, "finger_timeconst", self.finger_timeconst, 0.0, 1.0, lo_open=True)
        _check_range(c, "contact_timeconst", self.contact_timeconst, 0.0, 1.0, lo_open=True)
        if not isinstance(self.arm_base, bool):
            raise ValueError(f"{c}.arm_base={self.arm_base!r} must be true or false")
        if not (
            isinstance(self.position, tuple)
            and len(self.position) == 3
            and all(isinstance(v, float) and math.isfinite(v) for v in self.position)
        ):
            raise ValueError(f"SceneConfig.position={self.position!r} must be 3 finite floats (m)")
        _check_range(c, "position[2]", self.position[2], -1.0, 1.0)
        for f in ("solver_iterations", "ls_iterations"):
            _check_type(c, f, getattr(self, f), (int,))
            _check_range(c, f, getattr(self, f), 1, 1000)


@dataclasses.dataclass(frozen=True)
class ActionConfig:
    """Which pushes to simulate: an action is ``(start_position, speed, angle)``.

    ``mode="grid"``: the product positions x speeds x angles (any sub-grid by narrowing the tuples);
    ``"sample"``: ``n`` distinct actions drawn from that grid with ``seed``; ``"list"``: ``actions``
    verbatim.
    """

    mode: str = "grid"  # "grid" | "sample" | "list"
    positions: tuple[int, ...] = tuple(range(N_POSITIONS))  # 0..17
    speeds: tuple[int, ...] = (0, 1, 2)  # 0 = low .. 2 = high
    angles: tuple[int, ...] = tuple(range(ANGLE_MIN, ANGLE_MAX + 1))  # deg, 60..120
    n: int | None = None  # pushes drawn in mode "sample"
    seed: int = 0  # RNG seed of mode "sample"
    actions: tuple[tuple[int, int, int], ...] = ()  # mode "list": ((pos, speed, angle_deg), ...)

    def __post_init__(self):
        c = "ActionConfig"
        if self.mode not in ("grid", "sample", "list"):
            raise ValueError(f"{c}.mode={self.mode!r}; allowed 'grid', 'sample', 'list'")
        for f in ("positions", "speeds", "angles"):
            _as_tuple(self, f)
        object.__setattr__(
            self,
            "actions",
            tuple(tuple(a) if isinstance(a, (list, tuple)) else a for a in self.actions),
        )
        for f, lo, hi in (
            ("positions", 0, N_POSITIONS - 1),
            ("speeds", 0, N_SPEEDS - 1),
            ("angles", ANGLE_MIN, ANGLE_MAX),
        ):
            vals = getattr(self, f)
            if not isinstance(vals, tuple) or not vals:
                raise ValueError(
                    f"{c}.{f}={vals!r} must be a non-empty list of ints in [{lo}, {hi}]"
                )
            for v in vals:
                if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                    raise ValueError(f"{c}.{f} contains {v!r}; allowed integers in [{lo}, {hi}]")
            if len(set(vals)) != len(vals):
                raise ValueError(f"{c}.{f}={vals!r} has duplicates")
        _check_type(c, "seed", self.seed, (int,))
        if self.mode == "sample":
            grid = len(self.positions) * len(self.speeds) * len(self.angles)
            if self.n is None or isinstance(self.n, bool) or not isinstance(self.n, int):
                raise ValueError(f"{c}.n={self.n!r} must be an int in [1, {grid}] in mode 'sample'")
            _check_range(c, "n", self.n, 1, grid)
        elif self.n is not None:
            raise ValueError(
                f"{c}.n={self.n!r} is only allowed in mode 'sample' (mode={self.mode!r})"
            )
        if self.mode == "list":
            if not self.actions:
                raise ValueError(f"{c}.actions=() must list at least one (pos, speed, angle)")
            for a in self.actions:
                if not (isinstance(a, tuple) and len(a) == 3):
                    raise ValueError(f"{c}.actions entry {a!r} must be (pos, speed, angle_deg)")
                check_action_values(*a)
        elif self.actions:
            raise ValueError(f"{c}.actions is only allowed in mode 'list' (mode={self.mode!r})")


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """The push protocol: straight horizontal line at constant speed, then settling at rest.

    Start geometry (see ``_actions.py``): ``start_offset`` along the standing flap's horizontal normal
    (front = the lying-flap side), ``side_offset`` along the fold line, ``heights`` of the ball centre.
    """

    distance: float = 0.2  # m, length of the straight push
    durations: tuple[float, float, float] = (5.0, 4.0, 3.0)  # s, push duration of speed 0, 1, 2
    settle: float = 1.0  # s, recorded rest after the push
    sample_period: float = 0.1  # s, recording period (must be a multiple of the timestep)
    start_offset: float = 0.05  # m, front/back distance of the ball centre from the standing flap
    side_offset: float = 0.06  # m, left/right offset along the fold line
    heights: tuple[float, float, float] = (0.02, 0.05, 0.09)  # m, low/centre/top ball-centre height

    def __post_init__(self):
        c = "PushConfig"
        for f in ("distance", "settle", "sample_period", "start_offset", "side_offset"):
            object.__setattr__(self, f, _float(getattr(self, f)))
            _check_type(c, f, getattr(self, f), (float,))
        _as_tuple(self, "durations", _float)
        _as_tuple(self, "heights", _float)
        _check_range(c, "distance", self.distance, 0.0, 1.0, lo_open=True)
        _check_range(c, "settle", self.settle, 0.0, 60.0)
        _check_range(c, "sample_period", self.sample_period, 0.0, 10.0, lo_open=True)
        _check_range(c, "start_offset", self.start_offset, 0.0, 0.5, lo_open=True)
        _check_range(c, "side_offset", self.side_offset, 0.0, 0.5)
        for f, n in (("durations", N_SPEEDS), ("heights", 3)):
            v = getattr(self, f)
            if not (isinstance(v, tuple) and len(v) == n and all(isinstance(x, float) for x in v)):
                raise ValueError(f"{c}.{f}={v!r} must be {n} floats")
        for i, d in enumerate(self.durations):
            _check_range(c, f"durations[{i}]", d, 0.0, 60.0, lo_open=True)
        for i, h in enumerate(self.heights):
            _check_range(c, f"heights[{i}]", h, 0.0, 1.0, lo_open=True)


@dataclasses.dataclass(frozen=True)
class LabelConfig:
    """Output labels ``y_t`` and outcome classes.

    The label thresholds are RATES (per second), applied to the change over one sampling period
    divided by that period, so they mean the same at any ``PushConfig.sample_period``; they lie
    above both engines' resting noise and below real motion (docs/design/mjx-solver.md).
    """

    tilt_rate: float = 0.1  # rad/s, |dθ/dt| beyond which y_t = ±1 (smlearning: 0.05)
    move_speed: float = 3e-3  # m/s, |dp/dt| along the push axis beyond which y_t = ±0.5
    tilted: float = 0.1  # rad, max |θ| beyond which the outcome is at least "tilted"
    flipped_fraction: float = 0.75  # 1, final θ >= this x (π - fold) = "flipped" (fallen over)
    contact_move: float = 0.002  # m, max displacement below which (and no tilt) = "no contact"

    def __post_init__(self):
        c = "LabelConfig"
        for f in ("tilt_rate", "move_speed", "tilted", "flipped_fraction", "contact_move"):
            object.__setattr__(self, f, _float(getattr(self, f)))
            _check_type(c, f, getattr(self, f), (float,))
        _check_range(c, "tilt_rate", self.tilt_rate, 0.0, 100.0)
        _check_range(c, "move_speed", self.move_speed, 0.0, 10.0)
        _check_range(c, "tilted", self.tilted, 0.0, math.pi, lo_open=True)
        _check_range(c, "flipped_fraction", self.flipped_fraction, 0.0, 1.0, lo_open=True)
        _check_range(c, "contact_move", self.contact_move, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class EncodingConfig:
    """Which parts of the motor command enter the input symbol ``x_t`` (mixed radix, see
    ``_labels.encode_inputs``)."""

    position: bool = True  # include start position (radix 18)
    speed: bool = True  # include speed (radix 3)
    angle: str = "exact"  # "exact" (radix 61) | "bin" (radix ceil(61/angle_bin_deg)) | "none"
    angle_bin_deg: int = 10  # deg, bin width for angle="bin"
    time_step: bool = True  # include the time step t (radix T_max)
    # include the contact phase: how far the commanded push has gone past its first touch of the
    # polyflap's start pose, in bins of contact_bin_mm, and one code per settling step (radix
    # ceil(2 * distance / contact_bin_mm) + settle / sample_period; _labels.contact_phase)
    contact_phase: bool = False
    # mm, bin width of the contact phase: 4, 6 and 8 mm on the inner splits of held-out start
    # positions, 6 forecast best at h = 10 (docs/design/state-weights.md)
    contact_bin_mm: int = 6

    def __post_init__(self):
        c = "EncodingConfig"
        for f in ("position", "speed", "time_step", "contact_phase"):
            if not isinstance(getattr(self, f), bool):
                raise ValueError(f"{c}.{f}={getattr(self, f)!r} must be true or false")
        if self.angle not in ("exact", "bin", "none"):
            raise ValueError(f"{c}.angle={self.angle!r}; allowed 'exact', 'bin', 'none'")
        _check_type(c, "angle_bin_deg", self.angle_bin_deg, (int,))
        _check_range(c, "angle_bin_deg", self.angle_bin_deg, 1, ANGLE_MAX - ANGLE_MIN + 1)
        _check_type(c, "contact_bin_mm", self.contact_bin_mm, (int,))
        _check_range(c, "contact_bin_mm", self.contact_bin_mm, 1, 1000)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Which backend runs the pushes and how the batch is split.

    ``backend="auto"`` (default) picks native ``mujoco.rollout`` when JAX sees only CPU devices
    (there it is several times faster than MJX, measured in ``benchmarks/bench_sim.py``) and MJX
    when an accelerator is present; ``simulate`` logs which it used and why.
    """

    backend: str = "auto"  # "auto" | "mjx" | "mujoco" (native mujoco.rollout, the test oracle)
    chunk_size: int = 32  # pushes per device per compiled batch (a chunk = chunk_size x devices)
    n_threads: int | None = None  # native backend threads; None = os.cpu_count()
    # MJX arithmetic. float64 (jax x64 inside the simulation only) removes float32's resting
    # creep of the polyflap and agrees better with native MuJoCo (docs/design/mjx-solver.md).
    mjx_dtype: str = "float64"  # "float64" | "float32"

    def __post_init__(self):
        c = "SimConfig"
        if self.mjx_dtype not in ("float32", "float64"):
            raise ValueError(f"{c}.mjx_dtype={self.mjx_dtype!r}; allowed 'float32', 'float64'")
        if self.backend not in ("auto", "mjx", "mujoco"):
            raise ValueError(f"{c}.backend={self.backend!r}; allowed 'auto', 'mjx', 'mujoco'")
        _check_type(c, "chunk_size", self.chunk_size, (int,))
        _check_range(c, "chunk_size", self.chunk_size, 1, 1_000_000)
        if self.n_threads is not None:
            _check_type(c, "n_threads", self.n_threads, (int,))
            _check_range(c, "n_threads", self.n_threads, 1, 1024)


_SECTIONS = {
    "scene": SceneConfig,
    "actions": ActionConfig,
    "push": PushConfig,
    "labels": LabelConfig,
    "encoding": EncodingConfig,
    "simulation": SimConfig,
}


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """The whole simulation config (nested, frozen)."""

    scene: SceneConfig = dataclasses.field(default_factory=SceneConfig)
    actions: ActionConfig = dataclasses.field(default_factory=ActionConfig)
    push: PushConfig = dataclasses.field(default_factory=PushConfig)
    labels: LabelConfig = dataclasses.field(default_factory=LabelConfig)
    encoding: EncodingConfig = dataclasses.field(default_factory=EncodingConfig)
    simulation: SimConfig = dataclasses.field(default_factory=SimConfig)

    def __post_init__(self):
        for name, cls in _SECTIONS.items():
            v = getattr(self, name)
            if isinstance(v, dict):
                v = from_table(cls, v, "ScenarioConfig", key=name)
                object.__setattr__(self, name, v)
            if not isinstance(v, cls):
                raise ValueError(
                    f"ScenarioConfig.{name} must be a {cls.__name__}, got {type(v).__name__}"
                )
        sp, dt = self.push.sample_period, self.scene.timestep
        k = sp / dt
        if abs(k - round(k)) > 1e-6 or round(k) < 1:
            raise ValueError(
                f"PushConfig.sample_period={sp} must be a positive multiple of "
                f"SceneConfig.timestep={dt}"
            )
        for f in ("finger_timeconst", "contact_timeconst"):
            if getattr(self.scene, f) < 2 * dt - 1e-12:
                raise ValueError(
                    f"SceneConfig.{f}={getattr(self.scene, f)} must be >= 2 x timestep {dt} "
                    "(MuJoCo clamps stiffer-than-stable constraints to 2 dt)"
                )
        for i, d in enumerate(self.push.durations):
            if d < dt:
                raise ValueError(f"PushConfig.durations[{i}]={d} must be >= timestep {dt}")

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain dict (JSON/TOML values) of every section."""
        return {name: to_plain(getattr(self, name)) for name in _SECTIONS}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScenarioConfig:
        """The inverse of :meth:`to_dict`, through the project's one loader
        (:func:`typed_config.from_table`): unknown keys and wrong types raise ``ConfigError``
        (a ``ValueError``) naming the dotted key."""
        return from_table(cls, d, "ScenarioConfig")

    @classmethod
    def from_json(cls, text: str) -> ScenarioConfig:
        return cls.from_dict(json.loads(text))
