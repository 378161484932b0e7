"""Katana MJCF, forward kinematics against MuJoCo, and the batched IK."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import tests.mjx_polyflap._arm_util as util
from mjx_polyflap import _ik, _katana

LIM = _katana.JOINT_LIMITS


def _within_limits(q):
    return np.all((q >= LIM[:, 0] - 1e-6) & (q <= LIM[:, 1] + 1e-6))


# ---------------------------------------------------------------- model + FK


def test_mjcf_matches_constants():
    model = util.arm_model()
    assert model.njnt == 5 and model.nq == 5
    adr = _katana.arm_qpos_adr(model)
    for i, name in enumerate(_katana.JOINT_NAMES):
        jid = model.joint(name).id
        np.testing.assert_allclose(model.jnt_range[jid], LIM[i], atol=1e-9)
        assert model.jnt_limited[jid]
    assert adr.tolist() == [0, 1, 2, 3, 4]
    masses = [model.body(b).mass[0] for b in _katana.BODY_NAMES[1:6]]
    np.testing.assert_allclose(masses, _katana.LINK_MASSES, atol=1e-9)
    # Every arm geom is visual: nothing can collide.
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    assert set(mujoco.mjtGeom(t).name for t in model.geom_type) <= {
        "mjGEOM_CAPSULE",
        "mjGEOM_SPHERE",
    }
    ball = model.geom("katana_finger_ball_geom")
    assert ball.size[0] == pytest.approx(_katana.FINGER_RADIUS)
    # At q = 0 the arm is stretched horizontally along +x at shoulder height.
    p, a = util.mujoco_finger(np.zeros(5))
    reach = sum(_katana.LINK_LENGTHS) + _katana.FINGER_LENGTH
    np.testing.assert_allclose(p, [reach, 0.0, _katana.BASE_HEIGHT], atol=1e-12)
    np.testing.assert_allclose(a, [1.0, 0.0, 0.0], atol=1e-12)


def test_finger_collides_option_and_degree_compiler_rejected():
    xml = _katana.arm_xml(finger_collides=True)
    model = mujoco.MjModel.from_xml_string(
        f'<mujoco><compiler angle="radian"/><worldbody>{xml}</worldbody></mujoco>'
    )
    gid = model.geom("katana_finger_ball_geom").id
    assert model.geom_contype[gid] == 1 and model.geom_conaffinity[gid] == 1
    assert int(np.sum(model.geom_contype)) == 1  # only the ball
    degree = mujoco.MjModel.from_xml_string(
        f"<mujoco><worldbody>{_katana.arm_xml()}</worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match=r"katana_motor1_pan_joint.*radian"):
        _katana.arm_qpos_adr(degree)
    with pytest.raises(ValueError, match="no joint"):
        _katana.arm_qpos_adr(mujoco.MjModel.from_xml_string("<mujoco/>"))


def test_arm_fits_into_scene():
    from mjx_polyflap import _config, _scene

    model = _scene.build_model(_config.SceneConfig(), arm_xml=_katana.arm_xml())
    _katana.arm_qpos_adr(model)  # radian compiler: ranges intact
    arm_geoms = [g for g in range(model.ngeom) if model.geom(g).name.startswith("katana_")]
    assert arm_geoms and all(model.geom_contype[g] == 0 for g in arm_geoms)
    assert all(model.geom_conaffinity[g] == 0 for g in arm_geoms)


def test_fk_matches_mujoco_on_random_configurations():
    rng = np.random.default_rng(0)
    qs = rng.uniform(LIM[:, 0], LIM[:, 1], size=(64, 5))
    fk = jax.jit(jax.vmap(_katana.finger_position))
    ax = jax.jit(jax.vmap(_katana.finger_axis))
    p = np.asarray(fk(jnp.asarray(qs, jnp.float32)))
    a = np.asarray(ax(jnp.asarray(qs, jnp.float32)))
    for i, q in enumerate(qs):
        p_ref, a_ref = util.mujoco_finger(q)
        np.testing.assert_allclose(p[i], p_ref, atol=2e-6)
        np.testing.assert_allclose(a[i], a_ref, atol=2e-6)
    # one-instance FK, not jitted, matches too
    np.testing.assert_allclose(
        np.asarray(_katana.finger_position(jnp.asarray(qs[0], jnp.float32))), p[0], atol=1e-6
    )


# ---------------------------------------------------------------- IK


@pytest.fixture(scope="module")
def grid_solution():
    """IK of every recorded frame of all 3,294 grid pushes (unique targets, as simulate does)."""
    grid, pts = util.grid_frames()
    uniq, inverse = np.unique(pts.reshape(-1, 3), axis=0, return_inverse=True)
    q, err = _ik.solve_ik(uniq)
    shape = pts.shape[:2]
    return (
        grid,
        pts,
        q[inverse.reshape(-1)].reshape((*shape, 5)),
        err[inverse.reshape(-1)].reshape(shape),
    )


@pytest.mark.slow
def test_ik_reaches_every_frame_of_every_grid_action(grid_solution):
    grid, pts, q, err = grid_solution
    assert len(grid) == 3294 and q.shape == (3294, pts.shape[1], 5) and err.shape == pts.shape[:2]
    assert q.dtype == np.float64 and err.dtype == np.float64
    bad = [grid[i] for i in np.nonzero((err > _ik.REACH_TOLERANCE).any(axis=1))[0]]
    assert not bad, f"unreachable grid actions: {bad}"
    assert err.max() < 1e-4  # far below the 2 mm tolerance (measured max 1.2e-5 m)
    assert _within_limits(q)
    assert np.all(q[..., 4] == 0.0)
    # The reported error is the true one: MuJoCo puts the ball where IK says.
    rng = np.random.default_rng(1)
    for i, k in zip(rng.integers(0, len(grid), 20), rng.integers(0, pts.shape[1], 20), strict=True):
        ball, _ = util.mujoco_finger(q[i, k])
        assert abs(np.linalg.norm(ball - pts[i, k]) - err[i, k]) < 2e-6
        assert np.linalg.norm(ball - pts[i, k]) < _ik.REACH_TOLERANCE


def test_ik_all_start_positions_with_vertical_finger_where_possible():
    """Secondary goal: finger as vertical as the limits allow (slow closed-form reference)."""
    grid, pts = util.grid_paths(1)  # the 18 start positions (x 61 angles: the same point)
    starts = pts[[grid.index((pos, 0, 90)) for pos in range(18)], 0]  # [18, 3]
    q, err = _ik.solve_ik(starts)
    assert np.all(err < _ik.REACH_TOLERANCE) and _within_limits(q)
    tilt = np.asarray(jax.vmap(_ik.finger_tilt)(jnp.asarray(q, jnp.float32)))
    for pos in range(18):
        ref = util.reference_min_tilt(starts[pos])
        assert np.isfinite(ref)
        assert tilt[pos] <= ref + np.radians(1.0), (pos, np.degrees(tilt[pos]), np.degrees(ref))


def test_ik_unreachable_target_reports_large_error():
    targets = np.array([[2.0, 0.0, 0.1], [0.0, 0.0, -1.0], [0.3, 0.1, 0.05]])
    q, err = _ik.solve_ik(targets)
    assert err[0] > 1.0 and err[1] > 0.5
    assert err[2] < _ik.REACH_TOLERANCE
    assert _within_limits(q) and np.all(np.isfinite(q))


def test_ik_keeps_batch_shape_and_is_deterministic():
    rng = np.random.default_rng(2)
    t = np.stack(
        [
            rng.uniform(0.1, 0.4, (2, 3)),
            rng.uniform(0.0, 0.4, (2, 3)),
            rng.uniform(0.02, 0.09, (2, 3)),
        ],
        axis=-1,
    )
    q1, e1 = _ik.solve_ik(t)
    q2, e2 = _ik.solve_ik(t)
    assert q1.shape == (2, 3, 5) and e1.shape == (2, 3)
    assert np.array_equal(q1, q2) and np.array_equal(e1, e2)
    q_flat, e_flat = _ik.solve_ik(t.reshape(6, 3))
    assert np.array_equal(q_flat.reshape(2, 3, 5), q1) and np.array_equal(e_flat.reshape(2, 3), e1)
    q0, e0 = _ik.solve_ik(t[0, 0])  # a single target: shape [] error
    assert q0.shape == (5,) and e0.shape == ()


def test_ik_vmap_equals_loop():
    targets = jnp.asarray(
        [[0.25, 0.15, 0.05], [0.1, 0.35, 0.09], [0.42, 0.2, 0.02], [-0.1, 0.3, 0.05]], jnp.float32
    )
    cfg = _ik.IKConfig(iterations=(4, 2))
    one = jax.jit(_ik.solve_one, static_argnums=1)
    qb, eb = jax.jit(jax.vmap(_ik.solve_one, in_axes=(0, None)), static_argnums=1)(targets, cfg)
    for i in range(targets.shape[0]):
        qi, ei = one(targets[i], cfg)
        np.testing.assert_allclose(np.asarray(qi), np.asarray(qb[i]), atol=1e-5)
        np.testing.assert_allclose(float(ei), float(eb[i]), atol=1e-6)


def test_ik_step_jit_equals_nojit():
    """The LM stage (the kernel solve_one repeats) compiled and executed op by op agree.

    Eager execution of the whole multi-start solver takes many seconds on a loaded CPU, so
    this runs two projected-LM steps from one start near J4's upper limit."""
    lim = jnp.asarray(LIM[:4], jnp.float32)
    q0 = jnp.asarray([0.9, 0.45, -0.3, 1.8], jnp.float32)
    target = jnp.asarray([0.3, 0.3, 0.05], jnp.float32)

    def stage(q, t):
        return _ik._lm_stage(q, t, 0.1, 2, lim[:, 0], lim[:, 1])

    q_jit = jax.jit(stage)(q0, target)
    with jax.disable_jit():
        q_eager = stage(q0, target)
    np.testing.assert_allclose(np.asarray(q_eager), np.asarray(q_jit), atol=1e-5)
    assert not np.allclose(np.asarray(q_jit), np.asarray(q0))  # it did move


def test_ik_second_call_does_not_recompile():
    t = np.array([[0.3, 0.1, 0.05]] * 7)
    _ik.solve_ik(t)
    before = _ik._solve_batch._cache_size()
    _ik.solve_ik(t + 0.01)
    _ik.solve_ik(np.array([[0.2, 0.2, 0.09]] * 200))  # same padded bucket (256)
    assert _ik._solve_batch._cache_size() == before


def test_ik_answer_does_not_depend_on_batch_composition():
    """Chunks are fixed-size: a target gets bit-identical joints alone, in a sub-batch, or in
    a multi-chunk batch (so a push's joints never depend on which other pushes are simulated)."""
    rng = np.random.default_rng(3)
    n = 5000  # two chunks of the default 4096 (the second one padded): no extra compile
    t = np.stack([rng.uniform(0.1, 0.4, n), rng.uniform(0, 0.4, n), rng.uniform(0.02, 0.09, n)], -1)
    q_all, e_all = _ik.solve_ik(t)
    for sl in (slice(0, 1), slice(4090, 4102), slice(4990, 5000)):
        q, e = _ik.solve_ik(t[sl])
        assert np.array_equal(q, q_all[sl]) and np.array_equal(e, e_all[sl])


def test_solve_spd_matches_numpy():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(4, 4))
    h = a @ a.T + 0.1 * np.eye(4)
    b = rng.normal(size=4)
    x = np.asarray(_ik._solve_spd(jnp.asarray(h, jnp.float32), jnp.asarray(b, jnp.float32)))
    np.testing.assert_allclose(x, np.linalg.solve(h, b), rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize(
    ("targets", "match"),
    [
        (np.zeros((4, 2)), r"shape \(4, 2\) must be \[\.\.\., 3\]"),
        (np.array([[0.3, np.nan, 0.1], [0.3, 0.0, 0.1]]), "1 target.*non-finite"),
    ],
)
def test_ik_rejects_bad_targets(targets, match):
    with pytest.raises(ValueError, match=match):
        _ik.solve_ik(targets)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"orientation_weight": -1.0}, "orientation_weight=-1.0"),
        ({"refine_weight": float("nan")}, "refine_weight=nan"),
        ({"iterations": (0, 0)}, r"iterations=\(0, 0\)"),
        ({"iterations": (3,)}, "iterations"),
        ({"chunk_size": 10}, r"chunk_size=10.*\[256, 4194304\]"),
    ],
)
def test_ik_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _ik.IKConfig(**kwargs)
