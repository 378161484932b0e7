"""cx.Normalizer (fit / apply / invert / JSON) and the Machine's normaliser: raw-unit methods."""

import json

import numpy as np
import pytest
from _cx_util import make_case

import cryssmex_jax as cx


@pytest.fixture(scope="module")
def case():
    _gt, events, _rng = make_case(6, 2)
    return events, cx.extract(events).machine


def _raw(rng, n=200):
    # Pose-like columns: metres at 1e-2, radians at 0.3, one constant column (sd 0).
    return np.stack(
        [0.2 + 0.01 * rng.standard_normal(n), 0.3 * rng.standard_normal(n), np.full(n, 0.05)],
        axis=1,
    )


def test_zscore_fit_gives_mean_0_sd_1_and_inverts():
    v = _raw(np.random.default_rng(0))
    n = cx.Normalizer.fit(v, ("a", "b", "c"), "zscore")
    z = n.apply(v)
    np.testing.assert_allclose(z[:, :2].mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z[:, :2].std(axis=0), 1.0, rtol=1e-12)
    assert n.scale[2] == 1.0 and np.all(z[:, 2] == 0.0)  # constant component: scale 1, maps to 0
    np.testing.assert_allclose(n.invert(z), v, rtol=0, atol=1e-15)


def test_scales_apply_after_zscore_and_none_is_scaling_only():
    v = _raw(np.random.default_rng(1))
    z = cx.Normalizer.fit(v, "abc", "zscore").apply(v)
    zs = cx.Normalizer.fit(v, "abc", "zscore", scales=(10.0, 1.0, 2.0)).apply(v)
    np.testing.assert_allclose(zs, z * np.array([10.0, 1.0, 2.0]), rtol=1e-12)
    none = cx.Normalizer.fit(v, "abc", "none", scales=(10.0, 1.0, 2.0))
    np.testing.assert_array_equal(none.offset, 0.0)
    np.testing.assert_allclose(none.apply(v), v * np.array([10.0, 1.0, 2.0]), rtol=1e-15)
    assert cx.Normalizer.fit(v, "abc", "none").is_identity


def test_dict_round_trip_is_exact():
    n = cx.Normalizer.fit(_raw(np.random.default_rng(2)), ("a", "b", "c"), "zscore")
    back = cx.Normalizer.from_dict(json.loads(json.dumps(n.to_dict())))
    assert back == n and back.names == ("a", "b", "c")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"vectors": np.zeros((3, 2)), "names": "abc"}, r"3 names for vectors of 2 components"),
        ({"vectors": np.zeros(3), "names": "abc"}, r"vectors must be \[N, D\], got shape \(3,\)"),
        ({"vectors": np.zeros((3, 3)), "names": "abc", "mode": "minmax"}, "minmax"),
        ({"vectors": np.full((3, 3), np.nan), "names": "abc"}, "NaN"),
        ({"vectors": np.zeros((3, 3)), "names": "abc", "scales": (1.0, 0.0, 1.0)}, "scales"),
    ],
)
def test_bad_fit_input_names_the_problem(kwargs, match):
    with pytest.raises(ValueError, match=match):
        cx.Normalizer.fit(**kwargs)


def test_machine_with_normalizer_takes_raw_vectors(case):
    events, m = case
    # The machine was extracted in events.state's space; say those are z-scores of raw vectors.
    n = cx.Normalizer(np.array([0.2, -1.0]), np.array([0.01, 0.3]), ("p", "r"))
    raw = n.invert(events.state)
    mn = m.with_normalizer(n)
    assert m.normalizer.is_identity and mn.normalizer == n
    np.testing.assert_array_equal(mn.quantize(raw), m.quantize(events.state))
    for q in range(m.n_states):
        np.testing.assert_allclose(mn.model_vectors(q), n.invert(m.model_vectors(q)), rtol=1e-15)
    np.testing.assert_array_equal(
        cx.predict(mn, raw[0], events.input[:5]).output_probs,
        cx.predict(m, events.state[0], events.input[:5]).output_probs,
    )
    # machine.json stores it; the identity is stored as null.
    back = cx.Machine.from_json(mn.to_json())
    assert back.normalizer == n
    np.testing.assert_array_equal(back.quantize(raw), m.quantize(events.state))
    assert json.loads(m.to_json())["normalizer"] is None
    assert cx.Machine.from_json(m.to_json()).normalizer.is_identity
    with pytest.raises(ValueError, match="components"):
        m.with_normalizer(cx.Normalizer.identity(3))
