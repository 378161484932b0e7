"""Config and action validation: bad values raise ValueError naming the value and the range."""

import dataclasses

import numpy as np
import pytest

import mjx_polyflap as mp


def test_defaults_match_scenario():
    s, p, lab = mp.SceneConfig(), mp.PushConfig(), mp.LabelConfig()
    assert (s.fold_angle_deg, s.flap_size, s.flap_thickness, s.mass) == (90.0, 0.1, 0.002, 0.03)
    assert s.position == (0.2, 0.2, 0.0) and s.finger_radius == 0.015 and s.timestep == 0.002
    assert p.distance == 0.2 and p.durations == (5.0, 4.0, 3.0) and p.settle == 1.0
    # Rates, chosen above both engines' resting noise floor and at the minimum of the measured
    # rate density (_labels.py docstring); the original used 0.005 rad / 1e-6 m per 0.1 s sample.
    assert (lab.tilt_rate, lab.move_speed, lab.tilted, lab.flipped_fraction) == (
        0.1,
        3e-3,
        0.1,
        0.75,
    )
    assert s.contact_timeconst == 0.004 and s.finger_timeconst == 0.004
    assert mp.SimConfig().backend == "auto" and mp.SimConfig().mjx_dtype == "float64"
    assert len(mp.select_actions(mp.ActionConfig())) == 3294


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda: mp.Actions.from_list([(0, 0, 59)]), "angle=59"),
        (lambda: mp.Actions.from_list([(19, 0, 90)]), "start_position=19"),
        (lambda: mp.Actions.from_list([(18, 0, 90)]), "[0, 17]"),
        (lambda: mp.Actions.from_list([(0, 3, 90)]), "speed=3"),
        (lambda: mp.Actions.from_list([(0, 1, 121)]), "[60, 120]"),
        (lambda: mp.ActionConfig(angles=(59, 60)), "59"),
        (lambda: mp.ActionConfig(positions=(19,)), "[0, 17]"),
        (lambda: mp.ActionConfig(speeds=(3,)), "[0, 2]"),
        (lambda: mp.ActionConfig(mode="list", actions=((0, 0, 59),)), "angle=59"),
        (lambda: mp.ActionConfig(mode="sample", n=0), "n=0"),
        (lambda: mp.ActionConfig(mode="sample", n=5000), "3294"),
        (lambda: mp.ActionConfig(mode="bogus"), "mode='bogus'"),
        (lambda: mp.PushConfig(durations=(-1.0, 4.0, 3.0)), "durations[0]=-1.0"),
        (lambda: mp.PushConfig(settle=-0.5), "settle=-0.5"),
        (lambda: mp.PushConfig(distance=0.0), "distance=0.0"),
        (lambda: mp.SceneConfig(fold_angle_deg=200.0), "fold_angle_deg=200.0"),
        (lambda: mp.SceneConfig(mass=-1.0), "mass=-1.0"),
        (lambda: mp.SceneConfig(solver_iterations=0), "solver_iterations=0"),
        (lambda: mp.SceneConfig(position=(0.2, 0.2)), "position"),
        (lambda: mp.LabelConfig(flipped_fraction=1.5), "flipped_fraction=1.5"),
        (lambda: mp.LabelConfig(move_speed=-1.0), "move_speed=-1.0"),
        (lambda: mp.SceneConfig(finger_mass=0.0), "finger_mass=0.0"),
        (
            lambda: mp.ScenarioConfig(scene=mp.SceneConfig(finger_timeconst=0.001)),
            "finger_timeconst",
        ),
        (lambda: mp.EncodingConfig(angle="coarse"), "angle='coarse'"),
        (lambda: mp.SimConfig(backend="bullet"), "backend='bullet'"),
        (lambda: mp.SimConfig(chunk_size=0), "chunk_size=0"),
        (lambda: mp.SimConfig(mjx_dtype="float16"), "mjx_dtype='float16'"),
        (lambda: mp.ScenarioConfig(push=mp.PushConfig(sample_period=0.003)), "sample_period=0.003"),
    ],
)
def test_bad_values_raise_with_value_and_range(make, needle):
    with pytest.raises(ValueError) as e:
        make()
    assert needle in str(e.value)


def test_actions_array_range_checked():
    with pytest.raises(ValueError, match=r"angle value 130 .*\[60, 120\]"):
        mp.Actions(np.array([0]), np.array([0]), np.array([130]))


def test_frozen_and_toml_style_construction():
    # The experiments loader passes TOML values: ints for floats, lists for tuples.
    s = mp.SceneConfig(fold_angle_deg=120, position=[0.2, 0.3, 0])
    assert s.fold_angle_deg == 120.0 and s.position == (0.2, 0.3, 0.0)
    a = mp.ActionConfig(mode="list", actions=[[1, 2, 90], [3, 0, 60]])
    assert a.actions == ((1, 2, 90), (3, 0, 60))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mass = 1.0  # type: ignore[misc]
    cfg = mp.ScenarioConfig(scene=s, actions=a)
    assert mp.ScenarioConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match="unknown key"):
        mp.ScenarioConfig.from_dict({"scene": {"masss": 1.0}})


def test_select_modes():
    sub = mp.select_actions(mp.ActionConfig(positions=(0, 9), speeds=(1,), angles=(60, 90)))
    assert sub.to_list() == [(0, 1, 60), (0, 1, 90), (9, 1, 60), (9, 1, 90)]
    lst = mp.select_actions(mp.ActionConfig(mode="list", actions=((5, 2, 77),)))
    assert lst.to_list() == [(5, 2, 77)] and len(lst) == 1 and lst[0] == (5, 2, 77)
    s1 = mp.select_actions(mp.ActionConfig(mode="sample", n=90, seed=3))
    s2 = mp.select_actions(mp.ActionConfig(mode="sample", n=90, seed=3))
    s3 = mp.select_actions(mp.ActionConfig(mode="sample", n=90, seed=4))
    assert s1 == s2 and s1 != s3 and len(set(s1.to_list())) == 90
