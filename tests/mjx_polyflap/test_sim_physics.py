"""Physics facts of the push grid (scenario.md), on the native backend (fast oracle): every outcome
class and label at a 90° fold, front centre/top pushes tilt or flip more than low ones, pushes from
behind never flip, fallen polyflaps at a 120° fold are "flipped" (θ = π - fold), every start
position touches the flap at Θ = 90° where its planned line first touches it, the dynamic finger tracks its line and barely penetrates,
the polyflap never enters the robot's base, a resting polyflap drifts < 1 mm in 1 s."""

import mujoco
import numpy as np
import pytest

import mjx_polyflap as mp
from mjx_polyflap._actions import decode_position
from tests.mjx_polyflap._sim_util import (
    agreement_pair,
    ball_flap_penetration,
    depth_inside_base,
    flap_table_penetration,
    native_grid,
    outcome_counts,
    tracking_error,
)


@pytest.mark.slow
def test_grid_90_every_outcome_and_label():
    ds = native_grid(90.0)
    # A few back pushes jam the polyflap against the arm's base and are excluded (named).
    assert len(ds) + len(ds.excluded) == 18 * 3 * 7 and len(ds.excluded) <= 6
    assert {r for _, r in ds.excluded} <= {"arm base"}
    counts = np.bincount(ds.outcome, minlength=4)
    assert (counts > 0).all(), dict(zip(mp.OUTCOMES, counts, strict=True))
    labels = set(np.unique(ds.outputs[~np.isnan(ds.outputs)]).tolist())
    assert labels == set(mp.LABELS)
    assert np.isfinite(ds.poses).all() and (ds.ik_error.max() < 2e-3)


def test_grid_90_front_high_tilts_more_than_low_and_behind_never_flips():
    ds = native_grid(90.0)
    _, height, back = decode_position(ds.actions.start_position)
    tilted_or_flipped = ds.outcome >= 2
    front = back == 0
    low = tilted_or_flipped[front & (height == 0)].mean()
    centre = tilted_or_flipped[front & (height == 1)].mean()
    top = tilted_or_flipped[front & (height == 2)].mean()
    assert centre > low and top > low, (low, centre, top)
    assert outcome_counts(ds, back == 1)[3] == 0  # never flips from behind
    assert outcome_counts(ds, back == 1)[1] > 0  # ... it slides
    assert outcome_counts(ds, front)[3] > 0


@pytest.mark.slow
def test_grid_120_fallen_polyflaps_are_flipped():
    """At a 120° fold a fallen polyflap rests at θ = π - 120° = 1.05 rad, below the old absolute
    1.5 rad: the fold-relative rule calls those pushes "flipped" (the old test that nothing flips
    at 120° could not fail). Front starts only (positions 0..8): pushes from behind slide the
    polyflap and never flip it (tested at 90°), and half the grid halves the test's time."""
    ds = native_grid(120.0, positions=tuple(range(9)))
    flipped = ds.outcome == 3
    assert flipped.any() and (ds.outcome == 2).any()
    final = ds.tilt[np.arange(len(ds)), ds.length]
    np.testing.assert_allclose(final[flipped], np.pi - np.radians(120.0), atol=0.15)
    assert ds.tilt.max() < 1.5  # the absolute threshold would have missed every one


def test_every_start_position_touches_the_flap_at_90_degrees():
    ds = native_grid(90.0)
    at_90 = ds.actions.angle == 90
    missed = [ds.actions[i] for i in np.flatnonzero(at_90 & (ds.outcome == 0))]
    assert not missed, missed
    rates = mp.contact_rates(ds)  # over all angles 60..120: the report's per-position table
    assert rates.shape == (18,) and (rates > 0).all()


def test_planned_first_touch_is_the_simulated_one():
    """The contact phase's first touch, planned from the action and the scene alone
    (``_frame.planned_advance``), is where the simulated ball first comes within 1 mm of the
    polyflap, to the step (the 1 mm lets it arrive one step early); a line that never touches
    in the plan never moves the polyflap."""
    from mjx_polyflap._frame import RELATIVE, planned_advance

    ds = native_grid(90.0)
    steps = ds.inputs.shape[1]
    advance, _ = planned_advance(ds.actions, ds.config.scene, ds.config.push, steps)
    gap = ds.relative[:, 1:, list(RELATIVE).index("contact")]  # frame k + 1: after step k
    near = (gap <= 1e-3) & (np.arange(steps)[None, :] < ds.length[:, None])
    planned = (advance >= 0).any(axis=1)
    assert planned.mean() > 0.8 and near[planned].any(axis=1).all()
    early = np.argmax(near, axis=1)[planned] - np.argmax(advance >= 0, axis=1)[planned]
    assert set(np.unique(early).tolist()) <= {-1, 0}, np.unique(early, return_counts=True)
    assert (ds.outcome[~planned] == 0).all()


@pytest.mark.slow
def test_dynamic_finger_tracks_its_line_and_barely_penetrates():
    """Over the 128-push agreement sample, both engines: ball-in-flap depth <= 0.5 mm and the ball
    within 1 mm of its commanded line at every recorded frame (the mocap ball dug 1.5-2.5 mm into
    the flap and up to 4.3 mm into the table); flap-in-table <= 0.5 mm except in frames where the
    polyflap is landing (|vz| >= 0.02 m/s): there the soft contact's impact transient reaches
    0.97 mm (native, measured), so the 0.5 mm target holds for resting/pushing contact only."""
    for ds in agreement_pair():
        assert ball_flap_penetration(ds).max() <= 5e-4, ball_flap_penetration(ds).max()
        table = flap_table_penetration(ds)
        landing = np.abs(ds.flap_velocity[..., 2]) >= 0.02
        assert table[~landing].max() <= 5e-4, table[~landing].max()
        assert table.max() <= 1.2e-3, table.max()
        assert (ds.finger[..., 2] - ds.config.scene.finger_radius).min() > -5e-4
        assert tracking_error(ds).max() <= 1e-3, tracking_error(ds).max()


def test_polyflap_never_inside_the_robot_base():
    """Over the 378-push grid: no recorded state has the polyflap more than 0.5 mm inside the
    arm's base (the collider stops it; pushes that jam it against the base are excluded)."""
    ds = native_grid(90.0)
    depth = depth_inside_base(ds)  # independent, coarser reference of _labels.base_penetration
    assert depth.max() <= 5e-4 + 2e-4, (depth.max(), ds.actions[int(depth.max(axis=1).argmax())])
    assert all(r in ("arm base",) for _, r in ds.excluded)
    # The base matters: some pushes slide the polyflap against it (touching: within 1 mm).
    from mjx_polyflap import _labels

    shifted = ds.poses.copy()
    shifted[..., :2] *= 1 - 0.002 / np.hypot(shifted[..., :1], shifted[..., 1:2])  # 2 mm closer
    assert (_labels.base_penetration(shifted, ds.config.scene).max(axis=1) > 0).any()


def test_resting_polyflap_drifts_less_than_1mm_per_second():
    for fold in (90.0, 120.0):
        m = mp.build_model(mp.SceneConfig(fold_angle_deg=fold))
        d = mujoco.MjData(m)
        d.mocap_pos[0] = (0.0, 0.0, 0.5)  # finger far away
        d.qpos[7:10] = d.mocap_pos[0]
        mujoco.mj_forward(m, d)
        p0 = d.qpos.copy()
        for _ in range(round(1.0 / m.opt.timestep)):
            mujoco.mj_step(m, d)
        drift = np.linalg.norm(d.qpos[:3] - p0[:3])
        assert drift < 1e-3, (fold, drift)
        assert abs(mp.tilt_from_qpos(d.qpos)) < 1e-3
