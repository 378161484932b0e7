"""Shared helpers of the ARM tests: the arm-only MuJoCo model, the grid's finger paths, and a
slow reference for the IK's "finger as vertical as the limits allow"."""

from __future__ import annotations

import functools
import itertools
import math

import mujoco
import numpy as np

from mjx_polyflap import _katana


@functools.cache
def arm_model() -> mujoco.MjModel:
    """The arm alone (radian compiler), for FK checks against MuJoCo."""
    xml = f'<mujoco><compiler angle="radian"/><worldbody>{_katana.arm_xml()}</worldbody></mujoco>'
    return mujoco.MjModel.from_xml_string(xml)


def mujoco_finger(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's ball centre [3] and flange->ball unit axis [3] for joints q [5]."""
    model = arm_model()
    data = mujoco.MjData(model)
    data.qpos[_katana.arm_qpos_adr(model)] = q
    mujoco.mj_kinematics(model, data)
    ball = data.xpos[model.body(_katana.FINGER_BODY).id].copy()
    flange = data.xpos[model.body("katana_wrist_link").id]
    return ball, (ball - flange) / _katana.FINGER_LENGTH


def grid_paths(n_points: int = 11) -> tuple[list[tuple[int, int, int]], np.ndarray]:
    """All 18 x 61 push lines (speed only changes timing, not the path) of the default scene,
    sampled at ``n_points`` evenly spaced points from start to end: (actions, float [1098, n, 3])."""
    from mjx_polyflap import _actions, _config

    scene, push = _config.SceneConfig(), _config.PushConfig()
    grid = list(itertools.product(range(18), [0], range(60, 121)))
    lines = _actions.push_lines(scene, push, _actions.Actions.from_list(grid))
    s = np.linspace(0.0, 1.0, n_points)
    pts = lines["start"][:, None, :] + lines["direction"][:, None, :] * (
        push.distance * s[None, :, None]
    )
    return grid, pts


def grid_frames() -> tuple[list[tuple[int, int, int]], np.ndarray]:
    """Ball-centre targets of every recorded frame of all 3,294 grid pushes of the default
    config, built like ``simulate`` does (frame k at t = k * sample_period on the line, clamped
    at its end during settling): (actions, float [3294, F+1, 3])."""
    from mjx_polyflap import _actions, _config

    scene, push = _config.SceneConfig(), _config.PushConfig()
    grid = list(itertools.product(range(18), range(3), range(60, 121)))
    lines = _actions.push_lines(scene, push, _actions.Actions.from_list(grid))
    n_frames = int(np.rint((max(push.durations) + push.settle) / push.sample_period))
    t = np.arange(n_frames + 1) * push.sample_period
    frac = np.minimum(t[None, :] / lines["duration"][:, None], 1.0)  # [N, F+1]
    pts = lines["start"][:, None, :] + lines["direction"][:, None, :] * (
        push.distance * frac[..., None]
    )
    return grid, pts


def reference_min_tilt(target: np.ndarray, n_phi: int = 3601) -> float:
    """Slow reference: the smallest finger tilt from vertical (rad) over all exact IK solutions.

    Scans the finger pitch phi over a dense grid; for each, the wrist point is fixed, the
    two-link (J2, J3) problem has at most two closed-form elbow solutions, J4 follows, and a
    solution counts if all joints are inside ``JOINT_LIMITS`` (J1 = target azimuth, or the
    azimuth + pi leaning back over the top). Returns inf if no phi works.
    """
    l2, l3, l4 = _katana.LINK_LENGTHS
    lf = l4 + _katana.FINGER_LENGTH
    lim = _katana.JOINT_LIMITS
    x, y, z = (float(v) for v in target)
    best = math.inf
    for back in (False, True):
        yaw = math.atan2(y, x) + (math.pi if back else 0.0)
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        if not lim[0, 0] <= yaw <= lim[0, 1]:
            continue
        r = math.hypot(x, y) * (-1.0 if back else 1.0)
        for phi in np.linspace(-math.pi, math.pi, n_phi):
            wr, wz = r - lf * math.cos(phi), z - _katana.BASE_HEIGHT - lf * math.sin(phi)
            d2 = wr * wr + wz * wz
            c3 = (d2 - l2 * l2 - l3 * l3) / (2 * l2 * l3)
            if abs(c3) > 1:
                continue
            for q3 in (math.acos(c3), -math.acos(c3)):
                q2 = math.atan2(wz, wr) - math.atan2(l3 * math.sin(q3), l2 + l3 * math.cos(q3))
                q4 = q2 + q3 - phi
                q = np.array([yaw, q2, q3, q4])
                q[1:] = (q[1:] + math.pi) % (2 * math.pi) - math.pi
                if np.all((q >= lim[:4, 0]) & (q <= lim[:4, 1])):
                    best = min(best, math.acos(min(1.0, max(-1.0, -math.sin(phi)))))
    return best


def kinematic_dataset(actions: list[tuple[int, int, int]], period: float = 0.1):
    """A Dataset-like record of pushes with the polyflap left at rest: the finger on its push
    line at every ``period``, the arm posed by ``solve_ik`` (for render tests that must not wait
    for a physics simulation). Fields: actions, length [N], poses [N, T+1, 6], finger
    [N, T+1, 6], joints [N, T+1, 5], ik_error [N, T+1]."""
    from types import SimpleNamespace

    from mjx_polyflap import _actions, _config, _ik

    scene, push = _config.SceneConfig(), _config.PushConfig()
    acts = _actions.Actions.from_list(actions)
    lines = _actions.push_lines(scene, push, acts)
    steps = np.rint((lines["duration"] + push.settle) / period).astype(np.int64)  # [N]
    t_max = int(steps.max())
    t = np.arange(t_max + 1) * period  # [T+1]
    frac = np.minimum(t[None, :] / lines["duration"][:, None], 1.0)  # [N, T+1]
    finger = np.zeros((len(acts), t_max + 1, 6))
    finger[..., :3] = lines["start"][:, None, :] + lines["direction"][:, None, :] * (
        push.distance * frac[..., None]
    )
    joints, err = _ik.solve_ik(finger[..., :3])
    poses = np.zeros((len(acts), t_max + 1, 6))
    poses[..., :3] = np.asarray(scene.position)
    poses[..., 5] = np.radians(scene.yaw_deg)
    return SimpleNamespace(
        actions=acts, length=steps, poses=poses, finger=finger, joints=joints, ik_error=err
    )
