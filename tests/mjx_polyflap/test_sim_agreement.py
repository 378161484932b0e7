"""MJX (float64, the default) vs native MuJoCo (float64) on the same MjModel, full push protocol,
128 seeded pushes of the grid: trajectories agree within a stated tolerance over the first second, outcome
classes agree on >= 98 % (scenario.md: cheap solver settings give wrong physics), and the
per-step labels y_t - what CrySSMEx learns - agree on >= 99 % of steps with identical label
sequences on >= 90 % of pushes."""

import numpy as np
import pytest

import mjx_polyflap as mp
from tests.mjx_polyflap._sim_util import agreement_pair

# Stated tolerances over the first second (frames 0..10, contact starts after 0.5-0.8 s): MJX
# vs C MuJoCo, measured max 4.0 mm / 0.016 rad, 95th percentile 1.2 mm.
POSITION_TOL = 5e-3  # m, polyflap position, every push
POSITION_TOL_P95 = 1.5e-3  # m, 95th percentile over pushes
TILT_TOL = 0.02  # rad, tilt θ, every push


@pytest.mark.slow
def test_mjx_matches_native_over_first_second():
    mjx, native = agreement_pair()
    assert mjx.actions == native.actions and len(mjx) >= 100
    first = slice(0, 11)  # frames at t = 0, 0.1, ..., 1.0 s
    per_push = np.abs(mjx.poses[:, first, :3] - native.poses[:, first, :3]).max(axis=(1, 2))
    pos_err = per_push.max()
    tilt_err = np.abs(mjx.tilt[:, first] - native.tilt[:, first]).max()
    assert pos_err < POSITION_TOL, pos_err
    assert np.quantile(per_push, 0.95) < POSITION_TOL_P95, np.quantile(per_push, 0.95)
    assert tilt_err < TILT_TOL, tilt_err


@pytest.mark.slow
def test_mjx_outcomes_agree_with_native():
    mjx, native = agreement_pair()
    agree = (mjx.outcome == native.outcome).mean()
    assert agree >= 0.98, (agree, np.bincount(native.outcome), np.bincount(mjx.outcome))
    assert len(np.unique(native.outcome)) == 4  # the sample exercises every class


def _label_agreement():
    mjx, native = agreement_pair()
    valid = ~np.isnan(native.outputs)
    assert np.array_equal(valid, ~np.isnan(mjx.outputs))
    same = mjx.output_symbols == native.output_symbols  # -1 == -1 on padding
    return mjx, native, valid, same


@pytest.mark.slow
def test_mjx_labels_agree_with_native_per_step():
    """The per-step target: >= 99 % (measured 99.0-99.4 % in float64 on held-out samples;
    float32 MJX: 96.0-99.1 %)."""
    mjx, native, valid, same = _label_agreement()
    per_step = same[valid].mean()
    assert per_step >= 0.99, per_step
    # Both engines see the same share of "no movement" (the noise floor no longer decides it).
    zero = mp.LABELS.index(0.0)
    share = [(ds.output_symbols[valid] == zero).mean() for ds in (mjx, native)]
    assert abs(share[0] - share[1]) < 0.01, share


@pytest.mark.slow
def test_mjx_label_sequences_mostly_identical():
    """Regression guard below the target: with the converged solver (16/4) 93.5 % of this sample's
    pushes have identical label sequences (held-out samples: 91.8 % seed 1, 95.9 % seed 3; with
    the former 8/16 80.8 %, 83.7 %, 82.8 %)."""
    mjx, _, _, same = _label_agreement()
    identical = same.all(axis=1).mean()
    assert identical >= 0.78, (identical, [mjx.actions[i] for i in np.flatnonzero(~same.all(1))])


@pytest.mark.slow
def test_mjx_label_sequences_identical_target():
    """The sequence target, met since both engines run Newton to convergence (16/4): the remaining
    differences are tilt events a few ms apart (a rocking flap's apex, a landing) that fall on
    different sides of a sample boundary (``_labels.py`` docstring)."""
    mjx, _, _, same = _label_agreement()
    identical = same.all(axis=1).mean()
    assert identical >= 0.90, (identical, [mjx.actions[i] for i in np.flatnonzero(~same.all(1))])
