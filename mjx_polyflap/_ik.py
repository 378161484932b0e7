"""Batched inverse kinematics of the Katana finger, within the joint limits.

The seed paper applies a straight-line finger trajectory; the simulation drives
a ball along it (a dynamic ball held to a mocap target, ``docs/scenario.md``,
"Driving the finger"), and this
module finds, for every recorded frame, Katana joint angles that put the
finger's ball centre on the ball: it shows the arm in pictures and proves
each push reachable (the position error is recorded per frame).

Problem, for one target t (m, arm-base frame)::

    min_q  |p(q) - t|^2 + w^2 |a(q) - (0, 0, -1)|^2     s.t.  lo <= q <= hi

with p the ball centre and a the finger axis (``_katana.finger_position`` /
``finger_axis``), q = J1..J4 (the wrist roll J5 only spins the ball and is
fixed at 0). The finger pointing straight down is a *secondary* goal: near the
polyflap many targets can only be reached with a tilted finger (a vertical
finger needs the wrist 0.287 m above the ball, which limits the reach at
z = 0.09 m to about 0.28 m from the base axis), so the solver runs in two
stages: ``iterations[0]`` steps with ``orientation_weight`` (a sensible,
mostly-down posture), then ``iterations[1]`` steps with the weight cut to
``refine_weight`` so the position is met exactly wherever it is reachable.

Each stage is projected Levenberg–Marquardt: a Gauss–Newton step on the
joints that are free (a joint at a bound whose gradient pushes it outwards is
frozen for that step: the active set that keeps plain damped least squares
from sticking on J4's limit; measured on the grid's push lines, dropping it
leaves 1,304 of 23,058 points more than 0.1 mm off, up to 1.5 mm, where with
it the worst is 0.012 mm), box projection onto the limits, and a
multiplicative damping schedule that accepts only cost decreases. Several
fixed starts (J1 seeded with the target's azimuth, forward and over-the-top
postures) run in parallel; the answer is, among starts whose position error
is within ``REACH_TOLERANCE / 4``, the one with the finger closest to
vertical, else the one with the smallest position error. Everything is fixed
and counted, so results are deterministic and identical under jit and vmap.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mjx_polyflap import _katana

__all__ = ["REACH_TOLERANCE", "IKConfig", "finger_tilt", "solve_ik", "solve_one"]

REACH_TOLERANCE = 2e-3  # m: a frame is reachable if the ball centre is within this of its target


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Settings of the IK solver (hashable: static under ``jax.jit``).

    Attributes:
      orientation_weight: m per unit of finger-axis error in stage 1 (0.1 m:
        a finger 0.1 rad off vertical costs like 10 mm of position error).
      refine_weight: the same weight in stage 2 (tiny: position first).
      iterations: LM steps of stage 1 and of stage 2.
      chunk_size: targets per compiled call; every input is padded to whole
        chunks, so a target's answer never depends on how many others are
        solved with it (different batch shapes may round differently, and the
        solver's accept/reject steps can amplify that within the redundant
        posture family).
    """

    orientation_weight: float = 0.1  # m
    refine_weight: float = 1e-3  # m
    iterations: tuple[int, int] = (12, 8)
    chunk_size: int = 4096

    def __post_init__(self):
        if not (math.isfinite(self.orientation_weight) and self.orientation_weight >= 0):
            raise ValueError(
                f"IKConfig.orientation_weight={self.orientation_weight!r}: must be finite, >= 0 (m)"
            )
        if not (math.isfinite(self.refine_weight) and self.refine_weight >= 0):
            raise ValueError(
                f"IKConfig.refine_weight={self.refine_weight!r}: must be finite, >= 0 (m)"
            )
        its = tuple(self.iterations)
        if len(its) != 2 or any(not isinstance(i, int) or i < 0 for i in its) or sum(its) == 0:
            raise ValueError(
                f"IKConfig.iterations={self.iterations!r}: must be two ints >= 0, not both 0"
            )
        object.__setattr__(self, "iterations", its)
        if not isinstance(self.chunk_size, int) or not 256 <= self.chunk_size <= 1 << 22:
            raise ValueError(
                f"IKConfig.chunk_size={self.chunk_size!r}: must be an int in [256, 4194304]"
            )


# Fixed starts: (azimuth offset, J2, J3, J4), rad. J1 = target azimuth + offset.
# A forward posture with the finger vertical (a3 = J2 + J3 - J4 = -pi/2), a
# stretched low one (far targets), and one leaning back over the top (offset
# pi) for targets whose azimuth lies in J1's gap near +-pi. On the push grid
# the first alone reaches every path point (a high-elbow fourth start never improves the
# finger tilt by more than 0.02 deg).
_STARTS = np.array(
    [
        [0.0, 0.6, -1.2, 0.6 - 1.2 + math.pi / 2],
        [0.0, 0.15, -0.35, 1.0],
        [math.pi, 2.0, 1.0, 3.0 - 1.5 * math.pi],
    ],
    dtype=np.float64,
)
_DOWN = (0.0, 0.0, -1.0)
_FREE_EPS = 1e-6  # rad: a joint this close to a bound counts as "at" it
_LAMBDA0 = 1e-3  # initial LM damping, in units of J^T J (m^2/rad^2)


def _full(q4: jax.Array) -> jax.Array:
    """J1..J4 [4] -> J1..J5 [5] with the wrist roll at 0."""
    return jnp.concatenate([q4, jnp.zeros((1,), q4.dtype)])


def _residual(q4: jax.Array, target: jax.Array, weight: float | jax.Array) -> jax.Array:
    """[6]: ball-centre error (m) and weighted finger-axis error."""
    q = _full(q4)
    down = jnp.asarray(_DOWN, q4.dtype)
    return jnp.concatenate(
        [_katana.finger_position(q) - target, weight * (_katana.finger_axis(q) - down)]
    )


def _solve_spd(h: jax.Array, b: jax.Array) -> jax.Array:
    """Solve h x = b for a small SPD matrix h [n, n] by an unrolled Cholesky.

    Unrolled scalar code vectorises to plain fused arithmetic under vmap
    (a batched LAPACK call per 4x4 system is far slower on CPU).
    """
    n = b.shape[0]
    low = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = h[i, j] - sum((low[i][k] * low[j][k] for k in range(j)), start=0.0)
            if i == j:
                low[i][i] = jnp.sqrt(jnp.maximum(s, 1e-30))
            else:
                low[i][j] = s / low[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum((low[i][k] * y[k] for k in range(i)), start=0.0)) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((low[k][i] * x[k] for k in range(i + 1, n)), start=0.0)) / low[i][i]
    return jnp.stack(x)


def _lm_stage(
    q4: jax.Array, target: jax.Array, weight: float, n_iter: int, lo: jax.Array, hi: jax.Array
) -> jax.Array:
    """``n_iter`` projected LM steps from q4 [4] towards ``target`` [3]; -> q4 [4]."""
    if n_iter == 0:
        return q4

    def cost(q):
        r = _residual(q, target, weight)
        return jnp.sum(r * r)

    jac = jax.jacfwd(_residual)

    def step(_, carry):
        q, lam, c = carry
        r = _residual(q, target, weight)  # [6]
        jm = jac(q, target, weight)  # [6, 4]
        g = jm.T @ r  # [4], gradient / 2
        frozen = ((q <= lo + _FREE_EPS) & (g > 0)) | ((q >= hi - _FREE_EPS) & (g < 0))
        free = jnp.where(frozen, 0.0, 1.0).astype(q.dtype)  # [4]
        jf = jm * free[None, :]
        h = jf.T @ jf + lam * jnp.eye(4, dtype=q.dtype)
        dq = -_solve_spd(h, jf.T @ r)
        q_new = jnp.clip(q + dq, lo, hi)
        c_new = cost(q_new)
        ok = c_new < c
        q = jnp.where(ok, q_new, q)
        c = jnp.where(ok, c_new, c)
        lam = jnp.clip(jnp.where(ok, lam * 0.3, lam * 4.0), 1e-9, 1e4)
        return q, lam, c

    lam0 = jnp.asarray(_LAMBDA0, q4.dtype)
    q, _, _ = jax.lax.fori_loop(0, n_iter, step, (q4, lam0, cost(q4)))
    return q


def finger_tilt(q: jax.Array) -> jax.Array:
    """Angle between the finger axis and straight down, rad, for ONE configuration [5]."""
    a = _katana.finger_axis(q)
    return jnp.arccos(jnp.clip(-a[2], -1.0, 1.0))


def solve_one(target: jax.Array, config: IKConfig = IKConfig()) -> tuple[jax.Array, jax.Array]:
    """IK for ONE target (see the module docstring for the method).

    Args:
      target: ball-centre target in the arm-base frame, m, shape [3].
      config: solver settings (static).

    Returns:
      (joints [5] rad within ``_katana.JOINT_LIMITS``, J5 = 0; position error
      |p(joints) - target| in m, scalar).
    """
    dtype = target.dtype
    limits = jnp.asarray(_katana.JOINT_LIMITS, dtype)
    lo, hi = limits[:4, 0], limits[:4, 1]
    starts = jnp.asarray(_STARTS, dtype)  # [S, 4]
    azimuth = jnp.arctan2(target[1], target[0])
    # Wrap the seeded azimuth into (-pi, pi] then clip into J1's range.
    yaw = jnp.mod(azimuth + starts[:, 0] + jnp.pi, 2 * jnp.pi) - jnp.pi  # [S]
    q0 = jnp.clip(
        jnp.concatenate([yaw[:, None], starts[:, 1:]], axis=1), lo[None, :], hi[None, :]
    )  # [S, 4]

    def run(q):
        q = _lm_stage(q, target, config.orientation_weight, config.iterations[0], lo, hi)
        return _lm_stage(q, target, config.refine_weight, config.iterations[1], lo, hi)

    qs = jax.vmap(run)(q0)  # [S, 4]
    full = jax.vmap(_full)(qs)  # [S, 5]
    pos_err = jnp.linalg.norm(jax.vmap(_katana.finger_position)(full) - target[None, :], axis=1)
    tilt = jax.vmap(finger_tilt)(full)  # [S]
    score = jnp.where(pos_err <= REACH_TOLERANCE / 4, tilt, 10.0 + pos_err)
    best = jnp.argmin(score)
    return full[best], pos_err[best]


_solve_batch = jax.jit(jax.vmap(solve_one, in_axes=(0, None)), static_argnums=1)


def _shard(part: np.ndarray) -> jax.Array:
    """Put a padded chunk [size, 3] on device, split along the batch axis over all devices."""
    devices = jax.devices()
    if len(devices) == 1 or part.shape[0] % len(devices):
        return jnp.asarray(part)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("batch",))
    spec = jax.sharding.PartitionSpec("batch")
    return jax.device_put(part, jax.sharding.NamedSharding(mesh, spec))


def solve_ik(
    targets: np.ndarray, *, config: IKConfig = IKConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """Katana joint angles that put the finger's ball centre on each target.

    Batched projected Levenberg–Marquardt with joint limits and several fixed
    starts (module docstring), in float32, in fixed-size chunks of
    ``config.chunk_size`` targets (compiled once per chunk size, the batch
    axis split over all ``jax.devices()``).

    Args:
      targets: ball-centre targets in the arm-base frame, m, shape [..., 3].
      config: solver settings.

    Returns:
      (joints float64 [..., 5] rad, within ``JOINT_LIMITS``, wrist roll 0;
      position error float64 [...] m). A target is reachable when its error is
      below ``REACH_TOLERANCE``; unreachable targets (e.g. 2 m away) come back
      with the best pose found and a large error, never an exception.

    Raises:
      ValueError: if ``targets`` does not end in a 3-axis or holds non-finite values.
    """
    t = np.asarray(targets, dtype=np.float64)
    if t.ndim < 1 or t.shape[-1] != 3:
        raise ValueError(f"targets: shape {t.shape} must be [..., 3] (x, y, z in m)")
    if not np.all(np.isfinite(t)):
        bad = int(np.sum(~np.isfinite(t).all(axis=-1)))
        raise ValueError(f"targets: {bad} target(s) hold non-finite values; all must be finite")
    batch_shape = t.shape[:-1]
    flat = t.reshape(-1, 3).astype(np.float32)
    m = flat.shape[0]
    joints = np.empty((m, _katana.N_JOINTS), np.float64)
    err = np.empty((m,), np.float64)
    size = config.chunk_size
    pad_target = np.array([0.3, 0.0, 0.2], np.float32)  # any reachable point
    for start in range(0, m, size):
        part = flat[start : start + size]
        n = part.shape[0]
        if n < size:
            part = np.concatenate([part, np.broadcast_to(pad_target, (size - n, 3))], axis=0)
        q, e = _solve_batch(_shard(part), config)
        joints[start : start + n] = np.asarray(q)[:n]
        err[start : start + n] = np.asarray(e)[:n]
    return joints.reshape((*batch_shape, _katana.N_JOINTS)), err.reshape(batch_shape)
