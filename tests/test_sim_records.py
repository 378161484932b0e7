"""Scene geometry, push lines, pose/tilt convention, labels and input encoding (pure NumPy), each
against a slow reference."""

import math

import mujoco
import numpy as np
import pytest

import mjx_polyflap as mp
from mjx_polyflap import _records as rec
from mjx_polyflap._actions import decode_position, finger_position
from mjx_polyflap._native import initial_state
from tests._sim_util import position_code


def test_scene_bodies_and_contacts():
    m = mp.build_model(mp.SceneConfig())
    assert m.body("polyflap").jntnum[0] == 1 and m.body("finger").mocapid[0] == 0
    assert math.isclose(m.body("polyflap").mass[0], 0.03, rel_tol=1e-9)
    assert m.opt.iterations == 8 and m.opt.ls_iterations == 16
    # The finger collides with the flaps but not with the table.
    finger, table = m.geom("finger_ball"), m.geom("table")
    flap = m.geom("lying_flap")

    def collides(a, b):
        return bool((a.contype & b.conaffinity) or (b.contype & a.conaffinity))

    assert collides(finger, flap) and collides(flap, table) and not collides(finger, table)
    assert '<body name="arm"' in mp.build_mjcf(mp.SceneConfig(), arm_xml='<body name="arm"/>')


@pytest.mark.parametrize("fold", [90.0, 110.0, 120.0])
def test_polyflap_rests_on_table_and_finger_starts_clear(fold):
    scene = mp.SceneConfig(fold_angle_deg=fold)
    m = mp.build_model(scene)
    acts = mp.select_actions(mp.ActionConfig(speeds=(0,), angles=(60, 90, 120)))
    lines = mp.push_lines(scene, mp.PushConfig(), acts)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    # Lowest point of the polyflap touches z = 0 (no initial penetration, no drop).
    lows = []
    for g in ("lying_flap", "standing_flap"):
        gid = m.geom(g).id
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        pts = d.geom_xpos[gid] + (corners * m.geom_size[gid]) @ d.geom_xmat[gid].reshape(3, 3).T
        lows.append(pts[:, 2].min())
    assert abs(min(lows)) < 1e-9
    for s in lines["start"]:
        _, _ = initial_state(m, s)
        d.mocap_pos[0] = s
        mujoco.mj_forward(m, d)
        fid = m.geom("finger_ball").id
        dists = [
            mujoco.mj_geomDistance(m, d, fid, m.geom(g).id, 0.1, None)
            for g in ("lying_flap", "standing_flap")
        ]
        assert min(dists) > 1e-3, (s, dists)


def test_start_positions_and_push_directions():
    scene, push = mp.SceneConfig(), mp.PushConfig()
    acts = mp.Actions.from_list([(p, 0, 90) for p in range(18)] + [(4, 0, 60), (4, 0, 120)])
    lines = mp.push_lines(scene, push, acts)
    side, height, back = decode_position(acts.start_position)
    assert position_code(front=False, height=2, side=1) == 16
    np.testing.assert_allclose(lines["start"][:18, 0], 0.2 + (side[:18] - 1) * 0.06)
    np.testing.assert_allclose(lines["start"][:18, 1], 0.2 + np.where(back[:18], 0.05, -0.05))
    np.testing.assert_allclose(lines["start"][:18, 2], np.array([0.02, 0.05, 0.09])[height[:18]])
    # Θ = 90° pushes along the flap normal, towards the flap; ±30° rotate it about z.
    np.testing.assert_allclose(lines["direction"][4], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(lines["direction"][13], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(
        lines["direction"][18], [math.sin(math.pi / 6), math.cos(math.pi / 6), 0], atol=1e-12
    )
    np.testing.assert_allclose(
        lines["direction"][19], [-math.sin(math.pi / 6), math.cos(math.pi / 6), 0], atol=1e-12
    )
    np.testing.assert_allclose(lines["duration"], 5.0)
    end = finger_position(lines["start"][4], lines["direction"][4], 5.0, 0.2, np.array(7.0))
    np.testing.assert_allclose(end, lines["start"][4] + [0, 0.2, 0])
    mid = finger_position(lines["start"][4], lines["direction"][4], 5.0, 0.2, np.array(2.5))
    np.testing.assert_allclose(mid, lines["start"][4] + [0, 0.1, 0])


def test_rpy_convention_roundtrip():
    rng = np.random.default_rng(0)
    rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3))
    mats = rec.rpy_to_matrix(rpy)
    np.testing.assert_allclose(rec.matrix_to_rpy(mats), rpy, atol=1e-9)
    quat = np.empty((50, 4))
    for i, r in enumerate(mats):
        mujoco.mju_mat2Quat(quat[i], r.reshape(-1))
    np.testing.assert_allclose(rec.quat_to_matrix(quat), mats, atol=1e-9)
    pose = rec.poses_from_qpos(np.concatenate([np.ones((50, 3)), quat], -1))
    np.testing.assert_allclose(pose[:, 3:], rpy, atol=1e-9)


def test_tilt_sign_falling_over_is_positive():
    def q_about_x(angle):  # rotation about the fold line (body x)
        return np.array([0, 0, 0, math.cos(angle / 2), math.sin(angle / 2), 0, 0])

    # Falling over (front push): the standing flap (+z) rotates towards +y, i.e. -angle about x.
    assert rec.tilt_from_qpos(q_about_x(-0.3)) == pytest.approx(0.3)
    assert rec.tilt_from_qpos(q_about_x(0.2)) == pytest.approx(-0.2)
    assert rec.tilt_from_qpos(q_about_x(0.0)) == pytest.approx(0.0)
    # Yaw alone is no tilt.
    yaw = np.array([0, 0, 0, math.cos(0.6), 0, 0, math.sin(0.6)])
    assert rec.tilt_from_qpos(yaw) == pytest.approx(0.0, abs=1e-12)


def _labels_reference(tilt, pos, axis, length, cfg):
    out = np.full((tilt.shape[0], tilt.shape[1] - 1), np.nan)
    for i in range(tilt.shape[0]):
        for t in range(length[i]):
            dth = tilt[i, t + 1] - tilt[i, t]
            dp = float(np.dot(pos[i, t + 1] - pos[i, t], axis[i]))
            if dth > cfg.tilt_threshold:
                out[i, t] = 1.0
            elif dth < -cfg.tilt_threshold:
                out[i, t] = -1.0
            elif dp > cfg.move_threshold:
                out[i, t] = 0.5
            elif dp < -cfg.move_threshold:
                out[i, t] = -0.5
            else:
                out[i, t] = 0.0
    return out


def test_labels_and_outcomes_against_reference():
    rng = np.random.default_rng(1)
    n, f = 6, 12
    tilt = np.cumsum(rng.choice([0.0, 0.004, 0.01, -0.01], size=(n, f)), axis=1)
    pos = np.cumsum(rng.choice([0.0, 2e-6, -2e-6, 5e-7], size=(n, f, 3)), axis=1)
    axis = np.tile([0.0, 1.0, 0.0], (n, 1))
    length = np.array([11, 11, 5, 8, 11, 3])
    cfg = mp.LabelConfig()
    y = rec.output_labels(tilt, pos, axis, length, cfg)
    np.testing.assert_array_equal(y, _labels_reference(tilt, pos, axis, length, cfg))
    sym = rec.label_symbols(y)
    assert ((sym == -1) == np.isnan(y)).all()
    ok = ~np.isnan(y)
    np.testing.assert_array_equal(np.asarray(mp.LABELS)[sym[ok]], y[ok])
    # outcomes
    t = np.zeros((4, 5))
    p = np.zeros((4, 5, 3))
    t[1, 2] = 1.6  # flipped
    t[2, 3] = -0.2  # tilted back
    p[3, 2:, 1] = 0.01  # slid
    assert rec.outcome_classes(t, p, np.full(4, 4), cfg).tolist() == [0, 3, 2, 1]


def test_input_encoding_stable_and_unique():
    push = mp.PushConfig()
    grid = mp.select_actions(mp.ActionConfig())
    fps = np.asarray(rec.frames_per_speed(push))
    assert fps.tolist() == [60, 50, 40]
    length = fps[grid.speed]
    full, n_sym = mp.encode_inputs(grid, length, mp.EncodingConfig(), push)
    assert n_sym == 18 * 3 * 61 * 60 and full.shape == (3294, 60)
    codes = full[full >= 0]
    assert len(np.unique(codes)) == codes.size and codes.max() < n_sym  # injective
    # Same (action, t) -> same code in another dataset (a sub-selection).
    sub = grid[np.array([5, 700, 3000])]
    part, n2 = mp.encode_inputs(sub, fps[sub.speed], mp.EncodingConfig(), push)
    assert n2 == n_sym
    np.testing.assert_array_equal(part, full[[5, 700, 3000]])
    # mixed radix reference for one entry
    p, s, a = sub[1]
    assert part[1, 7] == ((p * 3 + s) * 61 + (a - 60)) * 60 + 7
    binned, nb = mp.encode_inputs(
        sub, fps[sub.speed], mp.EncodingConfig(position=False, angle="bin", angle_bin_deg=10), push
    )
    assert nb == 3 * 7 * 60 and binned[1, 7] == (s * 7 + (a - 60) // 10) * 60 + 7
    none, nn = mp.encode_inputs(
        sub, fps[sub.speed], mp.EncodingConfig(position=False, speed=False, angle="none"), push
    )
    assert nn == 60 and none[0, :3].tolist() == [0, 1, 2]
    l2 = fps[sub.speed[2]]
    assert (none[2, l2:] == -1).all() and (none[2, :l2] >= 0).all()


def test_motor_features_normalised():
    scene, push = mp.SceneConfig(), mp.PushConfig()
    acts = mp.select_actions(mp.ActionConfig(mode="sample", n=50, seed=0))
    m = rec.motor_features(acts, mp.push_lines(scene, push, acts))
    assert m.shape == (50, 5)
    np.testing.assert_allclose(m.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(m.std(0), 1, atol=1e-12)
