"""Offscreen rendering of the push scene with the IK-posed Katana."""

import mujoco
import numpy as np
import pytest
from PIL import Image

import tests.mjx_polyflap._arm_util as util
from mjx_polyflap import _config, _ik, _katana, _render

W, H = 160, 120  # small pictures: rendering cost scales with pixels


@pytest.fixture(scope="module")
def config():
    return _config.ScenarioConfig()


@pytest.fixture(scope="module")
def dataset():
    """Two pushes (front centre at high speed, back top at medium speed), polyflap at rest."""
    return util.kinematic_dataset([(4, 2, 90), (16, 1, 75)])


def _png(path) -> np.ndarray:
    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im.convert("RGB"))


def test_render_state_puts_arm_finger_on_the_ball(dataset, config):
    """In the render model, the arm's own (hidden) ball sits on the simulated mocap ball."""
    model = _render._render_model(config.scene)
    data = mujoco.MjData(model)
    arm_ball = model.body(_katana.FINGER_BODY).id
    mocap = model.body("finger").id
    for i in range(2):
        for k in range(0, int(dataset.length[i]) + 1, 7):
            _render._set_state(
                model, data, dataset.poses[i, k], dataset.joints[i, k], dataset.finger[i, k, :3]
            )
            gap = np.linalg.norm(data.xpos[arm_ball] - data.xpos[mocap])
            assert gap < _ik.REACH_TOLERANCE
            np.testing.assert_allclose(data.xpos[mocap], dataset.finger[i, k, :3], atol=1e-12)
    pid = model.body("polyflap").id
    np.testing.assert_allclose(data.xpos[pid], dataset.poses[1, -1, :3], atol=1e-12)
    # the arm geoms stay visual in the render model
    for g in range(model.ngeom):
        if model.geom(g).name.startswith("katana_"):
            assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0


def test_render_pose_sets_polyflap_orientation(config, tmp_path):
    """rpy (ZYX) of the pose goes into the free joint: the body's rotation matrix matches."""
    from mjx_polyflap._labels import rpy_to_matrix

    model = _render._render_model(config.scene)
    data = mujoco.MjData(model)
    pose = np.array([0.21, 0.19, 0.01, 0.3, -0.2, 1.1])
    _render._set_state(model, data, pose, np.zeros(5), np.array([0.3, 0.0, 0.3]))
    np.testing.assert_allclose(
        data.xmat[model.body("polyflap").id].reshape(3, 3), rpy_to_matrix(pose[3:]), atol=1e-9
    )
    q, _ = _ik.solve_ik(np.array([0.2, 0.15, 0.05]))
    path = _render.render_pose(
        config.scene, pose, q, [0.2, 0.15, 0.05], tmp_path / "a" / "pose.png", width=W, height=H
    )
    img = _png(path)
    assert img.shape == (H, W, 3) and img.std() > 10
    # a full ScenarioConfig works too and gives the same picture
    again = _render.render_pose(
        config, pose, q, [0.2, 0.15, 0.05], tmp_path / "again.png", width=W, height=H
    )
    assert np.array_equal(_png(again), img)


def test_render_frame_png_size_and_content(dataset, config, tmp_path):
    p0 = _render.render_frame(config, dataset, 0, 0, tmp_path / "f0.png", width=W, height=H)
    p1 = _render.render_frame(config, dataset, 0, 30, tmp_path / "f1.png", width=W, height=H)
    a, b = _png(p0), _png(p1)
    assert a.shape == (H, W, 3) and a.std() > 10 and b.std() > 10
    # the arm moved between frames: the pictures differ outside the caption
    assert np.abs(a[20:].astype(int) - b[20:].astype(int)).mean() > 0.5
    # caption off and another camera still give a picture of the requested size
    p2 = _render.render_frame(
        config,
        dataset,
        1,
        3,
        tmp_path / "f2.png",
        width=96,
        height=64,
        caption=False,
        camera="overview",
    )
    assert _png(p2).shape == (64, 96, 3)


def test_render_frames_writes_each_requested_frame(dataset, config, tmp_path):
    paths = _render.render_frames(
        config, dataset, 1, [5, 0, 12], tmp_path / "frames", width=W, height=H
    )
    assert [p.name for p in paths] == [
        "push00001_frame0005.png",
        "push00001_frame0000.png",
        "push00001_frame0012.png",
    ]
    assert all(_png(p).shape == (H, W, 3) for p in paths)


def test_render_animation_gif_has_one_frame_per_record(tmp_path):
    # a coarse 0.25 s sample period keeps the GIF short: (3 s push + 1 s settle) -> 17 frames
    config = _config.ScenarioConfig(push=_config.PushConfig(sample_period=0.25))
    dataset = util.kinematic_dataset([(4, 2, 90)], period=0.25)
    path = _render.render_animation(
        config, dataset, 0, tmp_path / "push.gif", fps=20, width=W, height=H
    )
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == (W, H)
        n = int(dataset.length[0]) + 1
        assert im.n_frames == n  # the settle phase is static, yet no frame was merged
        durations = []
        for k in range(n):
            im.seek(k)
            durations.append(im.info["duration"])
        assert durations == [50] * n


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"push_index": 2}, r"push_index=2: out of range; allowed \[0, 1\]"),
        ({"frame_index": 41}, r"frame_index=41: out of range for push 0; allowed \[0, 40\]"),
        ({"frame_index": -1}, r"frame_index=-1"),
        ({"width": 8}, r"width=8: must be an int in \[16, 4096\]"),
        ({"camera": {"zoom": 2}}, r"camera keys \['zoom'\] unknown"),
        ({"camera": "nope"}, "camera='nope'"),
    ],
)
def test_render_frame_rejects_bad_arguments(dataset, config, tmp_path, kwargs, match):
    args = {"push_index": 0, "frame_index": 0, **kwargs}
    extra = {k: v for k, v in args.items() if k not in ("push_index", "frame_index")}
    with pytest.raises(ValueError, match=match):
        _render.render_frame(
            config, dataset, args["push_index"], args["frame_index"], tmp_path / "x.png", **extra
        )


def test_render_animation_rejects_bad_arguments(dataset, config, tmp_path):
    with pytest.raises(ValueError, match=r"use a \.gif suffix"):
        _render.render_animation(config, dataset, 0, tmp_path / "x.mp4")
    with pytest.raises(ValueError, match=r"fps=0: must be a number in \[0.1, 100\]"):
        _render.render_animation(config, dataset, 0, tmp_path / "x.gif", fps=0)
    with pytest.raises(ValueError, match="push_index=5"):
        _render.render_animation(config, dataset, 5, tmp_path / "x.gif")


def test_render_a_simulated_push_through_the_public_api(tmp_path):
    """SIM's native simulation of one push -> Dataset (saved and loaded) -> public render API."""
    import mjx_polyflap as mp

    cfg = mp.ScenarioConfig(
        actions=mp.ActionConfig(mode="list", actions=((4, 2, 90),)),
        push=mp.PushConfig(sample_period=0.25),
        simulation=mp.SimConfig(backend="mujoco"),
    )
    ds = mp.load_dataset(mp.simulate(cfg, progress=False).save(tmp_path / "d.npz"))
    assert ds.joints.shape[-1] == _katana.N_JOINTS and ds.ik_error.max() < _ik.REACH_TOLERANCE
    last = int(ds.length[0])
    a = _png(mp.render_frame(cfg, ds, 0, 0, tmp_path / "first.png", width=W, height=H))
    b = _png(mp.render_frame(cfg, ds, 0, last, tmp_path / "last.png", width=W, height=H))
    assert a.shape == b.shape == (H, W, 3)
    assert np.abs(a[20:].astype(int) - b[20:].astype(int)).mean() > 0.5
    gif = mp.render_animation(cfg, ds, 0, tmp_path / "push.gif", width=W, height=H)
    with Image.open(gif) as im:
        assert im.n_frames == last + 1
