"""[events] state: named components (pose, velocity from the simulation, finger, motor), the
z-score normaliser fitted on the training pushes only, and the machine that stores it."""

import numpy as np
import pytest

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ConfigError, EventsConfig, from_table
from experiments.events import fit_normalizer, fold_sequences, state_frames
from experiments.stages import load_run
from tests.mjx_polyflap._sim_util import short_native

STATE = ("flap.x", "flap.roll", "flap.vx", "flap.wz", "finger.z", "motor.speed", "motor.angle")


def test_unknown_component_is_a_config_error_listing_the_names():
    with pytest.raises(ConfigError, match=r"unknown component 'flap\.speed'.*'flap\.vx'"):
        from_table(EventsConfig, {"state": ["flap.x", "flap.speed"]}, "x.toml", key="events")
    with pytest.raises(ConfigError, match="normalize"):
        from_table(EventsConfig, {"normalize": "minmax"}, "x.toml", key="events")
    with pytest.raises(ValueError, match="distinct"):
        EventsConfig(state=("x", "flap.x"))  # "x" is "flap.x"
    assert EventsConfig().normalize == "zscore" and EventsConfig().components[0] == "flap.x"


def test_components_come_from_the_recorded_arrays(smoke):
    ds = load_run(smoke[1]).dataset
    s = state_frames(ds, EventsConfig(state=STATE), 2)
    t = int(ds.length[2])
    assert s.shape == (t + 1, len(STATE))
    np.testing.assert_array_equal(s[:, 1], ds.poses[2, : t + 1, 3])
    np.testing.assert_array_equal(s[:, 2], ds.flap_velocity[2, : t + 1, 0])  # the sim's qvel
    np.testing.assert_array_equal(s[:, 4], ds.finger[2, : t + 1, 2])
    np.testing.assert_array_equal(s[:, 6], ds.motor_features[2, 4])  # one value per push


def test_fold_normaliser_is_fitted_on_the_training_frames_only(smoke):
    ds = load_run(smoke[1]).dataset
    cfg = EventsConfig(state=STATE, scale=(1.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0))
    train, test, n = fold_sequences(ds, cfg, [0, 2, 3, 5], [1, 4])
    z = np.concatenate(train.states)
    varying = np.concatenate([state_frames(ds, cfg, i) for i in (0, 2, 3, 5)]).std(axis=0) > 0
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(z.std(axis=0)[varying], np.array(cfg.scales)[varying], rtol=1e-9)
    # The held-out pushes go through the same transform (not one fitted on themselves).
    np.testing.assert_allclose(test.states[1], n.apply(state_frames(ds, cfg, 4)), rtol=1e-15)
    assert n == fit_normalizer(ds, cfg, [0, 2, 3, 5]) and n.names == STATE
    none = fit_normalizer(ds, EventsConfig(state=STATE, normalize="none"), [0, 2])
    assert none.is_identity


def test_the_run_machine_takes_raw_vectors_like_the_scored_one(smoke):
    """machine.json holds the run's normaliser: quantizing raw frames = quantizing the normalised
    Sequences the evaluation scored with the machine in its own space."""
    run = load_run(smoke[1])
    m = run.machine
    assert isinstance(m.normalizer, cx.Normalizer) and not m.normalizer.is_identity
    assert m.normalizer.names == run.config.events.components
    train, _, n = fold_sequences(
        run.dataset, run.config.events, run.events.train, run.events.held_out
    )
    assert n == m.normalizer
    raw = np.concatenate(
        [state_frames(run.dataset, run.config.events, int(i)) for i in run.events.train]
    )
    np.testing.assert_array_equal(
        m.quantize(raw), m.with_normalizer(None).quantize(np.concatenate(train.states))
    )


OUTPUTS = tuple(f"output.{n.replace(' ', '_')}" for n in mp.LABEL_NAMES)


def test_indicators_stay_unit_or_are_z_scored():
    ds = short_native()  # 4 real pushes of the short protocol
    state = ("flap.x", *OUTPUTS)
    scale = (1.0, 1.0, 0.5, 1.0, 1.0, 1.0)
    raw = np.concatenate([state_frames(ds, EventsConfig(state=state), i) for i in (0, 2, 3)])
    unit = fit_normalizer(ds, EventsConfig(state=state, scale=scale), [0, 2, 3])
    z = unit.apply(raw)
    np.testing.assert_allclose(z[:, 1:], raw[:, 1:] * np.asarray(scale[1:]), rtol=1e-15)
    assert abs(z[:, 0].mean()) < 1e-9  # the pose column is still z-scored
    zs = fit_normalizer(ds, EventsConfig(state=state, indicators="zscore"), [0, 2, 3])
    varying = raw.std(axis=0) > 0
    assert varying[1:].sum() >= 2  # the pushes have more than one output: a real z-score
    np.testing.assert_allclose(zs.apply(raw).std(axis=0)[varying], 1.0, rtol=1e-9)
    with pytest.raises(
        ConfigError, match=r"unknown component 'output\.flipped'.*'output\.tilts_over'"
    ):
        from_table(EventsConfig, {"state": ["flap.x", "output.flipped"]}, "x.toml", key="events")
    with pytest.raises(ConfigError, match="indicators"):
        from_table(EventsConfig, {"indicators": "minmax"}, "x.toml", key="events")
