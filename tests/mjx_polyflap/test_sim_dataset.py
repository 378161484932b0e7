"""Dataset file: round trip, byte-identical re-save and re-simulation, validating loader (truncated,
foreign, tampered files fail clearly)."""

import zipfile

import numpy as np
import pytest

import mjx_polyflap as mp
from tests.mjx_polyflap._sim_util import short_config, short_native


def test_contract_fields_and_shapes():
    ds = short_native()
    n, f = len(ds), ds.poses.shape[1]
    assert n == 4 and ds.length.tolist() == [8] * 4 and f == 9
    assert ds.poses.shape == (n, f, 6) and ds.finger.shape == (n, f, 6)
    assert ds.flap_velocity.shape == (n, f, 6) and ds.finger_velocity.shape == (n, f, 3)
    assert ds.tilt.shape == (n, f) and ds.joints.shape == (n, f, 5) and ds.ik_error.shape == (n, f)
    assert ds.inputs.shape == (n, f - 1) and ds.outputs.shape == (n, f - 1)
    assert ds.motor_features.shape == (n, 5) and ds.outcome.shape == (n,)
    assert ds.ik_error.max() < 2e-3  # ARM's IK reaches every frame
    assert set(np.unique(ds.outputs).tolist()) <= set(mp.LABELS)
    lines = mp.push_lines(ds.config.scene, ds.config.push, ds.actions)
    np.testing.assert_allclose(ds.finger[:, 0, :3], lines["start"])
    # The finger's orientation comes from the IK joints (not zeros): the rod's z axis is the
    # flange direction; the yaw is the arm's pan angle J1.
    assert np.abs(ds.finger[..., 3:6]).max() > 0.1
    np.testing.assert_allclose(ds.finger[..., 5], ds.joints[..., 0], atol=1e-9)
    # The velocities come from the simulation: the finger moves at the commanded speed mid-push,
    # and the polyflap velocity is the free joint's qvel (angular part rotated to world), checked
    # against a plain mj_step loop of push 0.
    mid = ds.finger_velocity[:, 3]
    speed = ds.config.push.distance / lines["duration"]
    np.testing.assert_allclose(np.einsum("nk,nk->n", mid, lines["direction"]), speed, rtol=0.05)
    import mujoco

    from mjx_polyflap._actions import finger_position
    from mjx_polyflap._labels import quat_to_matrix

    m = mp.build_model(ds.config.scene)
    d = mujoco.MjData(m)
    d.mocap_pos[0] = d.qpos[7:10] = lines["start"][0]
    substeps = round(ds.config.push.sample_period / m.opt.timestep)
    for i in range(6 * substeps):
        d.mocap_pos[0] = finger_position(
            lines["start"][0], lines["direction"][0], lines["duration"][0], 0.2, (i + 1) * 0.002
        )
        mujoco.mj_step(m, d)
        if (i + 1) % substeps == 0:
            k = (i + 1) // substeps
            w = quat_to_matrix(d.qpos[3:7]) @ d.qvel[3:6]
            np.testing.assert_allclose(ds.flap_velocity[0, k], [*d.qvel[:3], *w], atol=1e-9)
            np.testing.assert_allclose(ds.finger_velocity[0, k], d.qvel[6:9], atol=1e-9)
            np.testing.assert_allclose(ds.finger[0, k, :3], d.qpos[7:10], atol=1e-12)
    assert np.abs(ds.flap_velocity[0, 1:7]).max() > 1e-3  # it was pushed (not a resting check)


def test_metadata_names_every_column_and_code():
    ds = short_native()
    meta = ds.metadata
    assert meta["backend"] == "mujoco"
    rates = meta["contact_rate_by_position"]
    assert len(rates) == 18 and rates[0] is None  # position 0 has no push here
    assert [rates[p] for p in (4, 13, 7, 1)] == mp.contact_rates(ds)[[4, 13, 7, 1]].tolist()
    assert meta["outcomes"] == list(mp.OUTCOMES)
    assert meta["labels"]["values"] == list(mp.LABELS) and len(meta["labels"]["names"]) == 5
    assert meta["columns"]["flap_velocity"]["units"] == ["m/s"] * 3 + ["rad/s"] * 3
    mf = meta["motor_features_raw"]
    assert mf["names"] == ["start_x", "start_y", "start_z", "speed", "angle"]
    assert mf["units"][3] == "m/s" and len(mf["mean"]) == len(mf["sd"]) == 5
    # The stored mean/sd reproduce the normalised features from the raw command.
    from mjx_polyflap import _labels

    lines = mp.push_lines(ds.config.scene, ds.config.push, ds.actions)
    raw, _, _ = _labels.motor_feature_stats(ds.actions, lines, ds.config.push.distance)
    sd = np.where(np.asarray(mf["sd"]) > 1e-12, mf["sd"], 1.0)
    expect = np.where(np.asarray(mf["sd"]) > 1e-12, (raw - mf["mean"]) / sd, 0.0)
    np.testing.assert_allclose(ds.motor_features, expect, atol=1e-12)
    # Named components map to the arrays (the experiments build the CrySSMEx state from them).
    np.testing.assert_array_equal(ds.component("flap.roll"), ds.poses[..., 3])
    np.testing.assert_array_equal(ds.component("flap.vx"), ds.flap_velocity[..., 0])
    np.testing.assert_array_equal(ds.component("finger.z"), ds.finger[..., 2])
    np.testing.assert_array_equal(ds.component("motor.angle"), ds.motor_features[:, 4])
    with pytest.raises(ValueError, match=r"unknown dataset component 'flap\.spin'"):
        ds.component("flap.spin")


def test_round_trip_and_byte_identical(tmp_path):
    ds = short_native()
    a = ds.save(tmp_path / "a.npz")
    back = mp.load_dataset(a)
    for name, arr in ds.arrays().items():
        np.testing.assert_array_equal(back.arrays()[name], arr, err_msg=name)
        assert back.arrays()[name].dtype == arr.dtype
    assert back.config == ds.config and back.n_input_symbols == ds.n_input_symbols
    assert back.content_hash == ds.content_hash == back.metadata["content_hash"]
    assert "mujoco" in back.metadata["versions"]
    b = back.save(tmp_path / "b.npz")
    assert a.read_bytes() == b.read_bytes()
    # Re-simulating the same config gives the same bytes (fresh process state not needed: the
    # native backend is deterministic).
    again = mp.simulate(short_config("mujoco"), progress=False).save(tmp_path / "c.npz")
    assert again.read_bytes() == a.read_bytes()
    assert np.load(a)["poses"].shape == ds.poses.shape  # plain numpy can read it too


def test_truncated_file_fails_clearly(tmp_path):
    path = short_native().save(tmp_path / "d.npz")
    data = path.read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated or foreign"):
        mp.load_dataset(tmp_path / "t.npz")


def test_foreign_files_fail_clearly(tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(ValueError, match="truncated or foreign"):
        mp.load_dataset(tmp_path / "x.txt")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not an mjx_polyflap dataset"):
        mp.load_dataset(tmp_path / "other.npz")


def _rewrite(src, dst, name, arr):
    import io

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == name + ".npy":
                buf = io.BytesIO()
                np.lib.format.write_array(buf, arr)
                data = buf.getvalue()
            zout.writestr(item, data)


def test_bad_contents_rejected(tmp_path):
    ds = short_native()
    path = ds.save(tmp_path / "e.npz")
    bad = ds.outputs.copy()
    bad[0, 0] = 0.25  # not a label
    _rewrite(path, tmp_path / "f.npz", "outputs", bad)
    with pytest.raises(ValueError, match="outside LABELS"):
        mp.load_dataset(tmp_path / "f.npz")
    _rewrite(path, tmp_path / "g.npz", "tilt", ds.tilt[:, :-1])
    with pytest.raises(ValueError, match="'tilt' has shape"):
        mp.load_dataset(tmp_path / "g.npz")
    _rewrite(path, tmp_path / "h.npz", "poses", ds.poses + 1e-9)  # valid values, altered
    with pytest.raises(ValueError, match="content hash mismatch"):
        mp.load_dataset(tmp_path / "h.npz")
    _rewrite(path, tmp_path / "i.npz", "inputs", ds.inputs.astype(np.float64))
    with pytest.raises(ValueError, match="'inputs' has dtype"):
        mp.load_dataset(tmp_path / "i.npz")
    # length must be the speed's recorded steps; the error names the file and the push
    _rewrite(path, tmp_path / "j.npz", "length", ds.length - 1)
    with pytest.raises(ValueError, match=r"j\.npz.*length\[0\]=7 does not match speed 2's 8"):
        mp.load_dataset(tmp_path / "j.npz")


def test_unreachable_actions_excluded_with_warning(tmp_path):
    cfg = short_config("mujoco")
    far = mp.ScenarioConfig(
        scene=mp.SceneConfig(position=(1.5, 0.0, 0.0)),
        push=cfg.push,
        actions=cfg.actions,
        simulation=cfg.simulation,
    )
    with pytest.warns(
        UserWarning, match=r"4 of 4 actions are out of the arm's reach .*\(4, 2, 90\)"
    ):
        ds = mp.simulate(far, progress=False)
    assert len(ds) == 0 and [r for _, r in ds.excluded] == ["unreachable"] * 4
    assert ds.excluded[0][0] == (4, 2, 90) and ds.failed == []
    back = mp.load_dataset(ds.save(tmp_path / "empty.npz"))
    assert back.excluded == ds.excluded and len(back) == 0


def test_sample_holds_exactly_n_admissible_pushes_and_warns_once(capsys):
    """mode "sample" draws from the admissible actions: (11, *, 110) jam the polyflap against the
    arm's base, and seed 0's first 5 draws of this sub-grid hit them three times in a row (two
    top-up rounds); the dataset still holds 5 pushes, the first 5 admissible of the seeded order,
    and one warning names all 3 excluded actions. Each round has a progress bar of its own whose
    total never changes, so no bar reads 5/5 and then 5/6."""
    import re

    from mjx_polyflap._actions import sample_order

    actions = mp.ActionConfig(mode="sample", positions=(11,), angles=(100, 110, 120), n=5, seed=0)
    cfg = mp.ScenarioConfig(actions=actions, simulation=mp.SimConfig(backend="mujoco", n_threads=2))
    with pytest.warns(UserWarning) as caught:
        ds = mp.simulate(cfg, progress=True)
    assert len(caught) == 1, [str(w.message) for w in caught]
    bars: dict[str, set[int]] = {}
    for desc, done, total in re.findall(
        r"(simulate[^:]*): .*?(\d+)/(\d+)", capsys.readouterr().err
    ):
        assert int(done) <= int(total)
        bars.setdefault(desc, set()).add(int(total))
    assert bars["simulate"] == {5} and all(len(t) == 1 for t in bars.values()), bars
    assert "simulate (replacing excluded)" in bars
    msg = str(caught[0].message)
    assert "3 pushes pressed the polyflap" in msg and "holds 5 of the n=5 pushes" in msg
    jammed = [(11, 1, 110), (11, 2, 110), (11, 0, 110)]
    assert ds.excluded == [(a, "arm base") for a in jammed] and all(str(a) in msg for a in jammed)
    grid, order = sample_order(actions)
    admissible = [grid[i] for i in order if grid[i] not in jammed][:5]
    assert len(ds) == 5 and ds.actions.to_list() == sorted(admissible, key=grid.to_list().index)
    assert mp.select_actions(actions).to_list()[:2] == [(11, 0, 120), (11, 1, 100)]  # 1st draw
    assert (
        ds.length.tolist() == np.asarray(mp.frames_per_speed(cfg.push))[ds.actions.speed].tolist()
    )


def test_previous_output_and_time_components():
    """ "output.<label>" is the one-hot of y_t at frame t (frame 0 at rest), "push.time" k x dt."""
    ds = short_native()
    names = [f"output.{n.replace(' ', '_')}" for n in mp.LABEL_NAMES]
    assert sorted(names) == sorted(n for n in mp.COMPONENTS if n.startswith("output."))
    hot = np.stack([ds.component(n) for n in names], axis=-1)  # [N, F, 5]
    np.testing.assert_array_equal(hot.sum(axis=-1), 1.0)
    assert (hot[:, 0].argmax(axis=-1) == mp.LABELS.index(0.0)).all()  # every push starts at rest
    for i in range(len(ds)):
        t = int(ds.length[i])
        np.testing.assert_array_equal(hot[i, 1 : t + 1].argmax(axis=-1), ds.output_symbols[i, :t])
        # after the push's length: its last output, like the other edge-padded frames
        assert (hot[i, t + 1 :].argmax(axis=-1) == ds.output_symbols[i, t - 1]).all()
    dt = ds.config.push.sample_period
    np.testing.assert_allclose(ds.component("push.time")[2], np.arange(ds.poses.shape[1]) * dt)


def _rewrite_meta(src, dst, edit, rehash: bool):
    """Copy a dataset with its metadata's config edited (``edit(config_dict)``), its content
    hash recomputed over the edited config as a writer of that config would (``rehash``) or
    kept."""
    import json

    from mjx_polyflap._dataset import _ARRAYS, _hash

    stored = np.load(src)
    meta = json.loads(stored["__meta__"].tobytes().decode())
    edit(meta["config"])
    if rehash:
        arrays = {k: stored[k] for k in _ARRAYS}
        config_json = json.dumps(meta["config"], sort_keys=True)
        meta["content_hash"] = _hash(arrays, config_json, meta["n_input_symbols"])
    text = json.dumps(meta, sort_keys=True).encode()
    _rewrite(src, dst, "__meta__", np.frombuffer(text, dtype=np.uint8))


def test_a_file_from_before_a_config_field_was_added_loads_and_an_edited_config_does_not(tmp_path):
    """The hash is checked against the config as written: a file whose config lacks a field this
    version has (an older writer) loads, the field at its default; a config edited in the file
    is an alteration."""
    ds = short_native()
    path = ds.save(tmp_path / "a.npz")
    _rewrite_meta(path, tmp_path / "old.npz", lambda c: c["encoding"].pop("angle_bin_deg"), True)
    back = mp.load_dataset(tmp_path / "old.npz")
    assert back.config == ds.config  # angle_bin_deg at its default, as ds has it
    np.testing.assert_array_equal(back.poses, ds.poses)
    _rewrite_meta(
        path, tmp_path / "edited.npz", lambda c: c["encoding"].update(angle_bin_deg=5), False
    )
    with pytest.raises(ValueError, match="content hash mismatch"):
        mp.load_dataset(tmp_path / "edited.npz")


def test_exclusion_warnings_agree_in_number_with_the_excluded_actions():
    from mjx_polyflap import _simulate

    one = [((11, 1, 110), "arm base"), ((4, 2, 90), "unreachable"), ((13, 2, 80), "non-finite")]
    with pytest.warns(UserWarning) as caught:
        _simulate._warn_excluded(one, 5, "")
    msgs = " ".join(str(w.message) for w in caught)
    assert "1 push pressed the polyflap" in msgs and "and is excluded: [(11, 1, 110)]" in msgs
    assert "1 of 5 actions is out of the arm's reach" in msgs
    assert "1 push went non-finite and is flagged as failed" in msgs
    two = [((11, 1, 110), "arm base"), ((11, 2, 110), "arm base")]
    with pytest.warns(UserWarning, match=r"^2 pushes pressed .* and are excluded"):
        _simulate._warn_excluded(two, 5, "")
