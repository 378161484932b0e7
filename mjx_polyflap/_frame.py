"""State components in the polyflap's own frame, computed from the recorded arrays.

A state in world coordinates ties what the finger does to where the polyflap stands (the start
position's absolute x, y); the same contact seen from the polyflap is the same wherever it
happens. These components depend only on the finger and the flap relative to each other, on the
flap's motion since its start, and on its rotation about its own fold line, so they do not change
when the whole scene (polyflap, finger, push line) is rotated about the vertical or translated.

Frames: the flap body frame ``B_t`` at frame t (origin the fold-line centre, x along the fold
line, the lying flap along -y, z up at rest; ``_scene``) with rotation ``R_t`` from the pose's
roll / pitch / yaw; the start frame ``B_0`` is that frame at frame 0 of the push. Columns of
:func:`relative_state` (``RELATIVE``, the dataset's ``"rel.*"`` components):

===========  =====  ==========================================================================
column       unit   meaning
===========  =====  ==========================================================================
finger_x/y/z m      ball centre relative to the fold-line centre, in ``B_t``: ``R_t^T (b - p)``
finger_vx/   m/s    the rate of change of finger_x/y/z: ball velocity relative to the flap
vy/vz               point it is at, in ``B_t``: ``R_t^T (v_b - v_p - w x (b - p))``
push_angle   rad    push direction against the standing flap's normal at frame 0: angle about
                    the vertical (counter-clockwise +) from the horizontal body-y normal that
                    points along the push (into the flap) to the push line; 0 = square on,
                    in (-π/2, π/2), constant in a push
tilt_rate    rad/s  rate of the tilt θ about the fold line: ``-w · a`` (``a`` the fold line;
                    θ > 0 lifts the lying flap, a rotation about -a)
contact      m      ball surface to the nearest flap surface: signed distance of the ball
                    centre to the union of the two flap boxes minus the ball radius; < 0 =
                    penetration
dx/dy/dz     m      fold-line centre displacement since frame 0, in ``B_0``: ``R_0^T (p - p_0)``
dyaw         rad    rotation of the fold line about the vertical since frame 0 (yaw change,
                    wrapped into (-π, π])
flap_vx/     m/s    fold-line centre velocity in ``B_0``: ``R_0^T v_p``
vy/vz
yaw_rate     rad/s  angular velocity about the vertical (world z; unchanged by a rotation
                    about it)
===========  =====  ==========================================================================

The tilt θ itself (``flap.tilt``), the flap's roll and pitch and the previous-output indicators
(``output.*``) are frame-free already. :func:`planned_advance` is the push's plan in the same
frame: how far the commanded line has gone past its first touch of the flap's start pose (the
input symbol's contact phase, ``_labels.contact_phase``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mjx_polyflap._config import PushConfig, SceneConfig
from mjx_polyflap._labels import rpy_to_matrix

if TYPE_CHECKING:
    from mjx_polyflap._actions import Actions

_BT, _B0 = "flap body frame at the frame", "flap body frame at frame 0"
# column -> (unit, frame): see the module docstring.
RELATIVE = {
    "finger_x": ("m", _BT),
    "finger_y": ("m", _BT),
    "finger_z": ("m", _BT),
    "finger_vx": ("m/s", _BT),
    "finger_vy": ("m/s", _BT),
    "finger_vz": ("m/s", _BT),
    "push_angle": ("rad", "about the vertical from the flap normal at frame 0"),
    "tilt_rate": ("rad/s", "about the fold line"),
    "contact": ("m", "ball surface to the nearest flap surface, < 0 = penetration"),
    "dx": ("m", _B0),
    "dy": ("m", _B0),
    "dz": ("m", _B0),
    "dyaw": ("rad", "about the vertical since frame 0"),
    "flap_vx": ("m/s", _B0),
    "flap_vy": ("m/s", _B0),
    "flap_vz": ("m/s", _B0),
    "yaw_rate": ("rad/s", "about the vertical"),
}


def flap_distance(points: np.ndarray, scene: SceneConfig) -> np.ndarray:
    """Signed distance (m) of points given in the flap body frame [..., 3] to the union of the
    two flap boxes (``_scene.flap_geometry``): > 0 outside, < 0 inside. float [...]."""
    from mjx_polyflap import _scene

    g = _scene.flap_geometry(scene)
    out = None
    for c, h, rot in (
        (g["lying_pos"], g["lying_half"], np.eye(3)),
        (g["stand_pos"], g["stand_half"], _scene.rot_x(float(g["stand_beta"]))),
    ):
        q = np.abs((points - c) @ rot) - h  # box frame: |p| - half sizes
        d = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)
        out = d if out is None else np.minimum(out, d)
    return out


def relative_state(
    poses: np.ndarray,
    flap_velocity: np.ndarray,
    finger: np.ndarray,
    finger_velocity: np.ndarray,
    push_direction: np.ndarray,
    scene: SceneConfig,
) -> np.ndarray:
    """float64 [N, F, len(RELATIVE)]: the columns of ``RELATIVE`` (module docstring) from poses
    [N, F, 6], flap_velocity [N, F, 6], finger [N, F, 3+] (ball centre first), finger_velocity
    [N, F, 3] and the pushes' world directions [N, 3] (``push_lines``)."""
    p, r = poses[..., :3], rpy_to_matrix(poses[..., 3:6])  # [N, F, 3], [N, F, 3, 3]
    v, w = flap_velocity[..., :3], flap_velocity[..., 3:6]
    arm = finger[..., :3] - p
    to_body = lambda rot, x: np.einsum("...ji,...j->...i", rot, x)  # noqa: E731  R^T x
    finger_b = to_body(r, arm)
    finger_vb = to_body(r, finger_velocity - v - np.cross(w, arm))
    # push direction against the start frame's horizontal normal that points along the push
    n0 = r[:, 0, :, 1].copy()  # [N, 3] body y at frame 0
    n0[:, 2] = 0.0
    n0 /= np.maximum(np.linalg.norm(n0, axis=-1, keepdims=True), 1e-12)
    d = np.asarray(push_direction, np.float64)
    n0 *= np.where(np.einsum("nk,nk->n", n0, d) < 0, -1.0, 1.0)[:, None]
    angle = np.arctan2(n0[:, 0] * d[:, 1] - n0[:, 1] * d[:, 0], np.einsum("nk,nk->n", n0, d))
    tilt_rate = -np.einsum("...k,...k->...", w, r[..., :, 0])
    contact = flap_distance(finger_b, scene) - scene.finger_radius
    r0 = r[:, :1]  # [N, 1, 3, 3]
    disp = to_body(r0, p - p[:, :1])
    dyaw = np.angle(np.exp(1j * (poses[..., 5] - poses[:, :1, 5])))
    flap_v0 = to_body(r0, v)
    n, f = poses.shape[:2]
    return np.concatenate(
        [
            finger_b,
            finger_vb,
            np.broadcast_to(angle[:, None, None], (n, f, 1)),
            tilt_rate[..., None],
            contact[..., None],
            disp,
            dyaw[..., None],
            flap_v0,
            w[..., 2:3],
        ],
        axis=-1,
    )


def planned_advance(
    actions: Actions, scene: SceneConfig, push: PushConfig, steps: int, samples: int = 400
) -> tuple[np.ndarray, np.ndarray]:
    """How far the commanded push has gone past its first touch of the polyflap, at the end of
    each step: a function of the action and the scene alone, known before the push starts.

    The ball target moves along its line (``push_lines``) by ``s(τ) = distance · min(τ /
    duration, 1)``; ``s_c`` is the first path length at which the ball would touch the polyflap
    standing at its start pose (``SceneConfig.position``, ``yaw_deg``), found on ``samples``
    points of the line and interpolated linearly between the last free and the first touching
    one. Returns (advance float [N, steps], m: ``s((k+1) · sample_period) - s_c``, < 0 before
    the touch, -inf for a line that never touches; moving bool [N, steps]: the target still
    moves during step k).
    """
    from mjx_polyflap._actions import push_lines

    lines = push_lines(scene, push, actions)
    tau = (np.arange(steps) + 1) * push.sample_period  # [steps], end of step k
    frac = np.minimum(tau[None, :] / lines["duration"][:, None], 1.0)  # [N, steps]
    s = np.linspace(0.0, push.distance, samples + 1)  # [S]
    pts = lines["start"][:, None, :] + lines["direction"][:, None, :] * s[None, :, None]
    r0 = rpy_to_matrix(np.array([0.0, 0.0, np.radians(scene.yaw_deg)]))  # the start pose
    body = (pts - np.asarray(scene.position)) @ r0  # R_0^T (p - p_0): the start body frame
    gap = flap_distance(body, scene) - scene.finger_radius  # [N, S]
    touches = gap <= 0.0
    first = np.argmax(touches, axis=1)  # [N]
    rows = np.arange(len(first))
    before = np.maximum(first - 1, 0)
    g0, g1 = gap[rows, before], gap[rows, first]
    w = np.where(first > 0, g0 / np.maximum(g0 - g1, 1e-12), 0.0)  # fraction past `before`
    s_c = np.where(touches.any(axis=1), s[before] + w * (s[first] - s[before]), np.inf)
    advance = frac * push.distance - s_c[:, None]
    moving = tau[None, :] <= lines["duration"][:, None] + 1e-9
    return advance, moving
