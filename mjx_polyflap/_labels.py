"""Records derived from simulated frames: poses, tilt θ, labels y_t, outcomes, inputs x_t, motor
features (seed paper §"Data": f_t, p_t, m_t, x_t, y_t). Pure NumPy, float64.

Pose convention: position of the body frame (polyflap: fold-line centre; finger: ball centre) and
roll/pitch/yaw with ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (ZYX, i.e. intrinsic yaw-pitch-roll),
yaw in (-π, π], pitch in [-π/2, π/2].

Tilt θ = rotation of the polyflap about its fold line: the angle of the lying flap's direction
``d = R @ (0, -1, 0)`` (from the fold to its free edge) in the vertical plane across the fold
line ``a = R @ (1, 0, 0)``, measured from the horizontal ``h = unit(a x z)``:
``θ = atan2(d·z, d·h)`` in (-π, π]. θ = 0 at rest; θ > 0 when the lying flap lifts, i.e. the
polyflap falls over onto its standing flap ("θ increases", y = +1); θ < 0 when the fold lifts and
it tilts back over the lying flap's free edge. A polyflap fallen onto its standing flap rests at
θ = π - fold (1.57 rad at 90°, 1.05 at 120°, 2.09 at 60°, beyond the π/2 that an elevation angle
could express), so "flipped" is judged relative to the fold: final θ >= ``flipped_fraction`` x
(π - fold).

Labels y_t (smlearning rule, thresholds as RATES): the change of θ and of the fold-line centre
along the push axis over one sampling period, divided by the period, so the thresholds do not
depend on ``sample_period``. ``move_speed`` = 3 mm/s and ``tilt_rate`` = 0.1 rad/s lie at the
density minimum of the per-step rates, far above the engines' resting noise; the measurements:
docs/design/mjx-solver.md ("Label thresholds"); the rule: docs/scenario.md.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_polyflap._actions import Actions
from mjx_polyflap._config import (
    ANGLE_MAX,
    ANGLE_MIN,
    N_POSITIONS,
    N_SPEEDS,
    EncodingConfig,
    LabelConfig,
    PushConfig,
    SceneConfig,
)

LABELS = (-1.0, 1.0, 0.0, -0.5, 0.5)
OUTCOMES = ("no contact", "slid", "tilted", "flipped")


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) [..., 4] -> rotation matrix [..., 3, 3]."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_rpy(r: np.ndarray) -> np.ndarray:
    """Rotation matrix [..., 3, 3] -> (roll, pitch, yaw) [..., 3], ZYX convention."""
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    pitch = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    return np.stack([roll, pitch, yaw], -1)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of roll-pitch-yaw angles [..., 3] (the inverse of
    :func:`matrix_to_rpy`; NumPy, for host-side use such as the report's state poses)."""
    r, p, y = np.moveaxis(np.asarray(rpy, dtype=np.float64), -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def poses_from_qpos(qpos: np.ndarray) -> np.ndarray:
    """Free-joint qpos [..., 7] (pos, quat wxyz) -> 6-D pose [..., 6] (x, y, z, roll, pitch, yaw)."""
    return np.concatenate([qpos[..., :3], matrix_to_rpy(quat_to_matrix(qpos[..., 3:7]))], -1)


def tilt_from_qpos(qpos: np.ndarray) -> np.ndarray:
    """Tilt θ [...] (rad, (-π, π]) from free-joint qpos [..., 7+]; see module docstring."""
    r = quat_to_matrix(qpos[..., 3:7])
    a, d = r[..., :, 0], -r[..., :, 1]  # fold line, lying-flap direction (world)
    h = np.stack([a[..., 1], -a[..., 0], np.zeros_like(a[..., 0])], -1)  # a x z
    h /= np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-12)
    return np.arctan2(d[..., 2], np.einsum("...k,...k->...", d, h))


def flap_velocity_from_qvel(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Polyflap velocity [..., 6] from the free joint's qpos [..., 7+] / qvel [..., 6+]: linear
    velocity of the body origin (fold-line centre), world frame, m/s; angular velocity, rad/s,
    rotated from MuJoCo's body frame into the world frame."""
    w_world = np.einsum("...ij,...j->...i", quat_to_matrix(qpos[..., 3:7]), qvel[..., 3:6])
    return np.concatenate([qvel[..., :3], w_world], -1)


def output_labels(
    tilt: np.ndarray,
    position: np.ndarray,
    push_axis: np.ndarray,
    length: np.ndarray,
    labels: LabelConfig,
    sample_period: float,
) -> np.ndarray:
    """y_t for t = 1..T_i (smlearning rule with rate thresholds): |Δθ|/Δt > tilt_rate ->
    sign(Δθ) (±1); else |Δp·axis|/Δt > move_speed -> ±0.5; else 0. NaN after ``length``.

    ``tilt`` [N, F], ``position`` [N, F, 3], ``push_axis`` [N, 3] unit -> float [N, F-1].
    """
    dth = np.angle(np.exp(1j * np.diff(tilt, axis=1)))  # [N, F-1], wrapped into (-π, π]
    dp = np.einsum("nfk,nk->nf", np.diff(position, axis=1), push_axis)  # [N, F-1]
    y = np.where(
        np.abs(dth) > labels.tilt_rate * sample_period,
        np.sign(dth),
        np.where(np.abs(dp) > labels.move_speed * sample_period, 0.5 * np.sign(dp), 0.0),
    )
    t = np.arange(y.shape[1])[None, :]
    return np.where(t < length[:, None], y, np.nan)


def outcome_classes(
    tilt: np.ndarray,
    position: np.ndarray,
    length: np.ndarray,
    labels: LabelConfig,
    fold_angle_deg: float,
) -> np.ndarray:
    """Outcome index [N] into OUTCOMES: flipped (θ at the push's last frame >= flipped_fraction x
    (π - fold), i.e. it fell over and stays fallen), tilted (max |θ| > tilted), slid (max
    displacement of the fold-line centre from its start > contact_move), else no contact.
    ``tilt`` [N, F], ``position`` [N, F, 3]."""
    f = np.arange(tilt.shape[1])[None, :]
    valid = f <= length[:, None]
    final = np.take_along_axis(tilt, np.asarray(length)[:, None], axis=1)[:, 0]
    max_abs = np.where(valid, np.abs(tilt), 0.0).max(axis=1)
    disp = np.linalg.norm(position - position[:, :1], axis=-1)
    max_d = np.where(valid, disp, 0.0).max(axis=1)
    fallen = labels.flipped_fraction * (math.pi - math.radians(fold_angle_deg))
    return np.where(
        final >= fallen,
        3,
        np.where(max_abs > labels.tilted, 2, np.where(max_d > labels.contact_move, 1, 0)),
    ).astype(np.int64)


def flap_points(scene, n: int = 11) -> np.ndarray:
    """Points covering both flap boxes in the polyflap body frame, float [P, 3]: every box's 8
    corners and an n x n grid on each of its two large faces (5 mm apart for n = 11)."""
    from mjx_polyflap import _scene

    g = _scene.flap_geometry(scene)
    u = np.linspace(-1.0, 1.0, n)
    pts = []
    for c, h, rot in (
        (g["lying_pos"], g["lying_half"], np.eye(3)),
        (g["stand_pos"], g["stand_half"], _scene.rot_x(float(g["stand_beta"]))),
    ):
        thin = int(np.argmin(h))
        wide = [k for k in range(3) if k != thin]
        unit = [np.array([a, b, e]) for a in (-1, 1) for b in (-1, 1) for e in (-1, 1)]
        for side in (-1.0, 1.0):
            for a in u:
                for b in u:
                    q = np.zeros(3)
                    q[wide[0]], q[wide[1]], q[thin] = a, b, side
                    unit.append(q)
        pts.append(c + (np.array(unit) * h) @ rot.T)
    return np.concatenate(pts)


def base_penetration(poses: np.ndarray, scene, *, chunk: int = 4096) -> np.ndarray:
    """How deep (m, >= 0) the polyflap is inside the arm's base capsule (``_scene.BASE_*``) at
    each frame, from its poses [N, F, 6] (sampled surface points, ~0.2 mm resolution): [N, F].

    Only frames whose body origin is within ``BASE_RADIUS`` + the points' largest distance from
    the origin of the capsule's axis can have a point inside it; the others are exactly 0 and
    are skipped (on the full grid all but a few hundred of 200k frames)."""
    from mjx_polyflap import _scene

    local = flap_points(scene)  # [P, 3]
    a, b = np.array(_scene.BASE_FROM_TO[:3]), np.array(_scene.BASE_FROM_TO[3:])
    ab = b - a

    def dist_to_axis(pts):
        s = np.clip(((pts - a) @ ab) / (ab @ ab), 0.0, 1.0)
        return np.linalg.norm(pts - (a + s[..., None] * ab), axis=-1)

    out = np.zeros(poses.shape[:2])
    reach = _scene.BASE_RADIUS + np.linalg.norm(local, axis=-1).max()
    near = np.argwhere(dist_to_axis(poses[..., :3]) < reach)  # [K, 2] (push, frame)
    for lo in range(0, len(near), chunk):
        n, f = near[lo : lo + chunk].T
        p = poses[n, f]  # [k, 6]
        pts = p[:, None, :3] + np.einsum("kij,pj->kpi", rpy_to_matrix(p[:, 3:6]), local)
        out[n, f] = np.maximum(_scene.BASE_RADIUS - dist_to_axis(pts), 0.0).max(axis=-1)
    return out


def contact_rates(dataset) -> np.ndarray:
    """Fraction of each start position's pushes that touched the polyflap (outcome != "no
    contact"), float [18], NaN for a position without pushes."""
    pos = dataset.actions.start_position
    hits = np.bincount(pos, weights=(dataset.outcome != 0), minlength=N_POSITIONS)
    n = np.bincount(pos, minlength=N_POSITIONS).astype(np.float64)
    return np.where(n > 0, hits / np.maximum(n, 1), np.nan)


def label_symbols(outputs: np.ndarray) -> np.ndarray:
    """Index of y_t in LABELS (int), -1 where NaN."""
    out = np.full(outputs.shape, -1, dtype=np.int64)
    for i, v in enumerate(LABELS):
        out[outputs == v] = i
    return out


def frames_per_speed(push: PushConfig) -> tuple[int, ...]:
    """Recorded steps T for each speed: (duration + settle) / sample_period (rounded)."""
    return tuple(round((d + push.settle) / push.sample_period) for d in push.durations)


def input_radices(encoding: EncodingConfig, push: PushConfig) -> list[tuple[str, int]]:
    """Mixed-radix digits (name, radix), most significant first, of the input symbol."""
    n_angles = ANGLE_MAX - ANGLE_MIN + 1
    radices = []
    if encoding.position:
        radices.append(("position", N_POSITIONS))
    if encoding.speed:
        radices.append(("speed", N_SPEEDS))
    if encoding.angle == "exact":
        radices.append(("angle", n_angles))
    elif encoding.angle == "bin":
        radices.append(("angle", math.ceil(n_angles / encoding.angle_bin_deg)))
    if encoding.contact_phase:
        radices.append(("contact_phase", contact_phase_radix(encoding, push)))
    if encoding.time_step:
        radices.append(("time_step", max(frames_per_speed(push))))
    return radices


def contact_phase_radix(encoding: EncodingConfig, push: PushConfig) -> int:
    """Codes of the contact phase: the advance bins over [-distance, distance) and one code per
    settling step (:func:`contact_phase`)."""
    return advance_bins(encoding, push) + round(push.settle / push.sample_period)


def advance_bins(encoding: EncodingConfig, push: PushConfig) -> int:
    """Contact-phase codes of the motion (below them, the settling steps' codes begin)."""
    return math.ceil(2 * push.distance / (encoding.contact_bin_mm * 1e-3) - 1e-9)


def contact_phase(
    actions: Actions, encoding: EncodingConfig, push: PushConfig, scene: SceneConfig
) -> np.ndarray:
    """The contact-phase digit of each step, int [N, T_max] (the config's longest push).

    While the finger's target moves, the bin of ``_frame.planned_advance``, how far the commanded
    push has gone past its first touch of the polyflap's start pose: bin ``b`` holds advances in
    ``[-distance + b·w, -distance + (b+1)·w)``, ``w = contact_bin_mm``, clipped to the range (a
    line that never touches stays in bin 0, the farthest before a touch). While it settles,
    one code per step after the motion: ``bins + k`` for the k-th settling step. The digit is a
    function of the action and the scene, so a push starts its contact at the same code
    wherever and however fast it starts, and an action never tried has its symbols too.
    """
    from mjx_polyflap._frame import planned_advance

    t_max = max(frames_per_speed(push))
    advance, moving = planned_advance(actions, scene, push, t_max)
    bins = advance_bins(encoding, push)
    w = encoding.contact_bin_mm * 1e-3
    rel = np.where(np.isfinite(advance), advance + push.distance, 0.0)
    b = np.clip(np.floor(rel / w + 1e-9), 0, bins - 1).astype(np.int64)
    steps = np.arange(t_max)[None, :]
    first_settle = np.sum(moving, axis=1, keepdims=True)  # [N, 1]
    n_settle = contact_phase_radix(encoding, push) - bins
    settle = bins + np.clip(steps - first_settle, 0, n_settle - 1)
    return np.where(moving, b, settle)


def encode_inputs(
    actions: Actions,
    length: np.ndarray,
    encoding: EncodingConfig,
    push: PushConfig,
    scene: SceneConfig | None = None,
) -> tuple[np.ndarray, int]:
    """Input symbols x_t (seed paper: the motor command with the time step encoded in the symbol).

    Mixed radix over the enabled parts, most significant first: start position (18), speed (3),
    angle (61 exact / ceil(61 / angle_bin_deg) bins / absent), contact phase
    (:func:`contact_phase`, which needs the ``scene``), time step t-1 (T_max of the config, i.e.
    the longest speed's step count, NOT of the dataset), so the same (action, t) gets the same
    code in every dataset of this encoding. Returns (int [N, T_max] with -1 after ``length``,
    n_symbols = product of the radices).
    """
    if encoding.contact_phase and scene is None:
        raise ValueError(
            "encode_inputs: the contact phase ([encoding] contact_phase) needs the scene"
        )
    length = np.asarray(length, dtype=np.int64)
    t_max = max(frames_per_speed(push))
    n = len(actions)
    t = np.arange(t_max, dtype=np.int64)[None, :]  # [1, T_max]
    digits = {
        "position": actions.start_position[:, None],
        "speed": actions.speed[:, None],
        "angle": (actions.angle - ANGLE_MIN)[:, None]
        if encoding.angle == "exact"
        else ((actions.angle - ANGLE_MIN) // encoding.angle_bin_deg)[:, None],
        "time_step": t,
    }
    if encoding.contact_phase:
        digits["contact_phase"] = contact_phase(actions, encoding, push, scene)
    code = np.zeros((n, t_max), dtype=np.int64)
    n_symbols = 1
    for name, radix in input_radices(encoding, push):
        code = code * radix + digits[name]
        n_symbols *= radix
    code = np.where(t < length[:, None], code, -1)
    return code, int(n_symbols)


def decode_inputs(
    codes: np.ndarray, encoding: EncodingConfig, push: PushConfig
) -> dict[str, np.ndarray]:
    """The digits of input symbols (the inverse of :func:`encode_inputs`' mixed radix): {part
    name of :func:`input_radices`: int64 array of ``codes``' shape}, most significant first.
    Padding (-1) is -1 in every part."""
    codes = np.asarray(codes, dtype=np.int64)
    radices = input_radices(encoding, push)
    n_symbols = math.prod(r for _, r in radices)
    if (codes >= n_symbols).any() or (codes < -1).any():
        raise ValueError(f"decode_inputs: codes must lie in [-1, {n_symbols}) for this encoding")
    rest, digits = np.maximum(codes, 0), {}
    for name, radix in reversed(radices):
        digits[name] = np.where(codes >= 0, rest % radix, -1)
        rest = rest // radix
    return dict(reversed(digits.items()))


MOTOR_FEATURES = ("start_x", "start_y", "start_z", "speed", "angle")
MOTOR_UNITS = ("m", "m", "m", "m/s", "rad")


def motor_feature_stats(
    actions: Actions, lines: dict[str, np.ndarray], distance: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw motor command [N, 5] (start x, y, z of the ball, m; speed = distance / duration, m/s;
    angle Θ, rad) and its mean [5] / sd [5] over the dataset."""
    speed = distance / lines["duration"]
    raw = np.concatenate(
        [lines["start"], speed[:, None], np.radians(actions.angle.astype(np.float64))[:, None]], 1
    )
    if raw.shape[0] == 0:
        return raw, np.zeros(5), np.zeros(5)
    return raw, raw.mean(axis=0), raw.std(axis=0)


def motor_features(
    actions: Actions,
    lines: dict[str, np.ndarray],
    distance: float,
    *,
    stats: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """m: the raw motor command of :func:`motor_feature_stats` normalised to mean 0, sd 1 over
    the dataset (a constant column becomes 0). float [N, 5]. ``stats`` = (mean [5], sd [5]) of
    another dataset normalises these actions as that dataset's were (default: their own)."""
    raw, mean, sd = motor_feature_stats(actions, lines, distance)
    if stats is not None:
        mean, sd = (np.asarray(a, np.float64) for a in stats)
    return np.where(sd > 1e-12, (raw - mean) / np.where(sd > 1e-12, sd, 1.0), 0.0)


def finger_rpy(joints: np.ndarray) -> np.ndarray:
    """Finger orientation (roll, pitch, yaw) [..., 3], ZYX as the polyflap pose, from Katana joint
    angles [..., 5] (rad). Finger frame: z along the rod from the ball to the flange (up for a
    finger pointing down), x in the arm's vertical plane pointing away from the base, rolled by J5:
    ``R = Rz(J1) @ Ry(-a3 - π/2) @ Rz(J5)`` with a3 = J2 + J3 - J4 the last link's pitch (see
    ``_katana``). A finger straight down with the arm along +x is (0, 0, 0); the pitch -(a3 + π/2) is
    the finger's tilt from vertical (negative when the ball reaches out beyond the flange), the
    yaw the arm's pan J1 (J5 = 0 from the IK)."""
    q = np.asarray(joints, np.float64)
    a3 = q[..., 1] + q[..., 2] - q[..., 3]
    zero = np.zeros_like(a3)
    rz1 = rpy_to_matrix(np.stack([zero, zero, q[..., 0]], -1))
    ry = rpy_to_matrix(np.stack([zero, -a3 - math.pi / 2, zero], -1))
    rz5 = rpy_to_matrix(np.stack([zero, zero, q[..., 4]], -1))
    return matrix_to_rpy(rz1 @ ry @ rz5)
