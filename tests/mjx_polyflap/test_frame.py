"""The polyflap-frame state components ("rel.*"): geometry on hand-built poses, contact distance,
invariance to moving the whole scene, and their wiring into the dataset."""

from __future__ import annotations

import math

import numpy as np
import pytest

import mjx_polyflap as mp
from mjx_polyflap import _frame, _records, _scene
from tests.mjx_polyflap._sim_util import short_native

SCENE = mp.SceneConfig()
COL = {name: j for j, name in enumerate(_frame.RELATIVE)}


def _rz(deg: float) -> np.ndarray:
    return _records.rpy_to_matrix(np.array([0.0, 0.0, math.radians(deg)]))


def _one_frame(flap_pose, body_point, *, flap_v=(0, 0, 0, 0, 0, 0), finger_v=(0, 0, 0)):
    """relative_state of one push, 2 frames (frame 0 = frame 1) with the finger at ``body_point``
    of the flap (its body frame) and a push along the flap's +y normal."""
    pose = np.asarray(flap_pose, np.float64)
    r = _records.rpy_to_matrix(pose[3:6])
    finger = pose[:3] + r @ np.asarray(body_point, np.float64)
    rep = lambda x: np.broadcast_to(np.asarray(x, np.float64), (1, 2, len(x))).copy()  # noqa: E731
    return _frame.relative_state(
        rep(pose), rep(flap_v), rep(finger), rep(finger_v), r[:, 1][None, :], SCENE
    )[0, 1]


def test_finger_in_a_yawed_flap_frame_is_its_body_point():
    point = (0.03, -0.04, 0.05)
    rel = _one_frame((0.3, -0.1, 0.0, 0.0, 0.0, math.radians(30.0)), point)
    np.testing.assert_allclose(rel[[COL["finger_x"], COL["finger_y"], COL["finger_z"]]], point)
    assert abs(rel[COL["push_angle"]]) < 1e-12  # pushed square on along the normal


def test_finger_riding_on_a_spinning_sliding_flap_has_zero_relative_velocity():
    pose = (0.2, 0.1, 0.0, 0.0, 0.0, math.radians(-50.0))
    point = np.array([0.02, -0.03, 0.04])
    v, w = np.array([0.05, -0.02, 0.0]), np.array([0.0, 0.0, 1.5])
    arm = _records.rpy_to_matrix(np.asarray(pose[3:]))[..., :, :] @ point
    rel = _one_frame(pose, point, flap_v=(*v, *w), finger_v=v + np.cross(w, arm))
    np.testing.assert_allclose(
        rel[[COL["finger_vx"], COL["finger_vy"], COL["finger_vz"]]], 0.0, atol=1e-12
    )
    assert rel[COL["yaw_rate"]] == pytest.approx(1.5)
    # the flap's own velocity, in its start frame (the same frame here): R^T v
    r = _rz(-50.0)
    np.testing.assert_allclose(rel[[COL["flap_vx"], COL["flap_vy"], COL["flap_vz"]]], r.T @ v)


def test_tilt_rate_is_the_rotation_that_lifts_the_lying_flap():
    # a rotation about -x (the fold line) lifts the lying flap (body -y): tilt grows
    rel = _one_frame((0.2, 0.2, 0.0, 0.0, 0.0, 0.0), (0, -0.05, 0.05), flap_v=(0, 0, 0, -2.0, 0, 0))
    assert rel[COL["tilt_rate"]] == pytest.approx(2.0)


def test_contact_is_zero_for_a_ball_touching_the_flap_and_negative_inside():
    g = _scene.flap_geometry(SCENE)
    face = g["stand_pos"][1] - g["stand_half"][1]  # the standing flap's front face (body y)
    radius = SCENE.finger_radius
    for depth in (0.0, 0.001):
        rel = _one_frame((0.2, 0.2, 0.0, 0.0, 0.0, 0.7), (0.01, face - radius + depth, 0.05))
        assert rel[COL["contact"]] == pytest.approx(-depth, abs=1e-12)
    # resting on the lying flap's top face, 2 cm from the fold
    top = g["lying_pos"][2] + g["lying_half"][2]
    rel = _one_frame((0.2, 0.2, 0.0, 0.0, 0.0, 0.7), (0.0, -0.02, top + radius))
    assert rel[COL["contact"]] == pytest.approx(0.0, abs=1e-12)
    # 1 cm clear of the standing flap's back face
    back = g["stand_pos"][1] + g["stand_half"][1]
    rel = _one_frame((0.2, 0.2, 0.0, 0.0, 0.0, 0.0), (0.0, back + radius + 0.01, 0.05))
    assert rel[COL["contact"]] == pytest.approx(0.01, abs=1e-12)


def test_displacement_is_in_the_start_frame_and_yaw_change_wraps():
    start = np.array([0.2, 0.2, 0.0, 0.0, 0.0, math.radians(170.0)])
    moved = start.copy()
    moved[:3] += _rz(170.0) @ np.array([0.01, -0.02, 0.0])  # 1 cm along the fold, 2 cm back
    moved[5] = math.radians(-170.0)  # turned on by 20 deg across the ±180 seam
    poses = np.stack([start, moved])[None]
    zeros = np.zeros((1, 2, 6))
    finger = poses[..., :3] + 0.1
    rel = _frame.relative_state(
        poses, zeros, finger, zeros[..., :3], np.array([[0.0, 1.0, 0.0]]), SCENE
    )[0]
    np.testing.assert_allclose(
        rel[1, [COL["dx"], COL["dy"], COL["dz"]]], (0.01, -0.02, 0.0), atol=1e-12
    )
    assert rel[1, COL["dyaw"]] == pytest.approx(math.radians(20.0))
    np.testing.assert_allclose(
        rel[0, [COL["dx"], COL["dy"], COL["dz"], COL["dyaw"]]], 0.0, atol=1e-15
    )


def _moved(ds: mp.Dataset, deg: float, shift) -> tuple:
    """The recorded arrays of ``ds`` with the whole scene turned by ``deg`` about the vertical
    through the arm's base and then shifted by ``shift`` (m)."""
    r = _rz(deg)
    turn = lambda x: x @ r.T  # noqa: E731  world vectors [..., 3]
    flap_r = np.einsum("ij,nfjk->nfik", r, _records.rpy_to_matrix(ds.poses[..., 3:6]))
    poses = np.concatenate([turn(ds.poses[..., :3]) + shift, _records.matrix_to_rpy(flap_r)], -1)
    flap_v = np.concatenate([turn(ds.flap_velocity[..., :3]), turn(ds.flap_velocity[..., 3:])], -1)
    direction = mp.push_lines(ds.config.scene, ds.config.push, ds.actions)["direction"]
    return (
        poses,
        flap_v,
        turn(ds.finger[..., :3]) + shift,
        turn(ds.finger_velocity),
        turn(direction),
    )


def test_components_do_not_change_when_the_whole_scene_turns_and_moves():
    ds = short_native()
    base = ds.relative
    for deg, shift in ((37.0, (0.0, 0.0, 0.0)), (-120.0, (0.3, -0.5, 0.0)), (180.0, (1, 2, 0))):
        moved = _frame.relative_state(*_moved(ds, deg, np.asarray(shift, float)), ds.config.scene)
        np.testing.assert_allclose(moved, base, atol=1e-9, err_msg=f"turned {deg} deg")
    # a world-frame component does change (the test would see a frame mix-up)
    poses = _moved(ds, 37.0, np.zeros(3))[0]
    assert np.abs(poses[..., 0] - ds.component("flap.x")).max() > 0.05


def test_dataset_components_name_every_column_with_unit_and_frame():
    ds = short_native()
    names, units = mp.COLUMNS["relative"]
    assert names == tuple(_frame.RELATIVE) and all(units)
    assert {n for n in mp.COMPONENTS if n.startswith("rel.")} == {f"rel.{n}" for n in names} | {
        "rel.tilt"
    }
    for j, n in enumerate(names):
        np.testing.assert_array_equal(ds.component(f"rel.{n}"), ds.relative[..., j])
        assert ds.metadata["relative_frames"][n]
    np.testing.assert_array_equal(ds.component("rel.tilt"), ds.tilt)
    assert ds.relative.shape == (*ds.poses.shape[:2], len(names))
    # constant in a push; the finger starts clear of the flap, 5 cm from the standing flap's plane
    angle = ds.component("rel.push_angle")
    assert (angle == angle[:, :1]).all() and (np.abs(angle) < math.pi / 2).all()
    assert (ds.component("rel.contact")[:, 0] > 0).all()
    np.testing.assert_allclose(np.abs(ds.component("rel.finger_y")[:, 0]), 0.05, atol=1e-6)
