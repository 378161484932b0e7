"""Physics facts of the push grid (scenario.md), on the native backend (fast oracle): every outcome
class and label at a 90° fold, front centre/top pushes tilt or flip more than low ones, pushes from
behind never flip, nothing flips at a 120° fold, a resting polyflap drifts < 1 mm in 1 s."""

import mujoco
import numpy as np
import pytest

import mjx_polyflap as mp
from mjx_polyflap._actions import decode_position
from tests._sim_util import native_grid, outcome_counts


@pytest.mark.slow
def test_grid_90_every_outcome_and_label():
    ds = native_grid(90.0)
    assert len(ds) == 18 * 3 * 7 and not ds.excluded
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
def test_grid_120_nothing_flips():
    ds = native_grid(120.0)
    assert (ds.outcome != 3).all()
    assert (ds.tilt.max() < 1.5) and (ds.outcome == 2).any()


def test_resting_polyflap_drifts_less_than_1mm_per_second():
    for fold in (90.0, 120.0):
        m = mp.build_model(mp.SceneConfig(fold_angle_deg=fold))
        d = mujoco.MjData(m)
        d.mocap_pos[0] = (0.0, 0.0, 0.5)  # finger far away
        mujoco.mj_forward(m, d)
        p0 = d.qpos.copy()
        for _ in range(round(1.0 / m.opt.timestep)):
            mujoco.mj_step(m, d)
        drift = np.linalg.norm(d.qpos[:3] - p0[:3])
        assert drift < 1e-3, (fold, drift)
        assert abs(mp.tilt_from_qpos(d.qpos)) < 1e-3
