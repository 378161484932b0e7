"""Scene geometry, push lines, pose/tilt convention, labels and input encoding (pure NumPy), each
against a slow reference."""

import math

import mujoco
import numpy as np
import pytest

import mjx_polyflap as mp
from mjx_polyflap import _frame as rec_frame
from mjx_polyflap import _labels as rec
from mjx_polyflap._actions import decode_position, finger_position
from mjx_polyflap._native import initial_state, initial_states
from tests.mjx_polyflap._sim_util import position_code


def test_scene_bodies_and_contacts():
    m = mp.build_model(mp.SceneConfig())
    assert m.body("polyflap").jntnum[0] == 1 and m.body("finger_target").mocapid[0] == 0
    assert m.body("finger").jntnum[0] == 3 and m.nq == 10 and m.nv == 9  # dynamic ball, 3 slides
    assert m.neq == 1 and m.eq_type[0] == mujoco.mjtEq.mjEQ_CONNECT
    assert math.isclose(m.body("polyflap").mass[0], 0.03, rel_tol=1e-9)
    assert m.opt.iterations == 16 and m.opt.ls_iterations == 4  # converged Newton (SceneConfig)
    # The finger collides with the flaps but not with the table.
    finger, table = m.geom("finger_ball"), m.geom("table")
    flap = m.geom("lying_flap")

    def collides(a, b):
        return bool((a.contype & b.conaffinity) or (b.contype & a.conaffinity))

    assert collides(finger, flap) and collides(flap, table) and not collides(finger, table)
    base = m.geom("arm_base")  # the robot's base stops the polyflap, not the ball
    assert collides(base, flap) and not collides(base, finger)
    assert "arm_base" not in mp.build_mjcf(mp.SceneConfig(arm_base=False))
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
        _, q0 = initial_state(m, s)
        np.testing.assert_array_equal(q0[7:10], s)  # the ball's slides hold its centre
        d.mocap_pos[0] = s
        d.qpos[7:10] = s
        mujoco.mj_forward(m, d)
        fid = m.geom("finger_ball").id
        dists = [
            mujoco.mj_geomDistance(m, d, fid, m.geom(g).id, 0.1, None)
            for g in ("lying_flap", "standing_flap")
        ]
        assert min(dists) > 1e-3, (s, dists)


def test_initial_states_batch_equals_one_by_one():
    """The batched initial states (one MjData, no mj_forward) are the bytes of the per-push
    ones: mj_forward changes nothing in the full-physics state."""
    m = mp.build_model(mp.SceneConfig(fold_angle_deg=120.0))
    starts = np.random.default_rng(0).uniform(-0.4, 0.4, (7, 3))
    one = np.stack([initial_state(m, s)[0] for s in starts])
    assert one.tobytes() == initial_states(m, starts).tobytes()


def test_base_penetration_skips_only_frames_that_cannot_touch():
    """The near-frame prefilter gives exactly the exhaustive depth over every sampled point,
    on poses scattered around the base (about 40 % of them inside it)."""
    from mjx_polyflap import _scene

    scene = mp.SceneConfig()
    rng = np.random.default_rng(3)
    r, ang = rng.uniform(0.0, 0.3, (6, 40)), rng.uniform(-np.pi, np.pi, (6, 40))
    poses = np.concatenate(
        [
            np.stack([r * np.cos(ang), r * np.sin(ang), rng.uniform(0, 0.05, r.shape)], -1),
            rng.uniform(-np.pi, np.pi, (6, 40, 3)),
        ],
        -1,
    )
    pts = poses[..., None, :3] + np.einsum(
        "nfij,pj->nfpi", rec.rpy_to_matrix(poses[..., 3:]), rec.flap_points(scene)
    )
    a, b = np.array(_scene.BASE_FROM_TO[:3]), np.array(_scene.BASE_FROM_TO[3:])
    s = np.clip(((pts - a) @ (b - a)) / ((b - a) @ (b - a)), 0.0, 1.0)
    dist = np.linalg.norm(pts - (a + s[..., None] * (b - a)), axis=-1)
    brute = np.maximum(_scene.BASE_RADIUS - dist, 0.0).max(axis=-1)
    got = rec.base_penetration(poses, scene)
    assert 0.2 < (brute > 0).mean() < 0.8
    np.testing.assert_array_equal(got, brute)


def test_start_positions_and_push_directions():
    scene, push = mp.SceneConfig(), mp.PushConfig()
    acts = mp.Actions.from_list([(p, 0, 90) for p in range(18)] + [(4, 0, 60), (4, 0, 120)])
    lines = mp.push_lines(scene, push, acts)
    side, height, back = decode_position(acts.start_position)
    assert position_code(front=False, height=2, side=1) == 16
    np.testing.assert_allclose(lines["start"][:18, 0], 0.2 + (side[:18] - 1) * 0.06)
    np.testing.assert_allclose(lines["start"][:18, 1], 0.2 + np.where(back[:18], 0.05, -0.05))
    np.testing.assert_allclose(lines["start"][:18, 2], np.array([0.02, 0.05, 0.09])[height[:18]])
    # Θ = 90° points at the standing flap's centre (0.2, 0.2) at a 90° fold, from every start
    # (the paper's convention), so side starts push diagonally; ±30° rotate it about z.
    to_centre = np.array([0.2, 0.2, 0.0]) - lines["start"][:18] * [1, 1, 0]
    to_centre /= np.linalg.norm(to_centre, axis=1, keepdims=True)
    np.testing.assert_allclose(lines["direction"][:18], to_centre, atol=1e-12)
    np.testing.assert_allclose(lines["direction"][4], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(lines["direction"][13], [0, -1, 0], atol=1e-12)
    side_dir = np.array([-0.06, 0.05, 0.0]) / math.hypot(0.06, 0.05)  # front right -> centre
    np.testing.assert_allclose(lines["direction"][5], side_dir, atol=1e-12)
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


@pytest.mark.parametrize("fold", [60.0, 120.0])
def test_direction_90_points_at_the_standing_flap_centre_at_any_fold(fold):
    scene = mp.SceneConfig(fold_angle_deg=fold, yaw_deg=30.0)
    acts = mp.Actions.from_list([(p, 1, 90) for p in range(18)])
    lines = mp.push_lines(scene, mp.PushConfig(), acts)
    m = mp.build_model(scene)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    centre = d.geom_xpos[m.geom("standing_flap").id]  # the box centre = the flap's centre
    to_centre = (centre - lines["start"]) * [1, 1, 0]
    to_centre /= np.linalg.norm(to_centre, axis=1, keepdims=True)
    np.testing.assert_allclose(lines["direction"], to_centre, atol=1e-9)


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


def _labels_reference(tilt, pos, axis, length, cfg, period):
    out = np.full((tilt.shape[0], tilt.shape[1] - 1), np.nan)
    for i in range(tilt.shape[0]):
        for t in range(length[i]):
            dth = tilt[i, t + 1] - tilt[i, t]
            dp = float(np.dot(pos[i, t + 1] - pos[i, t], axis[i]))
            if dth / period > cfg.tilt_rate:
                out[i, t] = 1.0
            elif dth / period < -cfg.tilt_rate:
                out[i, t] = -1.0
            elif dp / period > cfg.move_speed:
                out[i, t] = 0.5
            elif dp / period < -cfg.move_speed:
                out[i, t] = -0.5
            else:
                out[i, t] = 0.0
    return out


def test_labels_and_outcomes_against_reference():
    rng = np.random.default_rng(1)
    n, f = 6, 12
    tilt = np.cumsum(rng.choice([0.0, 0.004, 0.02, -0.02], size=(n, f)), axis=1)
    pos = np.cumsum(rng.choice([0.0, 5e-4, -5e-4, 1e-4], size=(n, f, 3)), axis=1)
    axis = np.tile([0.0, 1.0, 0.0], (n, 1))
    length = np.array([11, 11, 5, 8, 11, 3])
    cfg = mp.LabelConfig()
    y = rec.output_labels(tilt, pos, axis, length, cfg, 0.1)
    np.testing.assert_array_equal(y, _labels_reference(tilt, pos, axis, length, cfg, 0.1))
    assert set(np.unique(y[~np.isnan(y)]).tolist()) == set(mp.LABELS)
    # The thresholds are rates: the same motion sampled twice as often gets the same labels.
    y_fine = rec.output_labels(tilt[:, ::2] / 2, pos[:, ::2] / 2, axis, length // 2, cfg, 0.05)
    y_coarse = rec.output_labels(tilt[:, ::2], pos[:, ::2], axis, length // 2, cfg, 0.1)
    np.testing.assert_array_equal(y_fine, y_coarse)
    sym = rec.label_symbols(y)
    assert ((sym == -1) == np.isnan(y)).all()
    ok = ~np.isnan(y)
    np.testing.assert_array_equal(np.asarray(mp.LABELS)[sym[ok]], y[ok])
    # outcomes (90° fold: fallen rests at θ = π/2)
    t = np.zeros((4, 5))
    p = np.zeros((4, 5, 3))
    t[1, 2:] = math.pi / 2  # flipped: fell over and stays fallen
    t[2, 3] = -0.2  # tilted back
    p[3, 2:, 1] = 0.01  # slid
    assert rec.outcome_classes(t, p, np.full(4, 4), cfg, 90.0).tolist() == [0, 3, 2, 1]


def _fallen_qpos(fold_deg: float, tilt: float) -> np.ndarray:
    """qpos of a polyflap turned about its fold line by ``tilt`` (falling-over direction)."""
    a = -tilt  # falling over = negative rotation about body x (see the tilt-sign test)
    return np.array([0.2, 0.2, 0.0, math.cos(a / 2), math.sin(a / 2), 0.0, 0.0])


@pytest.mark.parametrize("fold", [60.0, 90.0, 120.0])
def test_outcome_flipped_is_relative_to_the_fold(fold):
    """A fallen polyflap rests at θ = π - fold: 2.09 rad at 60°, 1.57 at 90°, 1.05 at 120°. The
    old absolute rule (max θ > 1.5 rad, θ as an elevation in [-π/2, π/2]) called the fallen 60° and
    120° polyflaps "tilted", and a 90° one that tipped up to 1.52 rad and fell back "flipped"."""
    cfg = mp.LabelConfig()
    rest = math.pi - math.radians(fold)
    n = 12
    # push 0: falls over and stays fallen; push 1: tips up to 0.7 of the fallen angle (and to
    # 1.52 rad at 90°), then falls back onto its lying flap.
    fall = np.concatenate([np.linspace(0, rest, 6), np.full(n - 6, rest)])
    peak = 1.52 if fold == 90.0 else 0.7 * rest
    back = np.concatenate([np.linspace(0, peak, 6), np.linspace(peak, 0, n - 6)])
    qpos = np.stack([[_fallen_qpos(fold, th) for th in traj] for traj in (fall, back)])
    tilt = rec.tilt_from_qpos(qpos)
    np.testing.assert_allclose(tilt, np.stack([fall, back]), atol=1e-9)  # θ in (-π, π]
    out = rec.outcome_classes(tilt, qpos[..., :3], np.full(2, n - 1), cfg, fold)
    assert out.tolist() == [3, 2], out
    # what the old absolute rule said (elevation angle, max θ > 1.5 rad)
    d = -rec.quat_to_matrix(qpos[..., 3:7])[..., :, 1]
    elevation = np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1]))
    old = np.where(elevation.max(axis=1) > 1.5, 3, 2)
    assert old.tolist() != [3, 2], (fold, old)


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


def test_contact_phase_codes():
    """The contact phase: one digit per step from the action and the scene alone; its bins rise
    through the motion, the touch falls in the same bin at every speed, mirrored pushes (left
    start at Θ, right start at 180° - Θ) share their codes, and the settling steps count on."""
    scene, push = mp.SceneConfig(), mp.PushConfig()
    enc = mp.EncodingConfig(position=False, angle="none", time_step=False, contact_phase=True)
    grid = mp.select_actions(mp.ActionConfig())
    fps = np.asarray(rec.frames_per_speed(push))
    codes, n_sym = mp.encode_inputs(grid, fps[grid.speed], enc, push, scene)
    bins = -(-2 * 200 // 6)
    assert n_sym == 3 * (bins + 10) and codes.max() < n_sym
    phase = codes % (bins + 10)
    speed = codes // (bins + 10)
    valid = codes >= 0
    assert (speed[valid] == np.broadcast_to(grid.speed[:, None], codes.shape)[valid]).all()
    moving = np.arange(codes.shape[1])[None, :] < (fps[grid.speed] - 10)[:, None]
    assert (phase[moving] < bins).all() and (phase[valid & ~moving] >= bins).all()
    assert (np.diff(np.where(moving, phase, bins), axis=1) >= 0).all()  # advance only grows
    for i in (0, 2000):  # settling: one code per step after the motion
        settle = phase[i, valid[i] & ~moving[i]]
        assert settle.tolist() == list(range(bins, bins + 10)), settle
    # A square push from the front centre touches in the bin of zero advance at every speed.
    advance, _ = rec_frame.planned_advance(grid, scene, push, codes.shape[1])
    touch_bin = int(0.2 // 6e-3)  # advances in [-distance, distance), bins of 6 mm
    square = np.flatnonzero((grid.start_position == 4) & (grid.angle == 90))
    assert len(square) == 3
    for i in square:
        k = int(np.argmax(advance[i] >= 0))
        assert phase[i, k] == int((advance[i, k] + 0.2) // 6e-3), (i, k, phase[i, k])
        assert advance[i, k - 1] < 0 and phase[i, k - 1] <= touch_bin <= phase[i, k]
    # Mirror: left (side 0) at Θ and right (side 2) at 180° - Θ.
    left = mp.Actions(np.array([0, 3, 9]), np.array([0, 1, 2]), np.array([70, 90, 115]))
    right = mp.Actions(left.start_position + 2, left.speed, 180 - left.angle)
    length = fps[left.speed]
    np.testing.assert_array_equal(
        mp.encode_inputs(left, length, enc, push, scene)[0],
        mp.encode_inputs(right, length, enc, push, scene)[0],
    )
    # A line that never touches stays in bin 0 while it moves.
    miss = np.flatnonzero(~(advance > -np.inf).all(axis=1))
    assert len(miss) and (phase[miss][moving[miss]] == 0).all()
    with pytest.raises(ValueError, match="needs the scene"):
        mp.encode_inputs(left, length, enc, push)


@pytest.mark.parametrize(
    "enc",
    [
        mp.EncodingConfig(),
        mp.EncodingConfig(position=False, angle="bin", angle_bin_deg=7),
        mp.EncodingConfig(position=False, speed=False, angle="none"),
        mp.EncodingConfig(angle="none", time_step=False, contact_phase=True),
        mp.EncodingConfig(position=False, angle="exact", contact_phase=True),
    ],
)
def test_decode_inputs_inverts_encode_inputs(enc):
    """Each part's digit comes back from the code: the action's own, the step t-1, the contact
    phase; padding is -1 in every part."""
    scene, push = mp.SceneConfig(), mp.PushConfig()
    acts = mp.select_actions(mp.ActionConfig(mode="sample", n=40, seed=1))
    fps = np.asarray(rec.frames_per_speed(push))
    codes, n_sym = mp.encode_inputs(acts, fps[acts.speed], enc, push, scene)
    parts = mp.decode_inputs(codes, enc, push)
    assert list(parts) == [name for name, _ in rec.input_radices(enc, push)]
    valid = codes >= 0
    steps = np.broadcast_to(np.arange(codes.shape[1]), codes.shape)
    angle = acts.angle - 60 if enc.angle == "exact" else (acts.angle - 60) // enc.angle_bin_deg
    expected = {
        "position": np.broadcast_to(acts.start_position[:, None], codes.shape),
        "speed": np.broadcast_to(acts.speed[:, None], codes.shape),
        "angle": np.broadcast_to(angle[:, None], codes.shape),
        "contact_phase": rec.contact_phase(acts, enc, push, scene),
        "time_step": steps,
    }
    for name, digits in parts.items():
        assert digits.shape == codes.shape and (digits[~valid] == -1).all(), name
        np.testing.assert_array_equal(digits[valid], expected[name][valid], err_msg=name)
    code = np.zeros_like(codes)
    for name, radix in rec.input_radices(enc, push):  # and the parts encode back to the code
        code = code * radix + parts[name]
    np.testing.assert_array_equal(code[valid], codes[valid])
    with pytest.raises(ValueError, match="must lie in"):
        mp.decode_inputs(np.array([n_sym]), enc, push)


def test_motor_features_normalised():
    scene, push = mp.SceneConfig(), mp.PushConfig()
    acts = mp.select_actions(mp.ActionConfig(mode="sample", n=50, seed=0))
    lines = mp.push_lines(scene, push, acts)
    m = rec.motor_features(acts, lines, push.distance)
    assert m.shape == (50, 5)
    np.testing.assert_allclose(m.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(m.std(0), 1, atol=1e-12)
    raw, mean, sd = rec.motor_feature_stats(acts, lines, push.distance)
    np.testing.assert_allclose(raw[:, 3], 0.2 / np.asarray(push.durations)[acts.speed])  # m/s
    np.testing.assert_allclose(m, (raw - mean) / sd, atol=1e-12)


def test_finger_orientation_from_joints():
    """finger[..., 3:6]: the rod's z axis (ball -> flange) is minus the kinematic finger axis."""
    import jax.numpy as jnp

    from mjx_polyflap import _katana

    rng = np.random.default_rng(3)
    lim = _katana.JOINT_LIMITS
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(20, 5))
    q[:, 4] = 0.0
    rpy = rec.finger_rpy(q)
    z_axis = rec.rpy_to_matrix(rpy)[..., :, 2]
    axis = np.stack([np.asarray(_katana.finger_axis(jnp.asarray(qi))) for qi in q])
    np.testing.assert_allclose(z_axis, -axis, atol=1e-6)
    down = np.array([0.3, 0.4, 1.2, 0.4 + 1.2 + math.pi / 2, 0.0])  # a3 = -π/2: straight down
    np.testing.assert_allclose(rec.finger_rpy(down), [0.0, 0.0, 0.3], atol=1e-12)
