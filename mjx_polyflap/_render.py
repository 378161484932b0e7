"""Offscreen pictures of the push scene: Katana arm posed by IK, finger ball, polyflap.

Render the scene to PNG at chosen frames and a short
animation (GIF) of one push, offscreen with ``MUJOCO_GL=egl``. The render
model is the simulation scene (``_scene.build_mjcf``) with the visual Katana
of ``_katana.arm_xml()`` inserted; every frame sets

* the polyflap's free joint from ``dataset.poses[i, k]`` (x, y, z, roll, pitch,
  yaw with R = Rz(yaw) Ry(pitch) Rx(roll), the convention of ``_labels``),
* the simulated finger ball (its slide joints, and its weld target) at
  ``dataset.finger[i, k, :3]``,
* the arm joints from ``dataset.joints[i, k]`` (the IK solution; the arm's own
  ball is hidden so the simulated ball is what is seen; a wrong IK shows as the
  finger rod missing the ball).

Nothing is simulated here: pictures show recorded states only.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen; must precede the first `import mujoco`

import mujoco
import numpy as np
from mujoco.rendering.classic import gl_context as _gl_context
from PIL import Image, ImageDraw

from mjx_polyflap import _katana

if _gl_context._MUJOCO_GL == "" and os.environ["MUJOCO_GL"] == "egl":
    # mujoco was imported (by another module) before MUJOCO_GL was set, so it chose GLFW,
    # which needs an X display. Use EGL as the setdefault above intended: Renderer looks the
    # context class up on this module when it is constructed.
    try:
        from mujoco.egl import GLContext as _EGLContext
    except (ImportError, OSError):  # no EGL here: keep MuJoCo's choice, Renderer will say why
        pass
    else:
        _gl_context.GLContext = _EGLContext

__all__ = [
    "DEFAULT_CAMERA",
    "render_animation",
    "render_frame",
    "render_frames",
    "render_images",
    "render_pose",
]

# Free camera that frames the arm (base at the origin, shoulder 0.2 m up) and the
# polyflap at (0.2, 0.2, 0): the arm's plane is seen almost side-on, the lying flap from above.
DEFAULT_CAMERA = {
    "lookat": (0.18, 0.14, 0.1),  # m
    "distance": 0.8,  # m
    "azimuth": -65.0,  # deg, about +z from +x
    "elevation": -28.0,  # deg
}
_MAX_SIZE = 4096  # px, offscreen buffer limit we allow


@functools.lru_cache(maxsize=4)
def _render_model(scene) -> mujoco.MjModel:
    """Compiled render model for a ``SceneConfig`` (scene + visual arm), cached."""
    from mjx_polyflap import _scene

    model = _scene.build_model(scene, arm_xml=_katana.arm_xml())
    ball = model.geom("katana_finger_ball_geom").id
    model.geom_rgba[ball, 3] = 0.0  # show the simulated ball, not the arm's copy
    model.vis.headlight.ambient[:] = 0.25  # the scene's two lights leave the arm's far side black
    model.vis.headlight.diffuse[:] = 0.35
    return model


def _camera(model: mujoco.MjModel, camera) -> mujoco.MjvCamera | str:
    if isinstance(camera, str):
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise ValueError(f"camera={camera!r}: the render model has no camera of that name")
        return camera
    spec = dict(DEFAULT_CAMERA)
    if camera is not None:
        if not isinstance(camera, Mapping):
            raise ValueError(f"camera={camera!r}: must be None, a camera name or a mapping")
        unknown = set(camera) - set(spec)
        if unknown:
            raise ValueError(f"camera keys {sorted(unknown)} unknown; allowed {sorted(spec)}")
        spec.update(camera)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = np.asarray(spec["lookat"], np.float64)
    cam.distance = float(spec["distance"])
    cam.azimuth = float(spec["azimuth"])
    cam.elevation = float(spec["elevation"])
    return cam


def _check_size(width: int, height: int) -> None:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 16 <= v <= _MAX_SIZE:
            raise ValueError(f"{name}={v!r}: must be an int in [16, {_MAX_SIZE}] (pixels)")


def _set_state(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    polyflap_pose: np.ndarray,
    joints: np.ndarray,
    finger_pos: np.ndarray,
) -> None:
    """Write one recorded state into ``data`` and run kinematics."""
    from mjx_polyflap._labels import rpy_to_matrix
    from mjx_polyflap._scene import FINGER_JOINTS, POLYFLAP_BODY, TARGET_BODY

    pose = np.asarray(polyflap_pose, np.float64)
    q = np.asarray(joints, np.float64)
    f = np.asarray(finger_pos, np.float64)
    for name, v, n in (
        ("polyflap_pose", pose, 6),
        ("joints", q, _katana.N_JOINTS),
        ("finger_pos", f, 3),
    ):
        if v.shape != (n,):
            raise ValueError(f"{name}: shape {v.shape}, expected ({n},)")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name}: non-finite values {v.tolist()}")
    adr = model.joint(POLYFLAP_BODY).qposadr[0]
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, rpy_to_matrix(pose[3:6]).reshape(9))
    data.qpos[adr : adr + 3] = pose[:3]
    data.qpos[adr + 3 : adr + 7] = quat
    data.qpos[_katana.arm_qpos_adr(model)] = q
    ball = model.jnt_qposadr[model.joint(FINGER_JOINTS[0]).id]
    data.qpos[ball : ball + 3] = f  # the slides' qpos is the ball centre (world)
    data.mocap_pos[model.body(TARGET_BODY).mocapid[0]] = f
    mujoco.mj_kinematics(model, data)


def _render_states(scene, states, *, width, height, camera, captions=None) -> np.ndarray:
    """Render [(pose [6], joints [5], finger [3]), ...] -> uint8 [F, height, width, 3]."""
    _check_size(width, height)
    model = _render_model(scene)
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    data = mujoco.MjData(model)
    cam = _camera(model, camera)
    out = np.empty((len(states), height, width, 3), np.uint8)
    renderer = mujoco.Renderer(model, height=height, width=width)
    try:
        for k, (pose, q, f) in enumerate(states):
            _set_state(model, data, pose, q, f)
            renderer.update_scene(data, camera=cam)
            out[k] = renderer.render()
    finally:
        renderer.close()
    if captions is not None:
        for k, text in enumerate(captions):
            img = Image.fromarray(out[k])
            draw = ImageDraw.Draw(img)
            box = draw.textbbox((8, 6), text)
            draw.rectangle((box[0] - 4, box[1] - 3, box[2] + 4, box[3] + 3), fill=(235, 235, 230))
            draw.text((8, 6), text, fill=(15, 15, 15))
            out[k] = np.asarray(img)
    return out


def _save_png(image: np.ndarray, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(image).save(path, format="PNG")
    return path


def render_pose(
    scene_config,
    polyflap_pose,
    joints,
    finger_pos,
    path,
    *,
    width: int = 640,
    height: int = 480,
    camera=None,
) -> Path:
    """One PNG of the scene in a given state, without a dataset.

    Args:
      scene_config: ``SceneConfig`` (fold angle, sizes, ... of the polyflap), or a
        ``ScenarioConfig`` (its ``scene`` is used).
      polyflap_pose: [6] x, y, z (m), roll, pitch, yaw (rad) of the polyflap body.
      joints: [5] Katana joint angles J1..J5 (rad), e.g. from ``solve_ik``.
      finger_pos: [3] ball centre (m).
      path: output PNG file (parent folders are created).
      width, height: pixels. camera: None (``DEFAULT_CAMERA``), a mapping overriding
        some of its keys, or the name of a camera in the model (e.g. "overview").

    Returns:
      the written path.
    """
    scene = getattr(scene_config, "scene", scene_config)
    img = _render_states(
        scene,
        [(polyflap_pose, joints, finger_pos)],
        width=width,
        height=height,
        camera=camera,
    )
    return _save_png(img[0], path)


def _check_push_index(dataset, push_index) -> None:
    n = int(np.asarray(dataset.length).shape[0])
    if isinstance(push_index, bool) or not isinstance(push_index, (int, np.integer)):
        raise ValueError(f"push_index={push_index!r}: must be an int in [0, {n - 1}]")
    if not 0 <= push_index < n:
        raise ValueError(f"push_index={push_index}: out of range; allowed [0, {n - 1}]")


def _push_states(config, dataset, push_index: int, frame_indices: Sequence[int]):
    _check_push_index(dataset, push_index)
    last = int(dataset.length[push_index])  # frames 0..T_i
    states, captions = [], []
    period = float(config.push.sample_period)
    action = dataset.actions[push_index] if hasattr(dataset, "actions") else None
    for k in frame_indices:
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise ValueError(f"frame_index={k!r}: must be an int in [0, {last}]")
        if not 0 <= k <= last:
            raise ValueError(
                f"frame_index={k}: out of range for push {push_index}; allowed [0, {last}]"
            )
        states.append(
            (
                dataset.poses[push_index, k],
                dataset.joints[push_index, k],
                dataset.finger[push_index, k, :3],
            )
        )
        label = f"t = {k * period:.2f} s   push {push_index}"
        if action is not None:
            label += f" (pos {action[0]}, speed {action[1]}, angle {action[2]} deg)"
        captions.append(label)
    return states, captions


def render_images(
    config,
    dataset,
    push_index: int,
    frame_indices: Sequence[int],
    *,
    width: int = 640,
    height: int = 480,
    camera=None,
    caption: bool = True,
) -> np.ndarray:
    """Pictures of recorded frames of one push: uint8 [len(frame_indices), height, width, 3].

    ``config``: the ``mp.ScenarioConfig`` the dataset was simulated with (its ``scene``
    and ``push.sample_period``); ``dataset``: ``mp.Dataset`` (``poses``,
    ``joints``, ``finger``, ``length``, ``actions``). Frame k of push i is the
    state at t = k * sample_period, k in [0, length[i]]. ``caption`` writes push,
    action and time in the top-left corner.
    """
    states, captions = _push_states(config, dataset, push_index, list(frame_indices))
    return _render_states(
        config.scene,
        states,
        width=width,
        height=height,
        camera=camera,
        captions=captions if caption else None,
    )


def render_frame(
    config,
    dataset,
    push_index: int,
    frame_index: int,
    path,
    *,
    width: int = 640,
    height: int = 480,
    camera=None,
    caption: bool = True,
) -> Path:
    """PNG of frame ``frame_index`` of push ``push_index`` (see ``render_images``); -> path."""
    img = render_images(
        config,
        dataset,
        push_index,
        [frame_index],
        width=width,
        height=height,
        camera=camera,
        caption=caption,
    )
    return _save_png(img[0], path)


def render_frames(
    config,
    dataset,
    push_index: int,
    frame_indices: Sequence[int],
    directory,
    *,
    width: int = 640,
    height: int = 480,
    camera=None,
    caption: bool = True,
    prefix: str = "push",
) -> list[Path]:
    """PNGs ``{prefix}{push:05d}_frame{k:04d}.png`` in ``directory`` for several frames (one
    renderer for all); -> the written paths, in the order of ``frame_indices``."""
    frame_indices = list(frame_indices)
    imgs = render_images(
        config,
        dataset,
        push_index,
        frame_indices,
        width=width,
        height=height,
        camera=camera,
        caption=caption,
    )
    directory = Path(directory)
    return [
        _save_png(img, directory / f"{prefix}{push_index:05d}_frame{k:04d}.png")
        for img, k in zip(imgs, frame_indices, strict=True)
    ]


def render_animation(
    config,
    dataset,
    push_index: int,
    path,
    *,
    fps: float = 10,
    width: int = 480,
    height: int = 360,
    camera=None,
) -> Path:
    """Animated GIF of every recorded frame 0..length[i] of one push (looping).

    Each frame is captioned with its time and carries a progress bar along its
    bottom edge, so consecutive frames differ (the GIF writer merges identical
    frames into one longer frame, which would hide the frame count of a
    resting polyflap). ``fps``: frames per second of playback (10 = real time at
    the default 0.1 s sample period). Returns the written path (suffix ``.gif``).
    """
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"path={str(path)!r}: animations are written as GIF; use a .gif suffix")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0.1 <= fps <= 100:
        raise ValueError(f"fps={fps!r}: must be a number in [0.1, 100] (frames per second)")
    _check_push_index(dataset, push_index)
    n_frames = int(dataset.length[push_index]) + 1
    imgs = render_images(
        config, dataset, push_index, range(n_frames), width=width, height=height, camera=camera
    )
    for k in range(n_frames):  # progress bar: 3 px, frame k fills (k + 1) / n of the width
        imgs[k, -3:, : max(1, round(width * (k + 1) / n_frames))] = (240, 140, 30)
    frames = [Image.fromarray(im) for im in imgs]
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=frames[1:],
        duration=round(1000.0 / fps),
        loop=0,
    )
    return path


def render_poses(
    scene_config,
    states: Sequence[tuple],
    *,
    width: int = 160,
    height: int = 120,
    camera=None,
    captions: Sequence[str] | None = None,
) -> np.ndarray:
    """Pictures of several given scene states with one renderer: uint8 [K, height, width, 3].

    ``states``: K tuples (polyflap_pose [6] m / rad, joints [5] rad, finger_pos [3] m), as for
    :func:`render_pose` (which writes one of them as a PNG); ``captions``: optional K strings
    written in each picture's top-left corner. For pictures of states that were never recorded
    as such (e.g. an extracted automaton's model vectors), many at a time.
    """
    scene = getattr(scene_config, "scene", scene_config)
    if captions is not None and len(captions) != len(states):
        raise ValueError(f"captions: {len(captions)} given for {len(states)} states")
    return _render_states(
        scene, list(states), width=width, height=height, camera=camera, captions=captions
    )
